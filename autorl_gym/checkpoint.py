"""Checkpoint files: atomic writes, and loading that never executes code.

A checkpoint is one file written by ``torch.save`` holding only plain data:
dicts, lists, strings, numbers and tensors. It is read back with
``torch.load(weights_only=True)``, which refuses any pickled object that
could run code, once the file is seen to be one ``torch.save`` could have
written (:func:`load_torch_file`: a regular file, a zip archive of stored
entries, no more bytes declared than the file holds), so that reading one
costs at most about its size. Writes go to a temporary file in the same folder, are
fsync'ed, and then renamed over the target, so a crash leaves either the old
file or the new one, never half of one.
"""

from __future__ import annotations

import os
import pickle
import re
import stat
import struct
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

from autorl_gym.coercion import bounded

FORMAT = "autorl-gym-checkpoint"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used: missing, corrupted, truncated, unsafe or of another format."""


class NotPlainDataError(CheckpointError):
    """A torch file holding objects other than plain data and tensors (a pickle that would run code), refused by
    ``torch.load(weights_only=True)`` before any of it ran."""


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


ZIP_MAGIC = b"PK\x03\x04"
"""How a zip archive, as ``torch.save`` writes it, starts (its first local file header); torch tells its format from
the legacy pickle one by it."""


def _central_directory(f: IO[bytes], size: int) -> None:
    """Refuse (``ValueError``) an archive whose end records would let two zip readers see two central directories.
    ``torch.save`` writes the central directory, then (zip64) its end record and locator, then the end record
    without a comment, each right after the other; Python's ``zipfile`` (which checks the entries) and torch's reader
    (which reads them) find the same central directory in such an archive only."""
    if size < 22:
        raise zipfile.BadZipFile("shorter than a zip end record")
    f.seek(max(0, size - 22 - 20 - 56))
    tail = f.read()
    end = tail[-22:]
    if end[:4] != b"PK\x05\x06" or struct.unpack("<H", end[20:22])[0] != 0:
        raise zipfile.BadZipFile("it does not end with a zip end record (without a comment)")
    directory_size, directory_offset = struct.unpack("<II", end[12:20])
    records_start = size - 22
    locator = tail[-42:-22]
    if len(tail) >= 42 and locator[:4] == b"PK\x06\x07":  # zip64: its end record sits right before the locator
        record64 = tail[-98:-42]
        records_start = size - 98
        if struct.unpack("<Q", locator[8:16])[0] != records_start or record64[:4] != b"PK\x06\x06":
            raise ValueError("its zip64 end record is not right before its locator, as torch.save writes it")
        if struct.unpack("<Q", record64[4:12])[0] != 44:
            raise ValueError("its zip64 end record is not the one torch.save writes (extensible data)")
        directory_size, directory_offset = struct.unpack("<QQ", record64[40:56])
    if directory_offset + directory_size != records_start:
        raise ValueError("its central directory does not end where its end records start")


def check_torch_archive(f: IO[bytes], size: int) -> None:
    """Refuse (``ValueError``), before ``torch.load`` reads it, a zip archive ``torch.save`` could not have written:
    a compressed entry (torch inflates it whole before anything is checked: 1 MB of deflated zeros is 1.26 GB), or
    entries declaring more bytes than they hold or the file has (``size``); one ``zipfile.BadZipFile`` where it is
    not a zip archive at all (a truncated file)."""
    _central_directory(f, size)
    f.seek(0)
    with zipfile.ZipFile(f) as archive:
        entries = archive.infolist()
    total = 0
    for entry in entries:
        name = bounded(repr(entry.filename), 80)
        if entry.compress_type != zipfile.ZIP_STORED:
            raise ValueError(
                f"its entry {name} is compressed (zip method {entry.compress_type}); torch.save stores every entry "
                f"as it is, and torch would inflate it whole before any check"
            )
        if entry.file_size != entry.compress_size or entry.header_offset + 30 + entry.compress_size > size:
            raise ValueError(f"its entry {name} declares {entry.file_size:,} bytes, more than it holds")
        total += entry.file_size
    if total > size:
        raise ValueError(f"its entries declare {total:,} bytes, more than the file's {size:,}")


def _check_tensors(data: Any, size: int) -> None:
    """Refuse (``ValueError``) tensors that hold more bytes than the file they were read from (``size``): views that
    repeat a small storage (a stride of 0), which ``torch.save`` of autorl-gym's own tensors never writes and which
    a network built to their shape would make real; sparse, quantized or nested tensors too. Each object once (a
    pickle may refer to one many times)."""
    total, seen, stack = 0, set(), [data]
    while stack:
        value = stack.pop()
        if id(value) in seen:
            continue
        seen.add(id(value))
        if isinstance(value, torch.Tensor):
            if value.layout != torch.strided or value.is_quantized or value.is_nested:
                raise ValueError(f"it holds a {value.layout} tensor; autorl-gym writes dense tensors only")
            total += value.numel() * value.element_size()
        elif isinstance(value, dict):
            stack.extend(value.values())
        elif isinstance(value, (list, tuple, set, frozenset)):
            stack.extend(value)
    if total > size:
        raise ValueError(
            f"its tensors declare {total:,} bytes, more than the file's {size:,} (views repeating a storage)"
        )


def _one_line(exc: BaseException) -> str:
    """An exception as one bounded line: its type and its text, whitespace runs (newlines) as one space."""
    return bounded(" ".join(f"{type(exc).__name__}: {exc}".split()))


def load_torch_file(path: str | os.PathLike, what: str = "checkpoint or agent file") -> Any:
    """What ``torch.save`` wrote into ``path``, read with ``torch.load(weights_only=True)`` (no code runs) once the
    file is seen to be one it could have written: a regular file (a FIFO would block the reader), a zip archive of
    stored entries declaring no more bytes than the file has (:func:`check_torch_archive`), and, once read, tensors
    holding no more bytes than the file. Every torch file autorl-gym reads (checkpoints, ``best_agent.pt``, a saved
    controller's ``policy.pt``) is read here, so what it builds from one is bounded by the file's size.

    :param what: what the file is, for the messages (``"controller weights file"``).
    :raises CheckpointError: one line naming the file.
    """
    path = Path(path)
    shown_path = bounded(repr(str(path)))
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO opens at once, then is refused
    except FileNotFoundError:
        raise CheckpointError(f"no {what} at {shown_path}") from None
    except OSError as exc:
        raise CheckpointError(f"cannot read the {what} {shown_path}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(fd)
        size = info.st_size
        if not stat.S_ISREG(info.st_mode):
            raise CheckpointError(f"{shown_path} is not a regular file: a {what} is one torch.save wrote")
        if f.read(4) != ZIP_MAGIC:
            raise CheckpointError(f"{shown_path} is not an autorl-gym {what}: not the zip archive torch.save writes")
        try:
            check_torch_archive(f, size)
        except ValueError as exc:
            raise CheckpointError(f"refusing to load {shown_path}: {exc}; nothing was read") from None
        except Exception as exc:  # zipfile's view of a truncated or damaged archive (BadZipFile, struct.error...)
            raise CheckpointError(f"{shown_path} is corrupted or truncated: {_one_line(exc)}") from exc
        f.seek(0)
        try:
            data = torch.load(f, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as exc:  # torch's own text runs to many lines and suggests weights_only=False
            found = re.search(r"GLOBAL ([\w.]+)", str(exc))
            raise NotPlainDataError(
                f"refusing to load {shown_path}: it holds objects that are not plain data"
                + (f", e.g. {found.group(1)}" if found else "")
                + " (read with weights_only=True, so no code is run)"
            ) from None
        except Exception as exc:  # zip/EOF/runtime errors from a truncated or damaged file
            raise CheckpointError(f"{shown_path} is corrupted or truncated: {_one_line(exc)}") from exc
    try:
        _check_tensors(data, size)
    except ValueError as exc:
        raise CheckpointError(f"refusing to use {shown_path}: {exc}") from None
    return data


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` (:func:`load_torch_file`).

    :raises CheckpointError: the file is missing, not a regular file, truncated or corrupted, compressed or
        declaring more than it holds, contains objects other than plain data (e.g. a pickle that would run
        code), or is not an autorl-gym checkpoint of a known version.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint file at {str(path)!r}")
    data = load_torch_file(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not an autorl-gym checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has version {data.get('version')!r}; this autorl-gym reads {VERSION}"
        )
    return data
