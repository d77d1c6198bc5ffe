"""The controller benchmark: fixed tasks, settings and seeds; normalised scores; rliable aggregates.

A controller is scored by the SEARL runs it drives. Every run of the benchmark (one controller, one task, one
seed) is one meta-episode at :data:`BENCHMARK`'s settings: 4 members of [32] units, 20,000 interactions, about 20
generations. Its elite is validated every ``validate_every`` generations (and at the start and the end) on 10
noise-free episodes (:class:`~autorl_gym.elite.EliteValidator`, the validation ``autorl-gym run`` does; not
counted as interactions). Two numbers per run:

* ``final``: the return of the best validated agent (the one ``best_agent.pt`` would hold) on
  :attr:`BenchmarkSpec.final_episodes` fresh noise-free episodes after the run, whose seeds no validation drew
  (``controllers-v3`` on); ``controllers-v1`` and ``-v2`` keep their first definition, the best validated return
  itself (optimistic: the best of about 6 validations, scored on the episodes that chose it). Every run also
  records that value as ``best_validated``;
* ``anytime``: the mean, over the interactions from the first validation to the budget, of the best validated
  return so far: the area under the anytime curve divided by its width (sample efficiency).

Scores are normalised per task, ``(x - random) / (uniform - random)``: 0 is a uniform-random action policy's mean
return on the task (:func:`random_return`), 1 is the median of uniform SEARL's runs (the ``uniform`` controller)
on the same seeds. A task where uniform's median does not beat the random policy is named in the report and left
out of that metric's aggregate. Aggregates are rliable's interquartile mean with stratified bootstrap 95 %
confidence intervals (uniform's median resampled with the runs), the IQM difference to ``uniform`` (paired by
seed: a seed gives every controller the same start population) with its interval, and the share of seeds whose
run beats uniform's run of the same seed.

A run reproduces on one machine and library, not across CPUs: the kernels' float reductions follow the CPU's
vector width, and RL amplifies the last bits chaotically. So the baselines a score is normalised and paired by run
on the machine that computes it, unless a spot check of packaged runs reproduces them there exactly
(:func:`benchmark`; the report says which). ``autorl-gym bench-controllers`` runs it; a new controller is
scored with :func:`score`::

    from agents.benchmark import score

    report = score(MyController, workers=2)  # MyController(env, seed) -> a controller; the validation task
    print(report.markdown())
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib
import io
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.experiments import load_learned, make_controller
from autorl_gym.app.run_directory import RunDirectory, RunFileError, RunLinkError, _append, _refuse_link, open_log
from autorl_gym.checkpoint import atomic_write
from autorl_gym.coercion import shown

logger = logging.getLogger(__name__)

NORMALISERS = ("random", "uniform")


@dataclass(frozen=True)
class BenchmarkSpec:
    """What a benchmark version fixes. Scores of two runs compare only under equal specs."""

    version: str
    settings: Mapping[str, Any]
    """``SEARLEnv`` keyword arguments of every run (the task aside)."""
    train_tasks: tuple[str, ...]
    """Tasks a learned controller may be trained on."""
    validation_tasks: tuple[str, ...]
    """Tasks for choosing between controllers during development (never for the reported score)."""
    test_tasks: tuple[str, ...]
    """Tasks the reported scores are over; no controller is trained on them."""
    seeds: tuple[int, ...]
    validate_every: int = 5
    validation_episodes: int = 10
    random_episodes: int = 100
    """Episodes of the uniform-random action policy that set a task's 0."""
    final_episodes: int = 0
    """Fresh noise-free episodes on which a run's best validated agent is scored after the run (its ``final``),
    their seeds drawn apart from every validation episode's; 0: ``final`` is the best validated return itself
    (the first definition, kept by ``controllers-v1`` and ``-v2``)."""

    def tasks(self, split: str) -> tuple[str, ...]:
        """The tasks of ``split``: ``"train"``, ``"validation"`` or ``"test"``."""
        splits = {"train": self.train_tasks, "validation": self.validation_tasks, "test": self.test_tasks}
        if split not in splits:
            raise ValueError(f"unknown split {split!r}: must be one of {sorted(splits)}")
        return splits[split]

    def as_dict(self) -> dict[str, Any]:
        data = json.loads(json.dumps(dataclasses.asdict(self)))
        if not self.final_episodes:  # the first definition: specs written before the field existed stay equal
            del data["final_episodes"]
        return data


BENCHMARK_V1 = BenchmarkSpec(
    version="controllers-v1",
    settings={
        "population_size": 4,
        "hidden_sizes": (32,),
        "min_eval_steps": 200,
        "budget": 20_000,
        "train_fraction": 0.2,
        "min_train_steps": 100,
        "torch_threads": 1,
    },
    train_tasks=("Pendulum-v1", "InvertedPendulum-v5", "Reacher-v5"),
    validation_tasks=("Walker2d-v5",),
    test_tasks=("InvertedDoublePendulum-v5", "Hopper-v5", "Pusher-v5"),
    seeds=tuple(range(10)),
)
"""The first version: 10 seeds per test task, too few to rank controllers about 0.1 apart, and the seeds on which
the packaged learned controller was developed (kept, with its reference runs, to reproduce earlier results)."""

BENCHMARK_V2 = dataclasses.replace(BENCHMARK_V1, version="controllers-v2", seeds=tuple(range(10, 40)))
"""``controllers-v1``'s tasks and settings (about 20 generations per run, runs that learn) on 30 seeds per test
task, 10-39, none of which steered how a shipped controller was made; ``final`` is the best validated return
(kept, with its reference runs, to reproduce earlier results)."""

