"""Running a benchmark's missing runs: in this process or a process pool, each appended to ``runs.jsonl`` as it
finishes, with time estimates; Ctrl-C stops with one line."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from autorl_gym.app.benchmark.controllers import ControllerFactory
from autorl_gym.app.benchmark.episode import random_return, run_one
from autorl_gym.app.benchmark.reference import packaged_seconds
from autorl_gym.app.benchmark.runs import RUNS_FILE, _key, _locked, _open, _run_problem, read_runs
from autorl_gym.app.benchmark.spec import BENCHMARK, BenchmarkSpec, scope, spec_digest
from autorl_gym.app.run_directory import _append


def run_benchmark(
    controllers: Mapping[str, str | ControllerFactory] | Sequence[str],
    out: str | os.PathLike,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "test",
    workers: int = 1,
    learned: str | None = None,
    progress: bool = True,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Run every (controller, task of ``split``, seed) not yet in ``out/runs.jsonl``; returns all runs there.

    Each finished run is appended to ``runs.jsonl`` at once, so an interrupted benchmark resumes where it
    stopped (a torn last line, a kill mid-append, is cut off and its run made again). Every line records the
    digest of ``spec`` (:func:`spec_digest`): the runs of another spec are refused, ``spec.json`` or not; a line
    without one (written by hand) counts as a run of the spec it is read with. The random-policy returns of the
    tasks are stored as runs of controller ``"random"``. One process at a time: ``out`` is locked as a run
    directory is, and a second process is refused at once (it does not wait).

    :param controllers: names, or ``{name: name or factory}``; a factory must be picklable with ``workers > 1``.
    :param workers: processes (each run uses one torch thread).
    :param tasks: only these tasks of the split (:func:`scope`).
    :param seeds: only these seeds of the spec.
    :param progress: a progress bar and time estimates on stderr.
    :raises ValueError: ``out`` holds runs of another spec, or a bad split, task or seed; a file of ``out`` that
        cannot be used (:func:`read_runs`; a ``BenchmarkDirectoryError`` where one is a symbolic link or another
        process holds ``out``).
    """
    if workers < 1:
        raise ValueError(f"invalid workers={workers!r}: must be >= 1")
    table = dict(controllers) if isinstance(controllers, Mapping) else {c: c for c in controllers}
    if not table:
        raise ValueError("no controllers to run")
    tasks, seeds = scope(spec, split, tasks, seeds)
    out = Path(out)
    with _locked(out):
        return _run_all(table, out, spec, tasks, seeds, workers, learned, progress)


def _run_all(
    table: Mapping[str, str | ControllerFactory],
    out: Path,
    spec: BenchmarkSpec,
    tasks: Sequence[str],
    seeds: Sequence[int],
    workers: int,
    learned: str | None,
    progress: bool,
) -> list[dict[str, Any]]:
    """:func:`run_benchmark` in the locked directory ``out``."""
    jobs: list[tuple[Any, ...]] = [("random", task, 0) for task in tasks]
    jobs += [(name, task, seed, controller) for name, controller in table.items() for task in tasks for seed in seeds]
    return _run_missing(jobs, out, spec, workers, learned, progress)


def _run_pairs(
    name: str,
    controller: str | ControllerFactory,
    pairs: Sequence[tuple[str, int]],
    out: Path,
    spec: BenchmarkSpec,
    workers: int,
    learned: str | None,
    progress: bool,
) -> list[dict[str, Any]]:
    """Run ``controller`` on the ``(task, seed)`` pairs not yet in the locked directory ``out``; returns all runs
    there."""
    jobs = [(name, task, int(seed), controller) for task, seed in pairs]
    return _run_missing(jobs, out, spec, workers, learned, progress)


def _run_missing(
    jobs: Sequence[tuple[Any, ...]],
    out: Path,
    spec: BenchmarkSpec,
    workers: int,
    learned: str | None,
    progress: bool,
) -> list[dict[str, Any]]:
    """Run the ``jobs`` (``(controller name, task, seed, ...)``) whose run is not yet in the locked directory
    ``out``; returns all runs there."""
    runs = _open(out, spec)
    done = {_key(r) for r in runs}
    missing = [job for job in jobs if tuple(job[:3]) not in done]
    if not missing:
        return runs
    _run_jobs(missing, out / RUNS_FILE, spec, workers, learned, progress)
    return read_runs(out, spec)


