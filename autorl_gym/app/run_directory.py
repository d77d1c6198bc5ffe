"""A run directory: its files, its lock, and the logs a run appends and a resume rewrites.

::

    config.yaml        the resolved config (round-trips exactly)
    progress.csv       one row per generation (interactions, fitness stats, validated elite return, phase times)
    lineage.jsonl      one line per member per generation (id, parent, operator + argument, hyperparameters, fitness)
    best_agent.pt      the best validated agent of the run
    trials/, trials.csv   random search only: one run directory per trial, one line per finished trial
    study.db           TPE only: the Optuna study (SQLite; ``study.db-journal`` beside it while it writes)
    checkpoints/       gen_000012.pt ... the newest ``keep_checkpoints`` (atomic, weights_only-safe)
    tensorboard/       scalars, if ``tensorboard`` is on
    .lock              held (flock) by the one process running in the directory
    .ray/              the files of the Ray instance an ``executor="ray"`` run started, while it runs

Every file of a run is read and written here, and opened through :mod:`autorl_gym.app.run_files` (never through a
symbolic link; a log only when it is a regular file of a bounded size), so that no file of a run is read or written
another way.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autorl_gym.app.run_files import (  # noqa: F401 - re-exported: what a run directory's reads raise and bound
    LOG_LIMITS,
    RunFileError,
    RunLinkError,
    _append,
    _entries,
    _open_own,
    _refuse_link,
    open_log,
)
from autorl_gym.checkpoint import atomic_write
from autorl_gym.executors.ray_executor import RAY_TEMP_DIR
from autorl_gym.trained import (  # noqa: F401 - re-exported: the best agent file is read in the core
    BEST_AGENT,
    BEST_AGENT_FORMAT,
    load_best_agent,
    save_best_agent,
)

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX (Windows): runs are not locked there
    fcntl = None

logger = logging.getLogger(__name__)

CSV_FIELDS = (
    "generation",
    "interactions",
    "best_fitness",
    "mean_fitness",
    "median_fitness",
    "elite_id",
    "elite_test_return",
    "elite_test_std",
    "best_test_return",
    "time_mutate",
    "time_train",
    "time_evaluate",
    "time_select",
    "time_test",
    "wall_time",
    "trainer",
)

RUNS = "runs"
"""Where ``autorl-gym run`` makes a run directory when none is given (``--out``), under the working directory."""


def default_run_directory(cfg, root: str | os.PathLike = RUNS) -> Path:
    """A new run directory's path for ``cfg``: ``root/<task>-<method>-<date>-<time>`` (``-2``, ``-3``... where
    that exists), so that runs never collide. Nothing is made: the run makes it once its config is checked.

    :param cfg: the run's config (its task and method name the directory).
    :param root: the folder the directory goes in.
    """
    task = re.sub(r"[^A-Za-z0-9._-]+", "_", cfg.run.task)[:80]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{task}-{cfg.experiment.method}-{stamp}"
    path, n = base, 1
    while path.exists() or path.is_symlink():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


LINEAGE_KEYS: dict[str, tuple[type, ...]] = {
    "generation": (int,),
    "slot": (int,),
    "id": (int,),
    "parent_id": (int, type(None)),
    "operator": (str,),
    "fitness": (int, float),
}
"""What every record of ``lineage.jsonl`` holds (and its types), for ``show`` and ``plot`` to rely on."""


def _whole_record(record: Any) -> bool:
    return isinstance(record, dict) and all(
        isinstance(record.get(key, ...), kinds) and not isinstance(record.get(key), bool)
        for key, kinds in LINEAGE_KEYS.items()
    )


@dataclass
class RunResult:
    """Summary of a finished run."""

    generations: int
    interactions: int
    best_fitness: float
    elite_test_return: float
    best_test_return: float
    out: Path | None
    stopped: bool = False
    """Whether it stopped before its budget because ``on_generation`` asked (a pruned trial)."""


class RunDirectory:
    """The files of one run directory (see the module docstring).

    :param path: the directory (made only by :meth:`locked`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.best_agent = self.path / BEST_AGENT
        self.config = self.path / "config.yaml"
        self.progress = self.path / "progress.csv"
        self.lineage = self.path / "lineage.jsonl"
        self.checkpoints = self.path / "checkpoints"
        self.trials = self.path / "trials"
        self.trials_csv = self.path / "trials.csv"

    def checkpoint_path(self, generation: int) -> Path:
        """The checkpoint file of ``generation`` (``checkpoints/gen_000012.pt``).

        :param generation: the generation the checkpoint ends.
        """
        return self.checkpoints / f"gen_{generation:06d}.pt"

    def checkpoint_files(self) -> list[Path]:
        """Checkpoints, newest first."""
        return sorted(self.checkpoints.glob("gen_*.pt"), reverse=True)

    def trial(self, index: int) -> RunDirectory:
        """The run directory of random-search trial ``index``.

        :param index: the trial's index, from 0.
        """
        return RunDirectory(self.trials / f"trial_{index:03d}")

    def has_run(self) -> bool:
        """Whether a run to resume is here (a checkpoint, or a random search's finished or checkpointed trial); a
        config and logs without one can be started again."""
        if self.checkpoint_files() or self.trials_csv.exists():
            return True
        return self.trials.is_dir() and any(any(d.glob("checkpoints/gen_*.pt")) for d in self.trials.iterdir())

    #: what a run directory may hold: the files this module writes, the Ray executor's temporary directory (and
    #: ``.NAME.tmp-PID`` leftovers of a kill)
    OWN_FILES = (
        "config.yaml",
        "progress.csv",
        "lineage.jsonl",
        BEST_AGENT,
        "checkpoints",
        "tensorboard",
        "plots",
        "trials",
        "trials.csv",
        "study.db",
        "study.db-journal",
        RAY_TEMP_DIR,
    )

    def foreign_files(self) -> list[str]:
        """Entries of the directory that no autorl-gym run wrote."""

        def own(name: str) -> bool:
            return name in self.OWN_FILES or name == ".lock" or (name.startswith(".") and ".tmp-" in name)

        return sorted(p.name for p in self.path.iterdir() if not own(p.name)) if self.path.is_dir() else []

    def check_links(self) -> None:
        """Refuse (one ``RunLinkError``) a run directory in which any entry a run reads or writes is a symbolic
        link: nothing in a run directory is followed out of it (a ``.lock`` linked to a user's file would be
        truncated, a linked ``plots/`` written elsewhere). The files are also opened without following links. The
        directory itself may be reached through a link the user made; its entries are checked all the same."""
        names = (*self.OWN_FILES, ".lock")
        inner = [self.checkpoints / p.name for p in _entries(self.checkpoints)] + [
            self.trials / p.name for p in _entries(self.trials)
        ]
        for entry in [self.path / name for name in names] + inner:
            _refuse_link(entry)

    def own_folder(self, name: str) -> Path:
        """The run directory's folder ``name`` (``plots``, ``tensorboard``), made if missing; refused if a link.

        :param name: the folder's name.
        :raises RunLinkError: the folder is a symbolic link.
        """
        folder = self.path / name
        _refuse_link(folder)
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def check_new_run(self) -> None:
        """Refuse (FileExistsError) a directory that holds a run or files autorl-gym did not write."""
        if self.has_run():
            raise FileExistsError(
                f"run directory {str(self.path)!r} already holds a run; resume it or choose another out"
            )
        foreign = self.foreign_files()
        if foreign:
            raise FileExistsError(
                f"run directory {str(self.path)!r} holds files autorl-gym did not write ({', '.join(foreign[:5])}"
                f"{', ...' if len(foreign) > 5 else ''}); choose an empty or new directory"
            )

    def prepare_new_run(self) -> None:
        """Make the (locked) directory ready for a new run (:meth:`check_new_run`), clearing what a run that never
        reached its first checkpoint left (its config and logs)."""
        self.check_new_run()
        self.remove_temporary_files()
        for stale in (self.config, self.progress, self.lineage, self.best_agent, self.trials_csv):
            stale.unlink(missing_ok=True)

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold an OS lock on the directory (``.lock``, ``flock``): it dies with its process, so a kill leaves
        no stale lock. A second holder gets one RuntimeError naming the first."""
        self.path.mkdir(parents=True, exist_ok=True)
        self.check_links()
        if fcntl is None:  # pragma: no cover
            logger.warning("no flock on this platform: %s is not locked against a second process", self.path)
            yield
            return
        fd = _open_own(self.path / ".lock", os.O_RDWR | os.O_CREAT)  # a .lock linked to a user's file: refused
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                raise RuntimeError(
                    f"run directory {str(self.path)!r} is in use by {holder}; one process per run directory"
                ) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"process {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
            yield
        finally:
            os.close(fd)  # releases the lock

    def prune(self, keep: int) -> None:
        """Delete all but the newest checkpoints.

        :param keep: how many to keep (``keep_checkpoints``).
        """
        for old in self.checkpoint_files()[keep:]:
            old.unlink(missing_ok=True)

    def append_progress(self, row: dict[str, Any]) -> None:
        """Append one generation's row to ``progress.csv`` (with the header where the file is new).

        :param row: a value for each of :data:`CSV_FIELDS`.
        """
        new = not self.progress.exists()
        with _append(self.progress, newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)

    def append_lineage(self, generation: int, records: list[dict[str, Any]]) -> None:
        """Append one line per member to ``lineage.jsonl``.

        :param generation: the generation the records are of (written into each line).
        :param records: one record per member (``slot``, ``id``, ``parent_id``, ``operator``, ``fitness``...).
        """
        with _append(self.lineage) as f:
            for record in records:
                f.write(json.dumps({"generation": generation, **record}, allow_nan=True) + "\n")

    def truncate_logs(self, generation: int) -> None:
        """Drop log lines of generations after ``generation`` (written before a crash, not checkpointed).

        Each file is rewritten atomically (temporary file, fsync, rename): a kill during the rewrite
        leaves the old file whole. Torn lines (a short write) are dropped with a warning.

        :param generation: the last generation to keep (the checkpoint's).
        """
        if self.progress.exists():
            rows = [r for r in self._progress_rows() if int(r["generation"]) <= generation]

            def write_progress(f) -> None:
                text = io.StringIO(newline="")
                writer = csv.DictWriter(text, fieldnames=CSV_FIELDS, restval="", extrasaction="ignore")
                writer.writeheader()
                writer.writerows(rows)
                f.write(text.getvalue().encode("utf-8"))

            atomic_write(self.progress, write_progress)
        if self.lineage.exists():
            lines = [json.dumps(r, allow_nan=True) + "\n" for r in self.read_lineage() if r["generation"] <= generation]
            atomic_write(self.lineage, lambda f: f.write("".join(lines).encode("utf-8")))

    TEXT_COLUMNS = ("trainer",)

    def _progress_rows(self) -> list[dict[str, str]]:
        """The whole rows of ``progress.csv`` as text; a torn row (fewer fields: a short write) is dropped."""
        with open_log(self.progress) as f:
            rows = list(csv.DictReader(f))
        whole = [r for r in rows if None not in r.values() and (r.get("generation") or "").isdigit()]
        if len(whole) < len(rows):
            logger.warning("%s: dropped %d torn row(s)", self.progress, len(rows) - len(whole))
        return whole

    def read_progress(self) -> list[dict[str, Any]]:
        """The rows of ``progress.csv``: numbers as floats (empty: nan), text columns as text."""

        def value(key: str, text: str | None) -> Any:
            if key in self.TEXT_COLUMNS:
                return text or ""
            return float(text) if text not in ("", None) else math.nan

        return [{k: value(k, v) for k, v in row.items()} for row in self._progress_rows()]

    def read_lineage(self) -> list[dict[str, Any]]:
        """The records of ``lineage.jsonl``; a torn line (a short write, e.g. the last one of a killed run) is
        dropped with a warning, so what is whole is recovered."""
        records, torn = [], 0
        with open_log(self.lineage) as f:
            for line in f:
                if not line.strip():
                    continue
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    torn += 1
                    continue
                if _whole_record(record):
                    records.append(record)
                else:
                    torn += 1
        if torn:
            logger.warning("%s: dropped %d torn or incomplete line(s)", self.lineage, torn)
        return records

    def remove_temporary_files(self) -> None:
        """Delete what a killed atomic write left behind (``.NAME.tmp-PID`` files)."""
        for folder in (self.path, self.checkpoints):
            for leftover in folder.glob(".*.tmp-*"):
                leftover.unlink(missing_ok=True)