BENCHMARK = dataclasses.replace(BENCHMARK_V2, version="controllers-v3", final_episodes=10)
"""The benchmark's current version (``controllers-v3``): ``controllers-v2``'s tasks, settings and seeds, a run's
``final`` the return of its best validated agent on 10 fresh noise-free episodes (not the best of its
validations, scored on the episodes that chose it)."""

BENCHMARKS = {spec.version: spec for spec in (BENCHMARK_V1, BENCHMARK_V2, BENCHMARK)}
"""Every benchmark version, by name (``autorl-gym bench-controllers --benchmark``)."""

ControllerFactory = Callable[[Any, int], Callable]
"""``factory(env, seed) -> controller``: how :func:`run_one` builds a controller that is not a name."""


@dataclass(frozen=True)
class SavedController:
    """``factory(env, seed)`` for a saved learned controller's directory (picklable: for ``workers > 1``)."""

    directory: str

    def __call__(self, env: Any, seed: int) -> Callable:
        return load_learned(env, self.directory, seed)


@dataclass(frozen=True)
class UniformOver:
    """``factory(env, seed)`` for SEARL's uniform controller drawing from ``operators`` only (an operator ablation;
    picklable: for ``workers > 1``)."""

    operators: tuple[str, ...]

    def __call__(self, env: Any, seed: int) -> Callable:
        return make_controller("uniform", env, seed=seed, operators=self.operators)


def load_factory(target: str) -> ControllerFactory:
    """The controller factory that ``target``, ``"module:attribute"``, names: imports ``module`` (runs its code:
    only for code you trust). ``attribute`` may be dotted (``module:Class.build``).

    :raises ValueError: ``target`` is not ``module:attribute``, the module is not found (on ``sys.path``: run from
        its folder with ``PYTHONPATH=.``), or the attribute is missing or not callable.
    """
    module_name, sep, attribute = target.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"invalid controller {target!r}: must be module:factory")
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        raise ValueError(
            f"controller {target!r}: no module {error.name!r} (is its folder on the path? e.g. PYTHONPATH=.)"
        ) from error
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"controller {target!r}: {module_name} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"controller {target!r} is a {type(obj).__name__}, not a factory(env, seed)")
    return obj


# ------------------------------------------------------------------------------------------------- one run
def anytime_score(curve: Sequence[Sequence[float]], budget: int) -> float:
    """Mean of the best validated return so far over ``[first validation, budget]`` interactions.

    :param curve: ``[interactions, validated return]`` pairs in order (NaN: a failed validation, skipped).
    :param budget: where the curve ends (a run's last generation may overshoot it; that part is not counted).
    """
    points = [(float(x), float(v)) for x, v in curve]
    if not points:
        return math.nan
    start = points[0][0]
    if budget <= start:
        return max((v for _, v in points if not math.isnan(v)), default=math.nan)
    area, best = 0.0, -math.inf
    for (x, value), (x_next, _) in zip(points, [*points[1:], (math.inf, math.nan)]):
        if not math.isnan(value):
            best = max(best, value)
        width = min(x_next, budget) - min(x, budget)
        if width > 0:
            if best == -math.inf:
                return math.nan
            area += best * width
    return area / (budget - start)


FRESH_SEED_OFFSET = 2**31
"""The episode seeds of a run's final score start here: every validation episode's seed is drawn below it."""


