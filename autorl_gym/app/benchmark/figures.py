"""The benchmark's figures: IQM with 95 % intervals, performance profiles, and each controller's operator choice."""

from __future__ import annotations

import io
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.app.benchmark.runs import _refuse_links
from autorl_gym.app.benchmark.stats import METRICS, Report, bootstrap_interval, require_bench_extra
from autorl_gym.checkpoint import atomic_write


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