def _job(job: tuple[Any, ...], spec: BenchmarkSpec, learned: str | None) -> dict[str, Any]:
    if job[0] == "random":
        _, task, seed = job
        return {"controller": "random", "task": task, "seed": seed, "final": random_return(task, spec.random_episodes)}
    name, task, seed, controller = job
    return {**run_one(controller, task, seed, spec, learned), "controller": name}


def _runs(count: int) -> str:
    return f"{count} run" if count == 1 else f"{count} runs"


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _ignore_interrupts() -> None:
    """A worker's initializer: Ctrl-C reaches the driver only, which stops the workers (no tracebacks from them)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    # Python < 3.14 has no public ProcessPoolExecutor.terminate_workers(): its worker processes (read before
    # shutdown() forgets them) are stopped here, mid-run; their runs were not written and run again on resuming.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=10)


def _run_jobs(jobs, path: Path, spec: BenchmarkSpec, workers: int, learned: str | None, progress: bool) -> None:
    from tqdm.auto import tqdm

    runs = sum(1 for job in jobs if job[0] != "random")
    tasks = sorted({job[1] for job in jobs})
    bar = tqdm(total=len(jobs), desc="benchmark runs", unit="run", disable=not progress)

    def say(line: str) -> None:
        if progress:
            bar.write(line, file=sys.stderr)

    if runs:
        known = packaged_seconds(spec, tasks)
        if known is None:
            say(f"{_runs(runs)} to go with {workers} worker(s); a time estimate follows the first finished run")
        else:
            seconds, version = known
            say(
                f"{_runs(runs)} to go: about {_duration(runs * seconds / workers)} with {workers} worker(s) (the "
                f"median packaged {version} run at these settings took {seconds:.0f} s, on another machine); "
                "measured again after the first run"
            )
    timed = False
    digest = spec_digest(spec)

    def write(run: dict[str, Any]) -> None:
        nonlocal timed
        problem = _run_problem(run)
        if problem:  # its task raised in every validation or in the final episodes: never a line that poisons
            validated = run.get("best_validated")
            cause = (
                "its final episodes failed"
                if isinstance(validated, float) and math.isfinite(validated)
                else ("its validations failed")
            )
            raise ValueError(
                f"the run of {run.get('controller')!r} on {run.get('task')} with seed {run.get('seed')} {problem} "
                f"({cause}): it is not recorded"
            )
        with _append(path) as f:  # never through a link
            f.write(json.dumps({**run, "spec": digest}) + "\n")
        bar.update(1)
        bar.set_postfix_str(f"{run['controller']} {run['task']} seed {run['seed']}: {run['final']:.1f}")
        if not timed and "seconds" in run:
            timed = True
            left = runs - 1
            if left:
                say(
                    f"the first run took {run['seconds']:.0f} s here: the {_runs(left)} left need about "
                    f"{_duration(left * run['seconds'] / workers)} with {workers} worker(s)"
                )

    try:
        if workers == 1:
            for job in jobs:
                write(_job(job, spec, learned))
            return
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_ignore_interrupts)
        try:
            futures = [pool.submit(_job, job, spec, learned) for job in jobs]
            for future in as_completed(futures):
                write(future.result())
        except BaseException:  # Ctrl-C or a failed run: stop now, not after every queued run
            _stop_workers(pool)
            raise
        pool.shutdown()
    finally:
        bar.close()


@contextlib.contextmanager
def stop_on_interrupt(out: str | os.PathLike, resume: str) -> Iterator[None]:
    """Ctrl-C ends a benchmark with one line: how many finished runs ``out`` keeps and how to go on (``resume``,
    e.g. "run the same command again"); exit status 130, no traceback."""
    try:
        yield
    except KeyboardInterrupt:
        kept = len(read_runs(out))
        print(
            f"\ninterrupted: {Path(out) / RUNS_FILE} keeps its finished runs ({kept}); {resume} to go on from there",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