class FreshEpisodeSeeds(gym.Wrapper):
    """A task whose ``reset(seed=s)`` starts the episode of seed ``FRESH_SEED_OFFSET + s``: episodes that no
    validation (seeds below the offset) plays."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        return self.env.reset(seed=None if seed is None else FRESH_SEED_OFFSET + int(seed), options=options)


def final_return(agent: Any, task: str, episodes: int, seed: int) -> float:
    """Mean return of ``agent`` on ``episodes`` fresh noise-free episodes of ``task`` (a run's ``final`` from
    ``controllers-v3`` on), seeded from ``seed``; NaN for no agent or a task that raised."""
    from autorl_gym.evaluation import noise_free_return
    from autorl_gym.tasks import make_task

    if agent is None:
        return math.nan
    env = FreshEpisodeSeeds(make_task(task))
    try:
        return noise_free_return(agent, env, episodes, np.random.default_rng(seed))
    finally:
        env.close()


def run_one(
    controller: str | ControllerFactory,
    task: str,
    seed: int,
    spec: BenchmarkSpec = BENCHMARK,
    learned: str | None = None,
) -> dict[str, Any]:
    """One benchmark run: a meta-episode of ``controller`` on ``task`` with ``seed``, its elite validated.

    :param controller: a name :func:`agents.make_controller` knows, or ``factory(env, seed) -> controller``.
    :param learned: the saved controller's directory for ``"learned"`` (``None``: the packaged one).
    :returns: ``controller``, ``task``, ``seed``, ``final`` (on fresh episodes where ``spec.final_episodes``, else
        the best validated return), ``best_validated``, ``anytime``, ``curve`` (``[interactions, validated
        return]``), ``decisions`` (``[budget spent, fitness rank, operator code]`` per slot and generation),
        ``generations``, ``interactions`` and ``seconds``.
    """
    from autorl_gym import SEARLEnv
    from autorl_gym.elite import EliteValidator

    start = time.perf_counter()
    name = controller if isinstance(controller, str) else getattr(controller, "__name__", type(controller).__name__)
    env = SEARLEnv(**{**spec.settings, "task": task})
    validator = EliteValidator(task, spec.validation_episodes, seed, every=spec.validate_every)
    try:
        if isinstance(controller, str):
            policy = make_controller(controller, env, seed=seed, learned=learned)
        else:
            policy = controller(env, seed)
        obs, info = env.reset(seed=seed)
        searl = env.unwrapped.searl
        curve: list[list[float]] = []
        decisions: list[list[float]] = []

        def validate(finished: bool) -> None:
            result = validator(searl.population[0], searl.generation_count, finished)
            if result is not None:
                curve.append([int(searl.interactions), result.mean])

        validate(False)
        done = False
        while not done:
            action = np.asarray(policy(obs, info)).reshape(-1)
            spent = float(obs["budget_spent"][0])
            decisions += [[spent, float(rank), int(code)] for rank, code in zip(obs["fitness_rank"], action)]
            obs, _, terminated, truncated, info = env.step(action)
            done = bool(terminated or truncated)
            validate(done)
        best_validated = float(validator.best_return)
        final = best_validated
        if spec.final_episodes:
            final = final_return(validator.best_agent, task, spec.final_episodes, seed)
        return {
            "controller": name,
            "task": task,
            "seed": int(seed),
            "final": final,
            "best_validated": best_validated,
            "anytime": anytime_score(curve, env.config.run.budget),
            "curve": curve,
            "decisions": decisions,
            "generations": int(searl.generation_count),
            "interactions": int(searl.interactions),
            "seconds": time.perf_counter() - start,
        }
    finally:
        validator.close()
        env.close()


def random_return(task: str, episodes: int, seed: int = 0) -> float:
    """Mean return of uniform-random actions on ``task`` over ``episodes`` seeded episodes (a task's 0)."""
    from autorl_gym.tasks import make_task

    env = make_task(task)
    rng = np.random.default_rng(seed)
    env.action_space.seed(int(rng.integers(2**31 - 1)))
    total = []
    try:
        for _ in range(episodes):
            env.reset(seed=int(rng.integers(2**31 - 1)))
            ret, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                ret += float(reward)
                done = terminated or truncated
            total.append(ret)
    finally:
        env.close()
    return float(np.mean(total))


# ------------------------------------------------------------------------------------------------ many runs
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


def spec_digest(spec: BenchmarkSpec) -> str:
    """The digest of ``spec`` that every line of ``runs.jsonl`` records as ``spec``: a run is used only under an
    equal spec, ``spec.json`` or not."""
    return hashlib.sha256(json.dumps(spec.as_dict(), sort_keys=True).encode()).hexdigest()[:16]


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


def _seed_list(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return str(seeds)


def scope(
    spec: BenchmarkSpec, split: str, tasks: Sequence[str] | None = None, seeds: Sequence[int] | None = None
) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The tasks and seeds a benchmark over ``split`` runs: all of them, or the subsets ``tasks`` and ``seeds``
    (in the spec's order).

    :raises ValueError: an unknown split, a task not of the split, a seed not of the spec, or an empty subset.
    """
    split_tasks = spec.tasks(split)
    chosen_tasks = split_tasks
    if tasks is not None:
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        bad = [t for t in tasks if t not in split_tasks]
        if bad or not tasks:
            raise ValueError(
                f"invalid tasks={bad or tasks!r}: must be a non-empty subset of the {split} tasks of {spec.version}, "
                f"{list(split_tasks)}"
            )
        chosen_tasks = tuple(t for t in split_tasks if t in tasks)
    chosen_seeds = tuple(int(s) for s in spec.seeds)
    if seeds is not None:
        seeds = list(seeds)
        bad = [s for s in seeds if not isinstance(s, (int, np.integer)) or int(s) not in spec.seeds]
        if bad or not seeds:
            raise ValueError(
                f"invalid seeds={bad or seeds!r}: must be a non-empty subset of {spec.version}'s seeds "
                f"{_seed_list(spec.seeds)}"
            )
        chosen_seeds = tuple(int(s) for s in spec.seeds if s in {int(x) for x in seeds})
    return chosen_tasks, chosen_seeds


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


def packaged_seconds(spec: BenchmarkSpec, tasks: Sequence[str]) -> tuple[float, str] | None:
    """The median ``seconds`` of the packaged runs made at ``spec``'s settings (on ``tasks`` where there are
    any) and the version they are of: a time estimate made on another machine. ``None`` where none are packaged."""
    settings = spec.as_dict()["settings"]
    for path in sorted(REFERENCE_DIR.glob("*.json"), key=lambda p: p.stem != spec.version):
        data = json.loads(path.read_text())
        if data.get("spec", {}).get("settings") != settings:
            continue
        timed = [r for r in data.get("runs", []) if "seconds" in r]
        chosen = [r["seconds"] for r in timed if r["task"] in tasks] or [r["seconds"] for r in timed]
        if chosen:
            return float(np.median(chosen)), path.stem
    return None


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


# ------------------------------------------------------------------------------------------- the reference
REFERENCE_DIR = Path(__file__).parent / "reference"
"""Where the packaged reference runs live, one ``<spec version>.json`` per benchmark version."""

REPRODUCED_FIELDS = ("final", "anytime", "curve", "decisions", "generations", "interactions")
"""What a run must repeat, at the packaged precision, for a packaged run to count as reproduced."""


def _reference_file(spec: BenchmarkSpec) -> dict[str, Any] | None:
    path = REFERENCE_DIR / f"{spec.version}.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    return data if data.get("spec") == spec.as_dict() else None


def reference_runs(spec: BenchmarkSpec = BENCHMARK) -> list[dict[str, Any]]:
    """The packaged runs of the shipped controllers at ``spec`` (empty when none are packaged for it)."""
    data = _reference_file(spec)
    return list(data["runs"]) if data else []


def compact_run(run: Mapping[str, Any]) -> dict[str, Any]:
    """``run`` as the reference packages it: floats rounded to what the report prints and more (returns to 4
    decimals, the curve's returns and the decisions to 3), so the file stays small."""
    out = {k: run[k] for k in ("controller", "task", "seed") if k in run}
    for key in ("final", "best_validated", "anytime", "seconds"):
        if key in run:
            out[key] = round(float(run[key]), 4)
    for key in ("generations", "interactions"):
        if key in run:
            out[key] = int(run[key])
    if "curve" in run:
        out["curve"] = [[int(x), round(float(v), 3)] for x, v in run["curve"]]
    if "decisions" in run:
        out["decisions"] = [[round(float(s), 3), round(float(r), 3), int(c)] for s, r, c in run["decisions"]]
    return out


def spot_pairs(tasks: Sequence[str], seeds: Sequence[int], count: int) -> list[tuple[str, int]]:
    """The ``count`` ``(task, seed)`` pairs a spot check reruns: the first seeds, one task after the other."""
    pairs = [(task, int(seed)) for seed in seeds for task in tasks]
    return pairs[: max(int(count), 0)]


def compare_run(here: Mapping[str, Any], packaged: Mapping[str, Any]) -> dict[str, Any]:
    """How a run made here compares with its packaged twin: ``task``, ``seed``, ``matched`` (every one of
    :data:`REPRODUCED_FIELDS` the package holds equal at its precision), ``differs`` (those that are not),
    and ``final`` and ``anytime`` here and packaged."""
    mine = compact_run(here)
    differs = [f for f in REPRODUCED_FIELDS if f in packaged and mine.get(f) != packaged[f]]
    result: dict[str, Any] = {"task": str(here["task"]), "seed": int(here["seed"]), "matched": not differs}
    result["differs"] = differs
    for key in ("final", "anytime"):
        result[f"{key}_here"] = float(mine[key])
        result[f"{key}_packaged"] = float(packaged[key])
    return result


# ----------------------------------------------------------------------------------------------- statistics
def require_bench_extra(plots: bool) -> None:
    """Raise one clear ``ImportError`` unless rliable (and, for ``plots``, matplotlib) can be imported."""
    try:
        import rliable.library  # noqa: F401

        if plots:
            import matplotlib  # noqa: F401
    except ImportError as error:
        what = "rliable and matplotlib" if plots else "rliable"
        raise ImportError(f"the controller benchmark needs {what}: pip install 'autorl-gym[bench]'") from error


def score_matrix(
    runs: Iterable[Mapping[str, Any]], controller: str, tasks: Sequence[str], seeds: Sequence[int], metric: str
) -> np.ndarray:
    """``(seeds, tasks)`` raw scores of ``controller``; raises ``ValueError`` naming the first missing run."""
    table = {_key(r): r for r in runs}
    matrix = np.empty((len(seeds), len(tasks)))
    for j, task in enumerate(tasks):
        for i, seed in enumerate(seeds):
            run = table.get((controller, task, int(seed)))
            if run is None:
                raise ValueError(f"no run of {controller!r} on {task} with seed {seed}")
            matrix[i, j] = run[metric]
    return matrix


def normalisers(
    runs: Iterable[Mapping[str, Any]], tasks: Sequence[str], seeds: Sequence[int], metric: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per task: the random policy's return (0) and the median of ``uniform``'s ``metric`` (1). A task where the
    second does not exceed the first cannot be normalised (:func:`aggregate` leaves it out)."""
    runs = list(runs)
    low = np.array([next(r["final"] for r in runs if _key(r) == ("random", t, 0)) for t in tasks], dtype=float)
    high = np.median(score_matrix(runs, "uniform", tasks, seeds, metric), axis=0)
    return low, high


def normalise(raw: np.ndarray, uniform: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``(raw - low) / (median of uniform - low)`` per task (columns); all NaN where a task's median of
    ``uniform`` does not exceed ``low`` (a bootstrap resample in which uniform does not beat the random policy)."""
    width = np.median(uniform, axis=0) - low
    if not np.all(width > 0):
        return np.full(raw.shape, np.nan)
    return (raw - low) / width


def paired_improvement(scores: np.ndarray, uniform: np.ndarray) -> float:
    """The chance that a run beats uniform's run of the same seed: the share of seeds (rows) where ``scores``
    exceeds ``uniform`` (ties count half), averaged over tasks (columns)."""
    wins = (scores > uniform) + 0.5 * (scores == uniform)
    return float(np.mean(np.mean(wins, axis=0)))


@dataclass
class Report:
    """Normalised scores and their aggregates: what :func:`aggregate` returns."""

    controllers: list[str]
    tasks: list[str]
    seeds: list[int]
    scores: dict[str, dict[str, np.ndarray]]
    """``scores[metric][controller]``: ``(seeds, tasks of kept[metric])`` normalised scores."""
    aggregates: dict[str, dict[str, dict[str, Any]]]
    """``aggregates[metric][controller]``: ``iqm``, ``iqm_ci``, ``median``, ``mean``, and against uniform
    ``iqm_minus_uniform``, ``iqm_minus_uniform_ci``, ``p_improvement`` (the chance that a run beats uniform's run
    of the same seed); empty for a metric no task of which could be normalised."""
    raw_medians: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    """``raw_medians[metric][controller]``: the median raw score per task (every task, left out or not)."""
    kept: dict[str, list[str]] = field(default_factory=dict)
    """``kept[metric]``: the tasks the metric's aggregates are over."""
    excluded: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    """``excluded[metric][task]``: ``uniform_median`` and ``random`` of each task left out of the metric's
    aggregates, because uniform's median does not beat the random policy there."""
    baselines: dict[str, Any] = field(default_factory=dict)
    """Where the baselines came from (set by :func:`benchmark`): ``summary``, a sentence for the report, and the
    spot check's record."""

    def markdown(self) -> str:
        """The report: where the baselines came from, and one table per metric."""
        lines = [self.baselines["summary"], ""] if self.baselines.get("summary") else []
        for metric in self.raw_medians:
            rows = self.aggregates.get(metric, {})
            kept = self.kept.get(metric, self.tasks)
            raw_head = " | ".join(f"median raw {t}" for t in self.tasks)
            lines += [
                f"**{metric}** (normalised: 0 random policy, 1 uniform SEARL's median; {len(self.seeds)} seeds x "
                f"{len(kept)} tasks)",
                "",
            ]
            for task, values in self.excluded.get(metric, {}).items():
                lines.append(
                    f"Left out of the {metric} aggregate: {task}, where uniform's median "
                    f"{values['uniform_median']:.1f} does not beat the random policy's {values['random']:.1f} (no "
                    "normaliser)."
                )
            if self.excluded.get(metric):
                lines.append("")
            if not rows:
                lines += [
                    f"No {metric} aggregate: uniform's median beats the random policy on none of the tasks.",
                    "",
                    f"| controller | {raw_head} |",
                    "|---" * (1 + len(self.tasks)) + "|",
                ]
                for name in self.controllers:
                    raw = " | ".join(f"{v:.1f}" for v in self.raw_medians[metric][name])
                    lines.append(f"| {name} | {raw} |")
                lines.append("")
                continue
            lines += [
                "| controller | IQM [95 % CI] | median | mean | IQM - uniform [95 % CI] | "
                f"P(run beats uniform's run of its seed) | {raw_head} |",
                "|---" * (6 + len(self.tasks)) + "|",
            ]
            for name in self.controllers:
                a = rows[name]
                lo, hi = a["iqm_ci"]
                dlo, dhi = a["iqm_minus_uniform_ci"]
                raw = " | ".join(f"{v:.1f}" for v in self.raw_medians[metric][name])
                lines.append(
                    f"| {name} | {a['iqm']:.3f} [{lo:.3f}, {hi:.3f}] | {a['median']:.3f} | {a['mean']:.3f} | "
                    f"{a['iqm_minus_uniform']:+.3f} [{dlo:+.3f}, {dhi:+.3f}] | {a['p_improvement']:.2f} | {raw} |"
                )
            lines.append("")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        return {
            "controllers": self.controllers,
            "tasks": self.tasks,
            "seeds": self.seeds,
            "baselines": self.baselines,
            "kept": self.kept,
            "excluded": self.excluded,
            "aggregates": self.aggregates,
            "raw_medians": self.raw_medians,
            "scores": {m: {c: s.tolist() for c, s in by.items()} for m, by in self.scores.items()},
        }


METRICS = ("final", "anytime")


@functools.cache
def _stratified_bootstrap() -> type:
    from rliable import library as rly

    class SeededStratifiedBootstrap(rly.StratifiedBootstrap):
        """rliable's stratified bootstrap (runs resampled within each task), its indices drawn from the generator
        it is given: rliable 1.2's own draws them from the global ``np.random``, so that its ``random_state``
        leaves the intervals unseeded."""

        def update_indices(self) -> tuple[np.ndarray, ...]:
            indices = self.generator.choice(self._num_items, self._args_shape, replace=True)
            return (indices, *self._strata_indices)

    return SeededStratifiedBootstrap


def bootstrap_interval(func: Callable, scores: Sequence[np.ndarray], reps: int, seed: int) -> np.ndarray:
    """The 95 % percentile interval of ``func(*scores)`` over ``reps`` stratified bootstrap resamples of the runs
    (rows; every array resampled alike, which pairs them by seed), drawn from ``RandomState(seed)``: rliable's
    ``StratifiedBootstrap`` with the draws rliable's ``np.random.seed(seed)`` would give.

    :returns: ``(2, ...)``: the lower and the upper end of each of ``func``'s outputs.
    """
    require_bench_extra(plots=False)
    bootstrap = _stratified_bootstrap()(*scores, seed=np.random.RandomState(seed))
    return bootstrap.conf_int(func, reps=reps, size=0.95, method="percentile")


def aggregate(
    runs: Iterable[Mapping[str, Any]],
    controllers: Sequence[str],
    tasks: Sequence[str],
    seeds: Sequence[int],
    reps: int = 2000,
    seed: int = 0,
) -> Report:
    """Normalise ``runs`` (they must hold ``uniform`` and ``random`` for ``tasks``) and aggregate with rliable.

    Per metric, a task where uniform's median does not beat the random policy is left out (named in
    :attr:`Report.excluded`). The bootstrap resamples each controller's raw scores and uniform's by the same
    indices (paired by seed) and normalises inside each resample, so the intervals hold the normaliser's
    uncertainty too (a resample in which a task's normaliser fails gives NaN, and an interval touched by one is
    NaN).

    :param reps: bootstrap replications.
    :param seed: seeds the bootstrap (:func:`bootstrap_interval`): the same runs and seed give the same intervals.
    """
    require_bench_extra(plots=False)
    from rliable import metrics

    runs = list(runs)
    controllers = list(dict.fromkeys(["uniform", *controllers]))
    tasks, seeds = list(tasks), [int(s) for s in seeds]
    report = Report(controllers, tasks, seeds, scores={}, aggregates={})
    for metric in METRICS:
        everywhere = {c: score_matrix(runs, c, tasks, seeds, metric) for c in controllers}
        report.raw_medians[metric] = {c: np.median(m, axis=0).tolist() for c, m in everywhere.items()}
        low, high = normalisers(runs, tasks, seeds, metric)
        ok = high > low  # NaN (a run whose validations all failed) is no normaliser either
        report.kept[metric] = [t for t, k in zip(tasks, ok) if k]
        report.excluded[metric] = {
            t: {"uniform_median": float(h), "random": float(lo)} for t, lo, h, k in zip(tasks, low, high, ok) if not k
        }
        report.scores[metric], report.aggregates[metric] = {}, {}
        if not ok.any():
            continue
        raw = {c: m[:, ok] for c, m in everywhere.items()}
        zero = low[ok]

        def iqm(x: np.ndarray, u: np.ndarray, zero: np.ndarray = zero) -> np.ndarray:
            return np.array([metrics.aggregate_iqm(normalise(x, u, zero))])

        def iqm_difference(x: np.ndarray, u: np.ndarray, zero: np.ndarray = zero) -> np.ndarray:
            iqm_x = metrics.aggregate_iqm(normalise(x, u, zero))
            return np.array([iqm_x - metrics.aggregate_iqm(normalise(u, u, zero))])

        uniform = raw["uniform"]
        for c in controllers:
            norm = normalise(raw[c], uniform, zero)
            report.scores[metric][c] = norm
            # One draw resamples the same seeds (within each task) of both: paired, the normaliser resampled too.
            interval = bootstrap_interval(iqm, [raw[c], uniform], reps, seed)
            difference = bootstrap_interval(iqm_difference, [raw[c], uniform], reps, seed)
            report.aggregates[metric][c] = {
                "iqm": float(iqm(raw[c], uniform)[0]),
                "iqm_ci": [float(v) for v in interval[:, 0]],
                "median": float(np.median(norm)),
                "mean": float(np.mean(norm)),
                "iqm_minus_uniform": float(iqm_difference(raw[c], uniform)[0]),
                "iqm_minus_uniform_ci": [float(v) for v in difference[:, 0]],
                "p_improvement": paired_improvement(raw[c], uniform),
            }
    return report


# ------------------------------------------------------------------------------------------------------ plots
def interval_figure(report: Report):
    """The IQM of every controller with its 95 % CI, one panel per metric that has an aggregate (a matplotlib
    figure; :func:`plot_report` saves it as ``iqm.png``)."""
    require_bench_extra(plots=True)
    import matplotlib

    matplotlib.use("Agg")
    from rliable import plot_utils

    scored = [m for m in METRICS if report.aggregates.get(m)]
    points = {c: np.array([report.aggregates[m][c]["iqm"] for m in scored]) for c in report.controllers}
    intervals = {c: np.array([report.aggregates[m][c]["iqm_ci"] for m in scored]).T for c in report.controllers}
    fig, axes = plot_utils.plot_interval_estimates(
        points,
        intervals,
        metric_names=[f"IQM {m}" for m in scored],
        algorithms=report.controllers,
        subfigure_width=4.0,
        row_height=max(0.37, 1.5 / len(report.controllers)),
        xlabel="normalised score (0: random policy, 1: uniform SEARL)",
    )
    # rliable sets the x-label a fixed share of the figure's height low, into the tick labels of a short figure
    # (few controllers): it goes just below the lowest tick label instead.
    label = fig.texts[-1]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    lowest = min(ax.get_tightbbox(renderer).y0 for ax in np.atleast_1d(axes))
    label.set_y(fig.transFigure.inverted().transform((0, lowest - 4))[1])
    label.set_verticalalignment("top")
    return fig


def _save_figure(fig: Any, path: Path, **kwargs: Any) -> None:
    """``fig`` as the PNG ``path`` (120 dpi), written atomically: a linked ``path`` is refused in one line, never
    written through."""
    _refuse_links(path)
    image = io.BytesIO()
    fig.savefig(image, format="png", dpi=120, **kwargs)
    atomic_write(path, lambda f: f.write(image.getvalue()))


def plot_report(
    report: Report, runs: Iterable[Mapping[str, Any]], out: str | os.PathLike, reps: int = 500
) -> list[Path]:
    """Write the benchmark's figures into ``out``: IQM with 95 % CIs, performance profiles (of the metrics with
    an aggregate), and for every controller but the fixed ones its operator choice against budget spent and
    fitness rank."""
    require_bench_extra(plots=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import plot_utils

    from autorl_gym import OPERATORS

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    scored = [m for m in METRICS if report.aggregates.get(m)]
    if scored:
        fig = interval_figure(report)
        written.append(out / "iqm.png")
        _save_figure(fig, written[-1], bbox_inches="tight")
        plt.close(fig)

        taus = np.linspace(-0.5, 1.5, 81)
        fig, axes = plt.subplots(1, len(scored), figsize=(5 * len(scored), 3.5))
        for ax, metric in zip(np.atleast_1d(axes), scored):
            profiles = {c: rly.score_distributions(x, taus) for c, x in report.scores[metric].items()}
            cis = {
                c: bootstrap_interval(lambda y: rly.score_distributions(y, taus), [x], reps, seed=0)
                for c, x in report.scores[metric].items()
            }
            plot_utils.plot_performance_profiles(
                profiles, taus, performance_profile_cis=cis, ax=ax, xlabel=f"normalised {metric} score ($\\tau$)"
            )
        handles, labels = np.atleast_1d(axes)[0].get_legend_handles_labels()
        if not handles:  # rliable's lines carry no labels: name them in its colour order
            handles = [plt.Line2D([], [], color=line.get_color()) for line in np.atleast_1d(axes)[0].get_lines()]
            labels = list(report.scores[scored[0]])
        np.atleast_1d(axes)[0].legend(handles, labels, loc="lower left", fontsize="small")
        fig.tight_layout()
        written.append(out / "performance_profiles.png")
        _save_figure(fig, written[-1])
        plt.close(fig)

    runs = list(runs)
    for name in report.controllers:
        decisions = np.array(
            [d for r in runs if r["controller"] == name and r["task"] in report.tasks for d in r.get("decisions", [])]
        )
        if decisions.size == 0 or len(np.unique(decisions[:, 2])) < 2:
            continue  # a fixed operator: nothing to show
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
        edges = np.linspace(0, 1, 11)
        spent = np.clip(np.digitize(decisions[:, 0], edges[1:-1]), 0, len(edges) - 2)
        ranks = np.round(decisions[:, 1], 3)
        for ax, groups, positions, width, label in (
            (axes[0], spent, (edges[:-1] + edges[1:]) / 2, 0.09, "budget spent"),
            (axes[1], ranks, np.unique(ranks), 0.8 / max(len(np.unique(ranks)), 1), "fitness rank (1 = best)"),
        ):
            keys = np.arange(len(positions)) if groups is spent else positions
            present = np.array([np.any(groups == k) for k in keys])
            shares = np.array(
                [[np.mean(decisions[groups == k, 2] == code) for k in keys[present]] for code in range(len(OPERATORS))]
            )
            bottom = np.zeros(int(present.sum()))
            for code, operator in enumerate(OPERATORS):
                ax.bar(positions[present], shares[code], width, bottom=bottom, label=operator)
                bottom += shares[code]
            ax.set_xlabel(label)
            ax.set_xlim(-0.05, 1.05)
        axes[0].set_ylabel("share of decisions")
        axes[1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        fig.suptitle(f"{name}: operator chosen, {', '.join(report.tasks)}")
        fig.tight_layout()
        written.append(out / f"operators_{name}.png")
        _save_figure(fig, written[-1])
        plt.close(fig)
    return written


# --------------------------------------------------------------------------------------------- one call
def _differences(checks: Sequence[Mapping[str, Any]]) -> str:
    return "; ".join(
        f"{c['task']} seed {c['seed']}: final {c['final_here']:.1f} here, {c['final_packaged']:.1f} packaged, "
        f"anytime {c['anytime_here']:.1f} and {c['anytime_packaged']:.1f} ({', '.join(c['differs'])} differ)"
        for c in checks
        if not c["matched"]
    )


def benchmark(
    controllers: Sequence[str] | Mapping[str, str | ControllerFactory],
    out: str | os.PathLike,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "test",
    workers: int = 1,
    learned: str | None = None,
    use_reference: bool = True,
    plots: bool = True,
    reps: int = 2000,
    progress: bool = True,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    check_runs: int = 2,
) -> tuple[Report, list[Path]]:
    """Run ``controllers`` on ``split`` (only ``tasks`` and ``seeds`` of it where given) with baselines valid
    on this machine; aggregate, and write ``report.md``, ``report.json`` and (``plots``) the figures under
    ``out/plots``.

    The random policy always runs here. Uniform SEARL runs here too, unless packaged runs of ``spec`` cover these
    tasks and seeds (``use_reference``) and a spot check reproduces them: ``check_runs`` packaged uniform runs
    (:func:`spot_pairs`) run again here, and every recorded number (:data:`REPRODUCED_FIELDS`) must match at
    the packaged precision. Then the packaged runs of uniform and of the shipped controllers not run here join the
    report. Where any differs, uniform runs here on every task and seed and the packaged runs are left out: made on
    another machine, they would be paired with runs made here by their start populations only. The report says
    which was done (:attr:`Report.baselines`).

    :returns: the report and the paths written.
    :raises ValueError: a bad split, task, seed, ``workers`` or ``check_runs`` (before any run), ``out``
        holding runs of another spec, or a file of ``out`` that cannot be used (:func:`run_benchmark`).
    """
    require_bench_extra(plots)  # before hours of runs, not after them
    table = dict(controllers) if isinstance(controllers, Mapping) else {c: c for c in controllers}
    if not table:
        raise ValueError("no controllers to run")
    if "random" in table or table.get("uniform", "uniform") != "uniform":
        raise ValueError("'random' and 'uniform' name the baselines: give the controller another name")
    if workers < 1:
        raise ValueError(f"invalid workers={workers!r}: must be >= 1")
    if check_runs < 0:
        raise ValueError(f"invalid check_runs={check_runs!r}: must be >= 0")
    tasks, seeds = scope(spec, split, tasks, seeds)
    out = Path(out)
    with _locked(out):
        data = _reference_file(spec) if use_reference else None
        packaged = [
            r
            for r in (data or {}).get("runs", [])
            if r["controller"] != "random" and r["task"] in tasks and r["seed"] in seeds
        ]
        covered = {_key(r) for r in packaged} >= {("uniform", t, s) for t in tasks for s in seeds}
        local_only = "Baselines: uniform SEARL and the random policy ran on this machine"
        baselines: dict[str, Any] = {"random": "here", "uniform": "here", "reference": None}
        extra: list[dict[str, Any]] = []
        if not use_reference:
            baselines["summary"] = f"{local_only} (packaged runs not used)."
        elif not packaged or not covered:
            baselines["summary"] = f"{local_only}: no packaged runs of {spec.version} cover these tasks and seeds."
        elif check_runs == 0:
            baselines["summary"] = (
                f"{local_only}: the packaged {spec.version} runs were not spot-checked (check_runs=0)."
            )
        else:
            pairs = spot_pairs(tasks, seeds, check_runs)
            if progress:
                print(
                    f"spot check: {_runs(len(pairs))} of uniform packaged with {spec.version} run again here",
                    file=sys.stderr,
                )
            here = {_key(r): r for r in _run_pairs("uniform", "uniform", pairs, out, spec, workers, learned, progress)}
            twins = {_key(r): r for r in packaged}
            checks = [compare_run(here[("uniform", t, s)], twins[("uniform", t, s)]) for t, s in pairs]
            reproduced = all(c["matched"] for c in checks)
            others = sorted({r["controller"] for r in packaged} - set(table) - {"uniform"})
            used = (["uniform"] if "uniform" not in table else []) + others if reproduced else []
            baselines["reference"] = {
                "version": spec.version,
                "packaged_at_commit": data.get("packaged_at_commit"),
                "spot_check": checks,
                "reproduced": reproduced,
                "used": used,
                "left_out": [] if reproduced else others,
            }
            checked = ", ".join(f"{t} seed {s}" for t, s in pairs)
            if reproduced:
                baselines["uniform"] = "here" if "uniform" in table else "packaged"
                extra = [r for r in packaged if r["controller"] in used]
                baselines["summary"] = (
                    f"Baselines: the {len(pairs)} packaged uniform runs run again here ({checked}) reproduced exactly "
                    f"(final, anytime, curve and decisions at the packaged precision), so the packaged {spec.version} "
                    f"runs of {', '.join(used) or 'no other controller'} are used (packaged at commit "
                    f"{data.get('packaged_at_commit', '?')}); the random policy ran on this machine."
                )
            else:
                baselines["summary"] = (
                    f"Baselines: packaged uniform runs do not reproduce on this machine ({_differences(checks)}). "
                    f"Uniform SEARL ran here on every task and seed, and the packaged runs of "
                    f"{', '.join(others) or 'no other controller'} are left out (made on another machine, they would "
                    "be paired with these by their start populations only); the random policy ran on this machine."
                )
        run_here = dict(table) if baselines["uniform"] == "packaged" else {"uniform": "uniform", **table}
        runs = _run_all(run_here, out, spec, tasks, seeds, workers, learned, progress)
        mine = {_key(r) for r in runs}
        runs += [r for r in extra if _key(r) not in mine]
        names = list(dict.fromkeys([*table, *(r["controller"] for r in extra)]))
        report = aggregate(runs, names, tasks, seeds, reps=reps)
        report.baselines = baselines
        final = (
            f"the best validated agent's mean return on {spec.final_episodes} fresh noise-free episodes"
            if spec.final_episodes
            else "the best validated return"
        )
        header = (
            f"# Controller benchmark {spec.version}, {split} tasks\n\n"
            f"Tasks: {', '.join(tasks)}; seeds {_seed_list(seeds)}; settings {dict(spec.settings)}; final: {final}.\n\n"
        )
        written = [out / REPORT_FILE, out / "report.json"]
        record = {"spec": spec.as_dict(), "split": split, **report.to_json()}
        for path, text in zip(written, (header + report.markdown(), json.dumps(record, indent=2))):
            atomic_write(path, lambda f, text=text: f.write(text.encode("utf-8")))  # replaces, never follows
        if plots:
            written += plot_report(report, runs, out / "plots", reps=min(reps, 500))
        return report, written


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


def score(
    controller: ControllerFactory,
    name: str | None = None,
    out: str | os.PathLike | None = None,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "validation",
    seeds: Sequence[int] | None = None,
    tasks: Sequence[str] | None = None,
    workers: int = 1,
    plots: bool = False,
    reps: int = 2000,
    check_runs: int = 2,
    progress: bool = True,
) -> Report:
    """Score a new controller against uniform SEARL and the random policy, on ``split``'s tasks.

    The validation split is the default: choose between controllers there, and score the chosen one on
    ``split="test"`` once. The baselines are valid on this machine (:func:`benchmark`: uniform runs here unless
    packaged runs reproduce here). A time estimate is printed before the runs start (and after the first one);
    Ctrl-C stops with one line, keeping the finished runs: calling again with the same ``out`` resumes.

    :param controller: ``factory(env, seed) -> controller`` (a class taking ``(env, seed)`` works); picklable
        (defined at a module's top level) when ``workers > 1``.
    :param out: where its runs and report go (default ``bench-<name>`` here).
    :param seeds: only these of ``spec``'s seeds (a quicker, noisier score).
    :param tasks: only these of ``split``'s tasks.
    :param check_runs: packaged uniform runs to reproduce before packaged runs are used (0: never use them).
    :raises ValueError: a bad split, task, seed or name, in one line before any run.
    """
    name = name or getattr(controller, "__name__", type(controller).__name__)
    out = Path(out or f"bench-{name}")
    if progress and split == "test":
        print("scoring on the test tasks: report this score; choose between controllers on validation", file=sys.stderr)
    with stop_on_interrupt(out, f"call score() again with out={str(out)!r}"):
        report, _ = benchmark(
            {name: controller},
            out,
            spec,
            split,
            workers,
            plots=plots,
            reps=reps,
            progress=progress,
            tasks=tasks,
            seeds=seeds,
            check_runs=check_runs,
        )
    return report


__all__ = [
    "BENCHMARK",
    "BENCHMARKS",
    "BENCHMARK_V1",
    "BENCHMARK_V2",
    "FRESH_SEED_OFFSET",
    "REFERENCE_DIR",
    "REPRODUCED_FIELDS",
    "BenchmarkDirectoryError",
    "BenchmarkSpec",
    "FreshEpisodeSeeds",
    "Report",
    "SavedController",
    "UniformOver",
    "aggregate",
    "anytime_score",
    "benchmark",
    "bootstrap_interval",
    "compact_run",
    "compare_run",
    "final_return",
    "interval_figure",
    "load_factory",
    "normalise",
    "paired_improvement",
    "plot_report",
    "random_return",
    "read_runs",
    "read_spec",
    "reference_runs",
    "run_benchmark",
    "run_one",
    "scope",
    "score",
    "spec_digest",
    "spot_pairs",
    "stop_on_interrupt",
]
