"""Normalised scores and their rliable aggregates: IQM with stratified bootstrap intervals, the difference to
uniform paired by seed, and the report of them."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autorl_gym.app.benchmark.runs import _key

NORMALISERS = ("random", "uniform")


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
