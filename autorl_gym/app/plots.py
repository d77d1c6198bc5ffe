"""Plots of a finished (or running) run directory, written as PNG files.

:func:`plot_run` writes all of them into ``RUN_DIR/plots/``::

    elite_return.png     elite test return and population fitness vs ALL environment interactions
    hyperparameters.png  hidden nodes, actor lr, critic lr of every member over interactions (paper fig. 4)
    operators.png        how often each mutation operator was applied, per generation
    lineage.png          the ancestry of the final elite back to generation 0, with each step's operator

:func:`plot_runs_hyperparameters` draws several runs in one figure (``autorl-gym plot DIR DIR...``): every
member's actor lr, critic lr, layers and units, one colour per run (paper figures 4 and 8).

Each plot also has its own function (``plot_elite_return(run_dir, path)``...).
Everything is read from ``progress.csv`` and ``lineage.jsonl`` (see
:mod:`autorl_gym.app.runner`), so a run can be plotted while it is still going.
Non-finite fitness (a diverged member's ``nan`` or ``-inf``) is left out of
every curve. matplotlib is the optional extra ``plot``; it is imported only
here, and figures are drawn on the Agg canvas without ``pyplot``, so plotting
never switches the caller's matplotlib backend.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from autorl_gym.app.plot_style import (
    ACTOR_COLOR,
    CRITIC_COLOR,
    NODES_COLOR,
    figure,
    finite_line,
    integer_axis,
    interaction_axis,
    load_matplotlib,
    no_data,
    operator_color,
    operator_names,
    save,
    step_label,
)
from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.app.run_logs import (
    RunLogs,
    agents_directory,
    elite_ancestry,
    final_elite_id,
    fitness_of,
    layer_count,
    load_logs,
    number,
    run_directory,
    slot_series,
    total_units,
)

PLOT_FILES: tuple[str, ...] = ("elite_return.png", "hyperparameters.png", "operators.png", "lineage.png")
"""File names :func:`plot_run` writes, in this order."""


def plot_run(run_dir: str | Path | RunDirectory, out_dir: str | Path | None = None) -> list[Path]:
    """Write every plot of a run directory as PNG and return their paths.

    :param run_dir: a run directory (as ``run_experiment`` writes it) holding ``progress.csv`` and ``lineage.jsonl``.
    :param out_dir: where the PNGs go; default ``RUN_DIR/plots/`` (created if missing).
    :return: the written files, in the order of :data:`PLOT_FILES`.
    :raises FileNotFoundError: ``run_dir`` has no logs yet.
    :raises ImportError: matplotlib is not installed.
    """
    load_matplotlib()
    run = load_logs(run_dir)
    if out_dir is None:  # the run directory's own plots/, never through a link (RunLinkError)
        out = run_directory(run_dir).own_folder("plots")
    else:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
    drawers = (_draw_elite_return, _draw_hyperparameters, _draw_operators, _draw_lineage)
    return [save(draw(run), out / name) for draw, name in zip(drawers, PLOT_FILES)]


RUNS_HYPERPARAMETERS_FILE = "hyperparameters_runs.png"
"""File name of the several-runs figure of ``autorl-gym plot DIR DIR...`` (:func:`plot_runs_hyperparameters`)."""


def plot_runs_hyperparameters(run_dirs: list[str | Path | RunDirectory], path: str | Path) -> Path:
    """Plot the hyperparameter schedules of every member of every run in one figure (paper figures 4 and 8).

    Four panels over interactions: actor lr and critic lr (log scale), hidden layers and total hidden units;
    one colour per run (legend: directory name and method label, see :func:`autorl_gym.app.run_labels.run_label`),
    one thin line per population slot. The x-axis is everything each method spent: a random search shows its best
    trial's agent against all trials' interactions, as its ``progress.csv``.

    :param run_dirs: run directories, each with ``progress.csv`` and ``lineage.jsonl``.
    :param path: the PNG to write.
    :return: ``path``.
    :raises FileNotFoundError: a run directory has no logs yet.
    :raises ImportError: matplotlib is not installed.
    """
    load_matplotlib()
    runs = []
    for run_dir in run_dirs:
        rd = run_directory(run_dir)
        label = _method_label(rd)
        agents = agents_directory(rd)
        logs = load_logs(agents)
        if agents.path != rd.path:  # a random search's best trial, placed at all trials' interactions (its fair x)
            fair = [r for r in rd.read_progress() if math.isfinite(r["interactions"])]
            logs.interactions = {int(r["generation"]): r["interactions"] for r in fair}
        runs.append((rd.path.name + (f": {label}" if label else ""), logs))
    return save(_draw_runs_hyperparameters(runs), Path(path))


def _method_label(rd: RunDirectory) -> str | None:
    """The run's method label, or None if its config cannot be read (that only costs the legend)."""
    from autorl_gym.app.run_labels import run_label
    from autorl_gym.config import SEARLConfig

    try:
        return run_label(SEARLConfig.from_yaml(str(rd.config)))
    except (TypeError, ValueError):
        return None


