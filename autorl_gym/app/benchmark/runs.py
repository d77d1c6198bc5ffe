"""A benchmark directory's files: ``runs.jsonl`` (one line per run) and ``spec.json``, read, checked and opened
under the directory's lock."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from autorl_gym.app.benchmark.spec import BenchmarkSpec, spec_digest
from autorl_gym.app.run_directory import RunDirectory, RunFileError, RunLinkError, _refuse_link, open_log
from autorl_gym.checkpoint import atomic_write
from autorl_gym.coercion import shown

logger = logging.getLogger(__name__)


RUNS_FILE = "runs.jsonl"


SPEC_FILE = "spec.json"


REPORT_FILE = "report.md"


def _key(run: Mapping[str, Any]) -> tuple[str, str, int]:
    return str(run["controller"]), str(run["task"]), int(run["seed"])


class BenchmarkDirectoryError(ValueError):
    """A benchmark directory that cannot be used: an entry of it is a symbolic link, or another process runs in
    it. (A file in it that cannot be read as one, a malformed line included, is a ``RunFileError``.)"""


BENCHMARK_FILES = (RUNS_FILE, SPEC_FILE, REPORT_FILE, "report.json", "plots")
"""What a benchmark directory holds (with the ``.lock`` of :meth:`RunDirectory.locked`): none is followed
through a symbolic link."""


def _refuse_links(*paths: Path) -> None:
    """One ``BenchmarkDirectoryError`` where any of ``paths`` is a symbolic link."""
    try:
        for path in paths:
            _refuse_link(path)
    except RunLinkError as exc:
        raise BenchmarkDirectoryError(str(exc)) from None


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """``out`` made and held by this process (the lock of a run directory, :meth:`RunDirectory.locked`: a second
    process is refused at once, in one line naming the first); none of its files a symbolic link."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(RunDirectory(out).locked())
        except RuntimeError as exc:  # in use by another process, or a linked .lock or plots/ (RunLinkError)
            raise BenchmarkDirectoryError(str(exc)) from None
        _refuse_links(*(out / name for name in BENCHMARK_FILES))
        yield


class _RepeatedKey(ValueError):
    pass


def _no_repeated_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    for key, value in pairs:
        if key in seen:
            raise _RepeatedKey(f"repeats the key {shown(key)}: one value per key")
        seen[key] = value
    return seen


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


SCORE_FIELDS = ("final", "anytime", "best_validated", "seconds")
"""The numbers of a run, each finite where the run has it (``final`` always; ``anytime`` but for ``random``)."""


def _curve_point(point: Any) -> bool:
    """Whether ``point`` is ``[interactions, validated return]`` (NaN where the validation's task raised)."""
    return (
        isinstance(point, list)
        and len(point) == 2
        and all(map(_is_number, point))
        and math.isfinite(point[0])
        and not math.isinf(point[1])
    )


def _decision(decision: Any) -> bool:
    """Whether ``decision`` is ``[budget spent, fitness rank, operator code]``, all finite."""
    return (
        isinstance(decision, list) and len(decision) == 3 and all(_is_number(v) and math.isfinite(v) for v in decision)
    )


def _run_problem(run: Any) -> str | None:
    """What makes ``run`` no benchmark run (``None``: nothing): the fields it must have and their types, finite
    scores, an integer seed, a curve of ``[interactions, return or NaN]`` and decisions of three numbers."""
    if not isinstance(run, dict):
        return f"is a JSON {type(run).__name__}, not a run"
    needed = ("controller", "task", "seed", "final") + (() if run.get("controller") == "random" else ("anytime",))
    missing = [key for key in needed if key not in run]
    if missing:
        return f"has no {', '.join(map(repr, missing))}"
    for key in ("controller", "task"):
        if not isinstance(run[key], str):
            return f"has {key} {shown(run[key])}: not a name"
    if not isinstance(run["seed"], int) or isinstance(run["seed"], bool):
        return f"has seed {shown(run['seed'])}: not an integer"
    for key in SCORE_FIELDS:
        if key in run and not (_is_number(run[key]) and math.isfinite(run[key])):
            return f"has {key} {shown(run[key])}: not a finite number"
    for key in ("generations", "interactions"):
        if key in run and not (isinstance(run[key], int) and not isinstance(run[key], bool) and run[key] >= 0):
            return f"has {key} {shown(run[key])}: not a count"
    if "curve" in run and not (isinstance(run["curve"], list) and all(map(_curve_point, run["curve"]))):
        return "has a curve that is not a list of [interactions, return] pairs"
    if "decisions" in run and not (isinstance(run["decisions"], list) and all(map(_decision, run["decisions"]))):
        return "has decisions that are not a list of [budget spent, rank, operator] triples"
    return None


