"""The controller benchmark: fixed tasks, settings and seeds; normalised scores; rliable aggregates.

A controller is scored by the SEARL runs it drives. Every run of the benchmark (one controller, one task, one
seed) is one meta-episode at :data:`BENCHMARK`'s settings: 4 members of [32] units, 20,000 interactions, about 20
generations. Its elite is validated every ``validate_every`` generations (and at the start and the end) on 10
noise-free episodes (:class:`~autorl_gym.elite.EliteValidator`, the validation ``autorl-gym run`` does; not
counted as interactions). Two numbers per run:

* ``final``: the best validated return of the run (the agent ``best_agent.pt`` would hold);
* ``anytime``: the mean, over the interactions from the first validation to the budget, of the best validated
  return so far: the area under the anytime curve divided by its width (sample efficiency).

Scores are normalised per task, ``(x - random) / (uniform - random)``: 0 is a uniform-random action policy's mean
return on the task (:func:`random_return`), 1 is the median of uniform SEARL's runs (the ``uniform`` controller)
on the same seeds. Aggregates over runs and tasks are rliable's interquartile mean with stratified bootstrap 95 %
confidence intervals, and for each controller the IQM difference to ``uniform`` (paired by seed: a seed gives
every controller the same start population) with its interval and the probability of improvement.

``python -m agents.benchmark --help`` (also ``autorl-gym bench-controllers``) runs it; the reference scores of
the shipped controllers are packaged (:func:`reference_runs`), so a new controller needs only its own runs::

    from agents.benchmark import score

    report = score(MyController, workers=2)  # MyController(env, seed) -> a controller; 90 runs
    print(report.markdown())
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from agents.experiments import load_learned, make_controller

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

    def tasks(self, split: str) -> tuple[str, ...]:
        """The tasks of ``split``: ``"train"``, ``"validation"`` or ``"test"``."""
        splits = {"train": self.train_tasks, "validation": self.validation_tasks, "test": self.test_tasks}
        if split not in splits:
            raise ValueError(f"unknown split {split!r}: must be one of {sorted(splits)}")
        return splits[split]

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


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

BENCHMARK = dataclasses.replace(BENCHMARK_V1, version="controllers-v2", seeds=tuple(range(10, 40)))
"""The benchmark's current version (``controllers-v2``): ``controllers-v1``'s tasks and settings (about 20
generations per run, runs that learn) on 30 seeds per test task, 10-39, none of which steered how a shipped
controller was made."""

BENCHMARKS = {spec.version: spec for spec in (BENCHMARK_V1, BENCHMARK)}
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
    :returns: ``controller``, ``task``, ``seed``, ``final``, ``anytime``, ``curve`` (``[interactions, validated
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
        return {
            "controller": name,
            "task": task,
            "seed": int(seed),
            "final": float(validator.best_return),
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


def _key(run: Mapping[str, Any]) -> tuple[str, str, int]:
    return str(run["controller"]), str(run["task"]), int(run["seed"])


def read_runs(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The runs in a benchmark directory's ``runs.jsonl`` (or that file); a torn last line is skipped."""
    path = Path(path)
    path = path / RUNS_FILE if path.is_dir() else path
    runs = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                runs.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return runs


