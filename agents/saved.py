"""A saved learned controller's two files, read and checked before anything is built: ``policy.json`` (metadata)
and ``policy.pt`` (tensors only)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import torch

from autorl_gym import CheckpointError, NotPlainDataError, bounded, first_mismatch, load_torch_file, shown

WEIGHTS_FILE = "policy.pt"


METADATA_FILE = "policy.json"


METADATA_LIMIT = 16 * 2**20
"""The largest ``policy.json`` read (bytes): its layout takes a few kB, its training record some 500 bytes a round."""


def read_metadata(directory: Path, name: str, file_format: str, version: int) -> dict[str, Any]:
    """A saved controller's ``policy.json``: read from a regular file only (a FIFO would block the reader,
    ``/dev/zero`` never end), at most :data:`METADATA_LIMIT` bytes, a JSON object of ``file_format`` v``version``.

    :param name: the controller's class, for the messages.
    :raises ValueError: one line naming the file.
    """
    path = directory / METADATA_FILE
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO opens at once, then is refused
    except OSError as error:
        raise ValueError(f"{directory} does not hold a saved {name}: {error}") from None
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > METADATA_LIMIT:
            why = "is not a regular file" if not stat.S_ISREG(info.st_mode) else f"is {info.st_size:,} bytes"
            limit = f"{METADATA_LIMIT:,}"
            raise ValueError(
                f"{path} {why}: a saved controller's {path.name} is a regular file of at most {limit} bytes"
            )
        data = f.read(METADATA_LIMIT + 1)
    try:
        metadata = json.loads(data)
    except (ValueError, RecursionError) as error:  # not UTF-8 or JSON, too deep, an integer of 5,000 digits
        raise ValueError(f"{directory} does not hold a saved {name}: {path.name}: {bounded(str(error))}") from None
    if not isinstance(metadata, dict):
        raise ValueError(f"{path} holds a JSON {type(metadata).__name__}, not the object a saved {name} writes")
    if metadata.get("format") != file_format or metadata.get("version") != version:
        raise ValueError(f"{path} is not a {file_format} v{version} file")
    return metadata


def read_weights(directory: Path) -> dict[str, torch.Tensor]:
    """A saved controller's ``policy.pt``, read as every torch file is
    (:func:`~autorl_gym.checkpoint.load_torch_file`: no code runs, nothing unbounded is built): a mapping of names
    to finite tensors (a controller of NaN weights cannot act).

    :raises ValueError: one line naming the file.
    """
    path = directory / WEIGHTS_FILE
    try:
        state = load_torch_file(path, "controller weights file")
    except NotPlainDataError as error:
        raise ValueError(f"{path} is not a tensor-only file: {error}") from None
    except CheckpointError as error:
        raise ValueError(str(error)) from None
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ValueError(f"{path} is not a controller's weights: a mapping of names to tensors")
    for key, value in state.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{path} holds non-finite weights ({shown(key)}): a controller that cannot act")
    return state


def count(metadata: dict[str, Any], key: str, path: Path) -> int:
    """``metadata[key]``: an integer >= 1 (one ``ValueError`` naming the file otherwise)."""
    value = metadata.get(key, ...)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        found = "is missing" if value is ... else f"is {shown(value)}"
        raise ValueError(f"{path}: {key} {found}: must be an integer >= 1")
    return value


def sizes(metadata: dict[str, Any], key: str, path: Path) -> list[int]:
    """``metadata[key]``: a non-empty list of integers >= 1 (one ``ValueError`` naming the file otherwise)."""
    value = metadata.get(key, ...)
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in value)
    ):
        found = "is missing" if value is ... else f"is {shown(value)}"
        raise ValueError(f"{path}: {key} {found}: must be a list of integers >= 1")
    return value


def check_shapes(state: dict[str, torch.Tensor], declared: dict[str, list[int]], directory: Path) -> None:
    """The saved tensors' shapes against those the metadata declares, before anything is built: a ``policy.json``
    declaring a network larger than its ``policy.pt`` holds is one ``ValueError`` naming the first mismatch."""
    got = {k: list(v.shape) for k, v in state.items()}
    key = first_mismatch(got, declared)
    if key is not None:
        if key not in got:
            what = f"{METADATA_FILE} declares a weight {shown(key)} of {shown(declared[key])} that it lacks"
        else:
            what = f"weight {shown(key)} is {shown(got[key])}, {METADATA_FILE} declares {shown(declared.get(key))}"
        raise ValueError(f"{directory / WEIGHTS_FILE} does not fit its {METADATA_FILE}: {what}")


class GeneratorState:
    """``state_dict()`` and ``load_state_dict()`` for a learned controller that samples from ``self.generator`` (a
    torch generator) and may hold ``self.rng`` (a numpy one): plain data, checkpointed with a run
    (``autorl-gym run``), so that a resumed run draws what the uninterrupted one would."""

    generator: torch.Generator

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {"generator": self.generator.get_state().tolist()}
        if hasattr(self, "rng"):
            state["rng"] = self.rng.bit_generator.state
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave.

        :raises ValueError: ``state`` is not such a state (another controller's, or damaged).
        """
        saved = state.get("generator") if isinstance(state, dict) else None
        size = self.generator.get_state().numel()
        if not (isinstance(saved, list) and len(saved) == size and all(type(b) is int and 0 <= b < 256 for b in saved)):
            raise ValueError(f"not a {type(self).__name__}'s state: its generator state must be {size} bytes")
        self.generator.set_state(torch.tensor(saved, dtype=torch.uint8))
        if hasattr(self, "rng") and "rng" in state:
            self.rng.bit_generator.state = state["rng"]