def _read(path: Path, spec: BenchmarkSpec | None) -> tuple[list[dict[str, Any]], str | None]:
    """The runs of the runs file ``path`` and, where its last line is torn, its text without it (``None``: the
    file is whole or missing).

    Read as a run's log is (:func:`~autorl_gym.app.run_directory.open_log`: never through a link, a regular file
    only, bounded). A last line without its newline (a kill mid-append) is torn: dropped with a warning. Any other
    line must be one run (:func:`_run_problem`), one line per ``(controller, task, seed)``, with no key twice, and
    of ``spec`` where it records a digest (:func:`spec_digest`); else one ``RunFileError`` names the file and line.
    """
    if not (path.exists() or path.is_symlink()):
        return [], None
    try:
        with open_log(path) as f:
            text = f.read()
    except RunLinkError as exc:
        raise BenchmarkDirectoryError(str(exc)) from None
    except UnicodeDecodeError:
        raise RunFileError(f"{str(path)!r} is not UTF-8 text: a benchmark's {path.name} holds JSON lines") from None
    whole, _, torn = text.rpartition("\n")
    if torn.strip():
        logger.warning("%s: dropped its torn last line (%d characters, no newline)", path, len(torn))
    digest = spec_digest(spec) if spec is not None else None
    runs: list[dict[str, Any]] = []
    first: dict[tuple[str, str, int], int] = {}
    for number, line in enumerate(whole.split("\n") if whole else [], start=1):
        if not line.strip():
            continue
        where = f"{str(path)!r} line {number}"
        try:
            run = json.loads(line, object_pairs_hook=_no_repeated_keys)
        except _RepeatedKey as exc:
            raise RunFileError(f"{where} {exc}") from None
        except json.JSONDecodeError as exc:
            raise RunFileError(f"{where} is not JSON ({exc.msg} at column {exc.colno})") from None
        except (ValueError, RecursionError) as exc:  # a number of more digits than Python reads, deep nesting
            raise RunFileError(f"{where} is not a run ({type(exc).__name__}: {shown(str(exc))})") from None
        problem = _run_problem(run)
        if problem:
            raise RunFileError(f"{where} {problem}")
        if digest is not None and run.get("spec", digest) != digest:
            raise RunFileError(
                f"{where} is a run of another benchmark spec (spec {shown(run['spec'])}, {spec.version}'s is "
                f"{digest!r}); use a new directory"
            )
        key = _key(run)
        if key in first:
            raise RunFileError(f"{where} repeats the run of line {first[key]} ({shown(key)}): one line per run")
        first[key] = number
        runs.append(run)
    return runs, text[: len(text) - len(torn)] if torn else None


def read_runs(path: str | os.PathLike, spec: BenchmarkSpec | None = None) -> list[dict[str, Any]]:
    """The runs in a benchmark directory's ``runs.jsonl`` (or that file); a torn last line is skipped.

    :param spec: where given, a line recording another spec's digest is refused.
    :raises RunFileError: the file is not a regular file, is too large, or has a line that is not one run (bad
        JSON, a key twice, a missing field, a seed that is not an integer, a score that is not finite, a run
        repeated), in one line naming the file and line.
    :raises BenchmarkDirectoryError: the file is a symbolic link.
    """
    path = Path(path)
    path = path / RUNS_FILE if path.is_dir() else path
    return _read(path, spec)[0]


def read_spec(path: Path) -> Any:
    """A benchmark directory's ``spec.json``, read as a run's log is (:func:`open_log`: never through a link, a
    regular file of bounded size); one ``RunFileError`` where it is not JSON."""
    try:
        with open_log(path) as f:
            return json.loads(f.read())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise RunFileError(f"{str(path)!r} is not a spec ({type(exc).__name__}); use a new directory") from None


def _open(out: Path, spec: BenchmarkSpec) -> list[dict[str, Any]]:
    """The runs of ``spec`` in the (locked) directory ``out``, which holds ``spec.json`` after; a torn last line of
    ``runs.jsonl`` is cut off (rewritten atomically) before anything is appended.

    :raises ValueError: ``out`` holds runs of another spec (its ``spec.json``, or the spec digest of a line), or a
        file that cannot be read (:func:`read_runs`; ``spec.json`` is read the same bounded way).
    """
    spec_path = out / SPEC_FILE
    if spec_path.exists() or spec_path.is_symlink():
        if read_spec(spec_path) != spec.as_dict():
            raise ValueError(f"{out} holds runs of another benchmark spec ({spec_path}); use a new directory")
    runs, whole = _read(out / RUNS_FILE, spec)
    if whole is not None:
        atomic_write(out / RUNS_FILE, lambda f: f.write(whole.encode("utf-8")))
    if not spec_path.exists():
        atomic_write(spec_path, lambda f: f.write(json.dumps(spec.as_dict(), indent=2).encode("utf-8")))
    return runs