def run_benchmark(
    controllers: Mapping[str, str | ControllerFactory] | Sequence[str],
    out: str | os.PathLike,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "test",
    workers: int = 1,
    learned: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run every (controller, task of ``split``, seed) not yet in ``out/runs.jsonl``; returns all runs there.

    Each finished run is appended to ``runs.jsonl`` at once, so an interrupted benchmark resumes where it
    stopped. The random-policy returns of the tasks are stored as runs of controller ``"random"``.

    :param controllers: names, or ``{name: name or factory}``; a factory must be picklable with ``workers > 1``.
    :param workers: processes (each run uses one torch thread).
    :raises ValueError: ``out`` holds runs of another spec.
    """
    if workers < 1:
        raise ValueError(f"invalid workers={workers!r}: must be >= 1")
    table = dict(controllers) if isinstance(controllers, Mapping) else {c: c for c in controllers}
    if not table:
        raise ValueError("no controllers to run")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec_path = out / SPEC_FILE
    if spec_path.is_file():
        if json.loads(spec_path.read_text()) != spec.as_dict():
            raise ValueError(f"{out} holds runs of another benchmark spec ({spec_path}); use a new directory")
    else:
        spec_path.write_text(json.dumps(spec.as_dict(), indent=2))
    tasks = spec.tasks(split)
    done = {_key(r) for r in read_runs(out)}
    jobs: list[tuple[Any, ...]] = []
    for task in tasks:
        if ("random", task, 0) not in done:
            jobs.append(("random", task, 0))
    for name, controller in table.items():
        for task in tasks:
            for seed in spec.seeds:
                if (name, task, int(seed)) not in done:
                    jobs.append((name, task, int(seed), controller))
    if jobs:
        _run_jobs(jobs, out / RUNS_FILE, spec, workers, learned, progress)
    return read_runs(out)


def _job(job: tuple[Any, ...], spec: BenchmarkSpec, learned: str | None) -> dict[str, Any]:
    if job[0] == "random":
        _, task, seed = job
        return {"controller": "random", "task": task, "seed": seed, "final": random_return(task, spec.random_episodes)}
    name, task, seed, controller = job
    return {**run_one(controller, task, seed, spec, learned), "controller": name}


def _run_jobs(jobs, path: Path, spec: BenchmarkSpec, workers: int, learned: str | None, progress: bool) -> None:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), desc="benchmark runs", unit="run", disable=not progress)

    def write(run: dict[str, Any]) -> None:
        with path.open("a") as f:
            f.write(json.dumps(run) + "\n")
        bar.update(1)
        bar.set_postfix_str(f"{run['controller']} {run['task']} seed {run['seed']}: {run['final']:.1f}")

    try:
        if workers == 1:
            for job in jobs:
                write(_job(job, spec, learned))
            return
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_job, job, spec, learned) for job in jobs]
            for future in as_completed(futures):
                write(future.result())
    finally:
        bar.close()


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


REFERENCE_DIR = Path(__file__).parent / "reference"
"""Where the packaged reference runs live, one ``<spec version>.json`` per benchmark version."""


def reference_runs(spec: BenchmarkSpec = BENCHMARK) -> list[dict[str, Any]]:
    """The packaged runs of the shipped controllers at ``spec`` (empty when none are packaged for it)."""
    path = REFERENCE_DIR / f"{spec.version}.json"
    if not path.is_file():
        return []
    data = json.loads(path.read_text())
    return list(data["runs"]) if data.get("spec") == spec.as_dict() else []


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
    """Per task: the random policy's return (0) and the median of ``uniform``'s ``metric`` (1)."""
    runs = list(runs)
    low = np.array([next(r["final"] for r in runs if _key(r) == ("random", t, 0)) for t in tasks])
    high = np.median(score_matrix(runs, "uniform", tasks, seeds, metric), axis=0)
    if np.any(high - low <= 0):
        bad = [t for t, lo, hi in zip(tasks, low, high) if hi - lo <= 0]
        raise ValueError(f"uniform SEARL's median does not beat a random policy on {bad}: cannot normalise")
    return low, high


@dataclass
class Report:
    """Normalised scores and their aggregates: what :func:`aggregate` returns."""

    controllers: list[str]
    tasks: list[str]
    seeds: list[int]
    scores: dict[str, dict[str, np.ndarray]]
    """``scores[metric][controller]``: ``(seeds, tasks)`` normalised scores."""
    aggregates: dict[str, dict[str, dict[str, Any]]]
    """``aggregates[metric][controller]``: ``iqm``, ``iqm_ci``, ``median``, ``mean``, and against uniform
    ``iqm_minus_uniform``, ``iqm_minus_uniform_ci``, ``p_improvement``."""
    raw_medians: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    """``raw_medians[metric][controller]``: the median raw score per task."""

    def markdown(self) -> str:
        """The report's tables (one per metric), as in benchmarks/README."""
        lines = []
        for metric, rows in self.aggregates.items():
            lines += [
                f"**{metric}** (normalised: 0 random policy, 1 uniform SEARL's median; {len(self.seeds)} seeds x "
                f"{len(self.tasks)} tasks)",
                "",
                "| controller | IQM [95 % CI] | median | mean | IQM - uniform [95 % CI] | P(better than uniform) | "
                + " | ".join(f"median raw {t}" for t in self.tasks)
                + " |",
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

    :param reps: bootstrap replications.
    :param seed: seeds the bootstrap (:func:`bootstrap_interval`): the same runs and seed give the same intervals.
    """
    require_bench_extra(plots=False)
    from rliable import metrics

    runs = list(runs)
    controllers = list(dict.fromkeys(["uniform", *controllers]))
    tasks, seeds = list(tasks), [int(s) for s in seeds]
    scores: dict[str, dict[str, np.ndarray]] = {}
    aggregates: dict[str, dict[str, dict[str, Any]]] = {}
    raw_medians: dict[str, dict[str, list[float]]] = {}
    for metric in METRICS:
        low, high = normalisers(runs, tasks, seeds, metric)
        raw = {c: score_matrix(runs, c, tasks, seeds, metric) for c in controllers}
        norm = {c: (m - low) / (high - low) for c, m in raw.items()}
        scores[metric] = norm
        raw_medians[metric] = {c: np.median(m, axis=0).tolist() for c, m in raw.items()}

        def iqm(x: np.ndarray) -> np.ndarray:
            return np.array([metrics.aggregate_iqm(x)])

        def iqm_difference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            return np.array([metrics.aggregate_iqm(x) - metrics.aggregate_iqm(y)])

        iqm_ci = {c: bootstrap_interval(iqm, [norm[c]], reps, seed) for c in controllers}
        # Paired by seed: one bootstrap draw resamples the same seeds (within each task) for both.
        diff_ci = {c: bootstrap_interval(iqm_difference, [norm[c], norm["uniform"]], reps, seed) for c in controllers}
        diff = {c: iqm_difference(norm[c], norm["uniform"]) for c in controllers}
        aggregates[metric] = {
            c: {
                "iqm": float(iqm(norm[c])[0]),
                "iqm_ci": [float(v) for v in iqm_ci[c][:, 0]],
                "median": float(np.median(norm[c])),
                "mean": float(np.mean(norm[c])),
                "iqm_minus_uniform": float(diff[c][0]),
                "iqm_minus_uniform_ci": [float(v) for v in diff_ci[c][:, 0]],
                "p_improvement": float(metrics.probability_of_improvement(norm[c], norm["uniform"])),
            }
            for c in controllers
        }
    return Report(controllers, tasks, seeds, scores, aggregates, raw_medians)


# ------------------------------------------------------------------------------------------------------ plots
def plot_report(
    report: Report, runs: Iterable[Mapping[str, Any]], out: str | os.PathLike, reps: int = 500
) -> list[Path]:
    """Write the benchmark's figures into ``out``: IQM with 95 % CIs, performance profiles, and for every
    controller but the fixed ones its operator choice against budget spent and fitness rank."""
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
    points = {c: np.array([report.aggregates[m][c]["iqm"] for m in METRICS]) for c in report.controllers}
    intervals = {c: np.array([report.aggregates[m][c]["iqm_ci"] for m in METRICS]).T for c in report.controllers}
    fig, _ = plot_utils.plot_interval_estimates(
        points,
        intervals,
        metric_names=[f"IQM {m}" for m in METRICS],
        algorithms=report.controllers,
        subfigure_width=4.0,
        xlabel_y_coordinate=-0.35,
        xlabel="normalised score (0: random policy, 1: uniform SEARL)",
    )
    written.append(out / "iqm.png")
    fig.savefig(written[-1], bbox_inches="tight", dpi=120)
    plt.close(fig)

    taus = np.linspace(-0.5, 1.5, 81)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 3.5))
    for ax, metric in zip(np.atleast_1d(axes), METRICS):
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
        labels = list(report.scores[METRICS[0]])
    np.atleast_1d(axes)[0].legend(handles, labels, loc="lower left", fontsize="small")
    fig.tight_layout()
    written.append(out / "performance_profiles.png")
    fig.savefig(written[-1], dpi=120)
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
        fig.suptitle(f"{name}: operator chosen, test tasks")
        fig.tight_layout()
        written.append(out / f"operators_{name}.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written


# --------------------------------------------------------------------------------------------- one call
REPORT_FILE = "report.md"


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
) -> tuple[Report, list[Path]]:
    """Run ``controllers`` (:func:`run_benchmark`), add the packaged reference runs of the controllers not run
    here (``use_reference``, the test split of an unchanged spec), aggregate, and write ``report.md``,
    ``report.json`` and (``plots``) the figures under ``out/plots``.

    :returns: the report and the paths written.
    :raises ValueError: no ``uniform`` runs to normalise with (run ``uniform`` too, or use the reference).
    """
    require_bench_extra(plots)  # before hours of runs, not after them
    runs = run_benchmark(controllers, out, spec, split, workers, learned, progress)
    names = list(controllers)
    if use_reference and split == "test":
        extra = [r for r in reference_runs(spec) if r["controller"] not in {*names, "random"}]
        runs += extra
        names += list(dict.fromkeys(r["controller"] for r in extra))
    if not any(r["controller"] == "uniform" for r in runs):
        raise ValueError(
            "scores are normalised by uniform SEARL's median: add 'uniform' to the controllers (packaged reference "
            f"runs exist only for the test split of {', '.join(BENCHMARKS)})"
        )
    report = aggregate(runs, names, spec.tasks(split), spec.seeds, reps=reps)
    out = Path(out)
    header = (
        f"# Controller benchmark {spec.version}, {split} tasks\n\n"
        f"Tasks: {', '.join(spec.tasks(split))}; seeds {list(spec.seeds)}; settings {dict(spec.settings)}.\n\n"
    )
    written = [out / REPORT_FILE, out / "report.json"]
    written[0].write_text(header + report.markdown())
    written[1].write_text(json.dumps({"spec": spec.as_dict(), "split": split, **report.to_json()}, indent=2))
    if plots:
        written += plot_report(report, runs, out / "plots", reps=min(reps, 500))
    return report, written


def score(
    controller: ControllerFactory,
    name: str | None = None,
    out: str | os.PathLike | None = None,
    spec: BenchmarkSpec = BENCHMARK,
    workers: int = 1,
    plots: bool = False,
    reps: int = 2000,
) -> Report:
    """Score a new controller on the test tasks against the packaged reference runs of the shipped ones.

    :param controller: ``factory(env, seed) -> controller`` (a class taking ``(env, seed)`` works); picklable
        (defined at a module's top level) when ``workers > 1``.
    :param out: where its runs and report go (default ``bench-<name>`` here); running again resumes.
    """
    name = name or getattr(controller, "__name__", "controller")
    if not reference_runs(spec):
        raise ValueError(f"no reference runs are packaged for {spec.version}: run the reference controllers too")
    report, _ = benchmark({name: controller}, out or f"bench-{name}", spec, "test", workers, plots=plots, reps=reps)
    return report


__all__ = [
    "BENCHMARK",
    "BENCHMARKS",
    "BENCHMARK_V1",
    "REFERENCE_DIR",
    "BenchmarkSpec",
    "Report",
    "SavedController",
    "UniformOver",
    "aggregate",
    "benchmark",
    "bootstrap_interval",
    "anytime_score",
    "plot_report",
    "random_return",
    "read_runs",
    "reference_runs",
    "run_benchmark",
    "run_one",
    "score",
]