def plot_elite_return(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot the elite's noise-free test return, the best and mean fitness and the population's fitness range.

    The x-axis is the fair-evaluation one: all environment interactions the
    whole population has spent when each generation's evaluation ended.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return save(_draw_elite_return(load_logs(run_dir)), Path(path))


def plot_hyperparameters(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot every member's total hidden nodes, actor lr and critic lr (log scale) over interactions.

    One faint line per population slot; the final elite's ancestry (one member
    per generation, see :func:`elite_ancestry`) is drawn thick in black.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return save(_draw_hyperparameters(load_logs(run_dir)), Path(path))


def plot_operators(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot how many members each mutation operator was applied to, stacked per generation.

    Generation 0 (the initial population, operator ``init``) has no mutations.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return save(_draw_operators(load_logs(run_dir)), Path(path))


def plot_lineage(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot the final elite's ancestry: who it descends from and which operator made each step.

    Top: every evaluated member as a dot at (generation, slot), faint links to
    its parent, and the elite's ancestry highlighted, each node coloured by the
    operator that produced it and labelled (top axis) with that operator and
    its argument. Bottom: the ancestry's fitness against the population's range.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return save(_draw_lineage(load_logs(run_dir)), Path(path))


# ---- drawing -------------------------------------------------------------------------------------------------------


def _draw_elite_return(run: RunLogs):
    fig, ax = figure(8.0, 4.6)
    rows = run.progress
    x = [r["interactions"] for r in rows]
    band = [(run.interactions[g], lo, hi) for g, lo, hi in zip(*run.fitness_band()) if g in run.interactions]
    if band:
        ax.fill_between(*zip(*band), color="0.85", label="population fitness range")
    dots = {"marker": "o", "ms": 2.5} if len(rows) <= 40 else {}  # a lone generation needs a marker to show at all
    finite_line(
        ax,
        x,
        [r["mean_fitness"] for r in rows],
        color="#2ca02c",
        ls=":",
        lw=1.5,
        **dots,
        label="mean fitness (with exploration noise)",
    )
    finite_line(
        ax,
        x,
        [r["best_fitness"] for r in rows],
        color="#ff7f0e",
        ls="--",
        lw=1.5,
        **dots,
        label="best fitness (with exploration noise)",
    )
    finite_line(
        ax,
        x,
        [r["elite_test_return"] for r in rows],
        color="#1f77b4",
        lw=2.2,
        marker="o",
        ms=3.5,
        label="elite test return (no exploration noise)",
    )
    interaction_axis(ax)
    ax.set_ylabel("return")
    ax.set_title(
        f"{run.name}: elite return, " + (f"generations 0-{len(rows) - 1}" if len(rows) > 1 else "generation 0")
    )
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
    else:
        no_data(ax, "no finite returns logged")
    return fig


LEARNING_RATE_LABELS = {
    "actor_lr": "actor learning rate",
    "critic_lr": "critic learning rate",
    "alpha_lr": "entropy coefficient learning rate",
    "lr": "learning rate",
}
"""The learning rates a run's records may hold (TD3: actor and critic; SAC: and its entropy coefficient's; DQN:
its one) and their axis labels."""


def learning_rates(*lineages: list[dict[str, Any]]) -> list[str]:
    """The learning rates the records of these runs hold, in :data:`LEARNING_RATE_LABELS` order.

    :param lineages: the ``lineage.jsonl`` records of each run (their first record is read).
    """
    present = {key for lineage in lineages for record in lineage[:1] for key in record}
    return [key for key in LEARNING_RATE_LABELS if key in present] or ["actor_lr", "critic_lr"]


def _rate(key: str):
    return lambda r: number(r.get(key))


def _draw_hyperparameters(run: RunLogs):
    rates = learning_rates(run.lineage)
    fig, axes = figure(8.0, 8.0 if len(rates) > 1 else 6.0, nrows=1 + len(rates), sharex=True)
    colors = (ACTOR_COLOR, CRITIC_COLOR, NODES_COLOR)
    panels = (
        ("total hidden nodes", total_units, NODES_COLOR, False),
        *((LEARNING_RATE_LABELS[key], _rate(key), colors[i % 3], True) for i, key in enumerate(rates)),
    )
    ancestry = elite_ancestry(run.lineage)
    for ax, (label, value, color, log) in zip(axes, panels):
        for i, (xs, ys) in enumerate(slot_series(run, value).values()):
            # Faint: a slot holds a different lineage after every selection, so its line is context, not a story.
            finite_line(
                ax,
                xs,
                ys,
                color=color,
                alpha=0.35,
                lw=0.7,
                marker="o",
                ms=2.5,
                mew=0,
                drawstyle="steps-post",
                label="population (one line per slot)" if i == 0 else None,
            )
        chain = [r for r in ancestry if int(r["generation"]) in run.interactions]
        finite_line(
            ax,
            [run.interactions[int(r["generation"])] for r in chain],
            [value(r) for r in chain],
            color="black",
            lw=2.0,
            marker="o",
            ms=3.5,
            drawstyle="steps-post",
            label="final elite's ancestry",
        )
        if log and ax.has_data():
            _log_axis(ax)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both" if log else "major")
        if not ax.has_data():
            no_data(ax, "not logged")
    if axes[0].has_data():
        axes[0].legend(loc="upper left", fontsize=8, framealpha=0.9)
    interaction_axis(axes[-1])
    axes[0].set_title(f"{run.name}: hyperparameter schedules")
    return fig


def _log_axis(ax) -> None:
    from matplotlib.ticker import LogFormatterSciNotation

    ax.set_yscale("log")
    ax.yaxis.set_minor_formatter(LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(2, 1)))
    ax.tick_params(axis="y", which="minor", labelsize=7)


def _draw_runs_hyperparameters(runs: list[tuple[str, RunLogs]]):
    rates = learning_rates(*(run.lineage for _, run in runs))
    fig, axes = figure(9.0, 10.0 + 0.15 * len(runs), nrows=2 + len(rates), sharex=True)
    panels = (
        *((LEARNING_RATE_LABELS[key], _rate(key), True) for key in rates),
        ("hidden layers", layer_count, False),
        ("total hidden units", total_units, False),
    )
    colors = load_matplotlib().colormaps["tab10" if len(runs) <= 10 else "tab20"]
    for ax, (label, value, log) in zip(axes, panels):
        for i, (name, run) in enumerate(runs):
            color = colors(i % colors.N)
            for j, (xs, ys) in enumerate(slot_series(run, value).values()):
                finite_line(
                    ax,
                    xs,
                    ys,
                    color=color,
                    alpha=0.5,
                    lw=0.8,
                    drawstyle="steps-post",
                    label=name if j == 0 else None,
                )
        if log and ax.has_data():
            _log_axis(ax)
        if not log:
            integer_axis(ax.yaxis)
            ax.set_ylim(bottom=0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both" if log else "major")
        if not ax.has_data():
            no_data(ax, "not logged")
    if axes[0].has_data():
        fig.legend(
            *axes[0].get_legend_handles_labels(),
            loc="outside lower center",
            fontsize=8,
            frameon=False,
            title="run (one line per population slot)",
            title_fontsize=8,
        )
    interaction_axis(axes[-1])
    axes[-1].set_xlabel("environment interactions (everything the method spent)")
    axes[0].set_title(f"hyperparameter schedules of every member, {len(runs)} runs")
    return fig


def _draw_operators(run: RunLogs):
    generations = [g for g in run.generations() if g > 0]
    fig, ax = figure(max(7.0, min(24.0, 4.0 + 0.12 * len(generations))), 4.4)
    names = operator_names(run.lineage)
    bottom = [0] * len(generations)
    for name in names:
        counts = [sum(r["operator"] == name for r in run.members(g)) for g in generations]
        if any(counts):
            ax.bar(
                generations,
                counts,
                bottom=bottom,
                width=0.85,
                color=operator_color(name, names),
                label=f"{name} ({sum(counts)})",
                linewidth=0,
            )
            bottom = [b + c for b, c in zip(bottom, counts)]
    ax.set_xlabel("generation")
    ax.set_ylabel("members mutated")
    ax.set_title(f"{run.name}: mutation operators per generation")
    integer_axis(ax.xaxis)
    integer_axis(ax.yaxis)
    if generations:
        ax.set_xlim(generations[0] - 0.6, generations[-1] + 0.6)
        ax.legend(
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize=8,
            frameon=False,
            title="operator (total)",
            title_fontsize=8,
        )
    else:
        ax.set_xticks([])
        no_data(ax, "no mutations yet (generation 0 only)")
    return fig


def _draw_lineage(run: RunLogs):
    generations = run.generations()
    last = generations[-1] if generations else 0
    fig, (ax, ax_fit) = figure(
        max(8.0, min(30.0, 3.0 + 0.22 * (last + 2))), 7.0, nrows=2, sharex=True, height_ratios=(3, 2)
    )
    from matplotlib.collections import LineCollection

    slot_of = {(int(r["generation"]), r["id"]): r["slot"] for r in run.lineage}
    links = [
        [(g - 1, slot_of[(g - 1, r["parent_id"])]), (g, r["slot"])]
        for r in run.lineage
        if (g := int(r["generation"])) > 0 and (g - 1, r.get("parent_id")) in slot_of
    ]
    if links:
        ax.add_collection(LineCollection(links, colors="0.6", linewidths=0.7, alpha=0.5, zorder=1))
    ax.scatter([r["generation"] for r in run.lineage], [r["slot"] for r in run.lineage], s=10, color="0.7", zorder=2)

    ancestry = elite_ancestry(run.lineage)
    names = operator_names(run.lineage)
    gx = [int(r["generation"]) for r in ancestry]
    ax.plot(gx, [r["slot"] for r in ancestry], color="black", lw=2.0, zorder=3)
    ax.scatter(
        gx,
        [r["slot"] for r in ancestry],
        s=46,
        c=[operator_color(r["operator"], names) for r in ancestry],
        edgecolors="black",
        linewidths=0.8,
        zorder=4,
    )
    if ancestry:
        final_id = final_elite_id(run)
        ax.plot([gx[-1], gx[-1] + 1], [ancestry[-1]["slot"], 0], color="black", lw=1.5, ls="--", zorder=3)
        ax.scatter(gx[-1] + 1, 0, s=160, marker="*", color="gold", edgecolors="black", linewidths=0.8, zorder=5)
        final = "final elite" + (f" #{final_id}" if final_id is not None else "")
        top = ax.secondary_xaxis("top")
        if len(ancestry) <= 150:  # beyond that the labels cannot be read; the colours still tell the operator
            top.set_ticks([*gx, gx[-1] + 1], labels=[*(step_label(r) for r in ancestry), final])
        else:
            top.set_ticks([gx[-1] + 1], labels=[final])
        top.tick_params(labelsize=7, rotation=90, length=2)
    n_slots = max([r["slot"] for r in run.lineage], default=0) + 1
    ax.set_ylim(n_slots - 0.5, -0.7)  # slot 0 (the elite's slot) on top
    ax.set_xlim(-0.6, last + 1.6)
    integer_axis(ax.yaxis)
    ax.set_ylabel("population slot")
    handles = [
        ax.scatter([], [], s=46, color=operator_color(n, names), edgecolors="black", linewidths=0.8, label=n)
        for n in ["init", *names]
        if any(r["operator"] == n for r in ancestry)
    ]
    if handles:
        ax.legend(
            handles=handles,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize=8,
            frameon=False,
            title="step's operator",
            title_fontsize=8,
        )
    ax.set_title(f"{run.name}: ancestry of the final elite")

    band_g, low, high = run.fitness_band()
    if band_g:
        ax_fit.fill_between(band_g, low, high, color="0.88", label="population fitness range")
    finite_line(
        ax_fit,
        gx,
        [fitness_of(r) for r in ancestry],
        color="black",
        lw=1.8,
        marker="o",
        ms=4,
        label="ancestor's fitness",
    )
    ax_fit.set_xlabel("generation")
    ax_fit.set_ylabel("fitness")
    ax_fit.grid(alpha=0.3)
    integer_axis(ax_fit.xaxis)
    if ax_fit.has_data():
        ax_fit.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    else:
        no_data(ax_fit, "no finite fitness logged")
    return fig
