"""How a run directory's files are opened: never through a symbolic link, and a log read only when it is a regular
file of a bounded size.

A run never follows a link out of its directory (:class:`RunLinkError`): a ``.lock`` linked to a user's file would
be truncated, a linked ``plots/`` written elsewhere. A log is read whole, so one that is not a regular file (a FIFO
would block, ``/dev/zero`` never end) or larger than a log of its kind grows (:data:`LOG_LIMITS`) is refused
(:class:`RunFileError`). :mod:`autorl_gym.app.run_directory` reads and writes every file of a run through these.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from autorl_gym.coercion import shown


class RunLinkError(RuntimeError):
    """An entry of a run directory is a symbolic link: a run never follows one out of its directory."""


class RunFileError(ValueError):
    """A log of a run directory that cannot be read as one: not a regular file, or larger than a log of its kind
    grows (read whole, it would take memory without bound)."""


LOG_LIMITS: dict[str, int] = {
    "progress.csv": 64 * 2**20,
    "lineage.jsonl": 256 * 2**20,
    "trials.csv": 16 * 2**20,
    "study.db": 64 * 2**20,
}
"""The largest log of each kind read (bytes): a progress row is some 300 bytes (64 MiB: 200,000 generations), a
lineage record some 700 (256 MiB: 380,000 member-generations), a trial line some 250, a TPE trial in its study some
kB (Optuna reads a whole study into memory)."""


def _link_error(path: Path, target: str | None = None) -> RunLinkError:
    to = f" (to {shown(target)})" if target is not None else ""
    return RunLinkError(
        f"{str(path)!r} is a symbolic link{to}: nothing in a run directory is followed out of it; remove the link"
    )


def _refuse_link(path: Path) -> None:
    """One ``RunLinkError`` where ``path`` is a symbolic link (naming its target)."""
    if path.is_symlink():
        raise _link_error(path, os.readlink(path))


def _open_own(path: Path, flags: int) -> int:
    """``os.open(path, flags)`` never through a symbolic link: one ``RunLinkError`` where ``path`` is one."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        raise _link_error(path) from None


def open_log(path: Path):
    """A run's log opened for reading: never through a symbolic link, a regular file only (a FIFO would block,
    ``/dev/zero`` never end), at most :data:`LOG_LIMITS` bytes. One ``RunFileError`` (or ``RunLinkError``).

    :param path: the log (``progress.csv``, ``lineage.jsonl``...; its name picks its limit).
    :return: the open text file.
    """
    fd = _open_own(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO opens at once, then is refused
    info = os.fstat(fd)
    limit = LOG_LIMITS.get(path.name, max(LOG_LIMITS.values()))
    if not stat.S_ISREG(info.st_mode) or info.st_size > limit:
        os.close(fd)
        why = "is not a regular file" if not stat.S_ISREG(info.st_mode) else f"is {info.st_size:,} bytes"
        raise RunFileError(f"{str(path)!r} {why}: a run's {path.name} is a regular file of at most {limit:,} bytes")
    return os.fdopen(fd, encoding="utf-8", newline="")


def _entries(folder: Path) -> list[Path]:
    return list(folder.iterdir()) if folder.is_dir() and not folder.is_symlink() else []


def _append(path: Path, newline: str | None = None):
    """``path`` opened for appending text, created if missing, never through a symbolic link (one
    ``RunLinkError``: a dangling link would otherwise create its target)."""
    fd = _open_own(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    return os.fdopen(fd, "a", encoding="utf-8", newline=newline)
