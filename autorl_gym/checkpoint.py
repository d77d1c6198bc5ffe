"""Checkpoint files: atomic writes, and loading that never executes code.

A checkpoint is one file written by ``torch.save`` holding only plain data:
dicts, lists, strings, numbers and tensors. It is read back with
``torch.load(weights_only=True)``, which refuses any pickled object that
could run code. Writes go to a temporary file in the same folder, are
fsync'ed, and then renamed over the target, so a crash leaves either the old
file or the new one, never half of one.
"""

from __future__ import annotations

import os
import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

FORMAT = "autorl-gym-checkpoint"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used: missing, corrupted, truncated, unsafe or of another format."""


class ImportRefusedError(CheckpointError):
    """A checkpoint names a task (``module:Env``) whose making would import a module, and imports were not
    allowed: not a damaged file (``resume`` does not fall back to an older one), a run to read back on purpose."""


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Write ``path`` via ``write(file)`` into a temp file + fsync + rename; the folder is created if needed. The
    rename replaces a link at ``path`` instead of writing through it, and the temporary file is made new."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.unlink(missing_ok=True)  # a leftover (or a planted link) is removed, never written through
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644), "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # the cleanup must never hide the real error
            pass
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:  # say which file
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # pragma: no cover - folders cannot be fsync'ed on some platforms
        pass
    return path


PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def check_plain(value: Any, where: str = "payload") -> None:
    """Raise ``TypeError`` naming the first value that ``torch.load(weights_only=True)`` would refuse."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, (str, int)):
                raise TypeError(f"checkpoint key {key!r} at {where} is not a str or int")
            check_plain(item, f"{where}[{key!r}]")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            check_plain(item, f"{where}[{i}]")
    elif not isinstance(value, PLAIN):
        raise TypeError(
            f"checkpoint value at {where} is a {type(value).__name__}; only plain data and tensors can be saved"
        )


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` (plain data and tensors only; checked first) as a checkpoint file."""
    data = {"format": FORMAT, "version": VERSION, **payload}
    check_plain(data)
    return atomic_write(path, lambda f: torch.save(data, f))


def _written_by_torch_save(path: Path) -> bool:
    """Whether ``path`` starts as the zip archive ``torch.save`` writes (its local file header), as torch itself
    tells its format from the legacy pickle one."""
    with open(path, "rb") as f:
        return f.read(4) == b"PK\x03\x04"


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    :raises CheckpointError: the file is missing, truncated or corrupted,
        contains objects other than plain data (e.g. a pickle that would run
        code), or is not an autorl-gym checkpoint of a known version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file at {str(path)!r}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # torch's own text runs to many lines and suggests weights_only=False
        if not _written_by_torch_save(path):
            raise CheckpointError(
                f"{str(path)!r} is not an autorl-gym checkpoint or agent file: not the zip archive torch.save writes"
            ) from None
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        raise CheckpointError(
            f"refusing to load {str(path)!r}: it holds objects that are not plain data"
            + (f", e.g. {found.group(1)}" if found else "")
            + " (read with weights_only=True, so no code is run)"
        ) from None
    except Exception as exc:  # zip/EOF/runtime errors from a truncated or damaged file
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupted or truncated: {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not an autorl-gym checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has version {data.get('version')!r}; this autorl-gym reads {VERSION}"
        )
    return data
