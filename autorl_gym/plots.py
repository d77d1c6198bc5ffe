"""Plots of a finished (or running) run directory, written as PNG files.

:func:`plot_run` writes all of them into ``RUN_DIR/plots/``::

    elite_return.png     elite test return and population fitness vs ALL environment interactions
    hyperparameters.png  hidden nodes, actor lr, critic lr of every member over interactions (paper fig. 4)
    operators.png        how often each mutation operator was applied, per generation
    lineage.png          the ancestry of the final elite back to generation 0, with each step's operator

Each plot also has its own function (``plot_elite_return(run_dir, path)``...).
Everything is read from ``progress.csv`` and ``lineage.jsonl`` (see
:mod:`autorl_gym.runner`), so a run can be plotted while it is still going.
Non-finite fitness (a diverged member's ``nan`` or ``-inf``) is left out of
every curve. matplotlib is the optional extra ``plot``; it is imported only
here, and figures are drawn on the Agg canvas without ``pyplot``, so plotting
never switches the caller's matplotlib backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autorl_gym.config import OPERATORS
from autorl_gym.runner import RunDirectory

PLOT_FILES: tuple[str, ...] = ("elite_return.png", "hyperparameters.png", "operators.png", "lineage.png")
"""File names :func:`plot_run` writes, in this order."""

# One fixed colour per operator, so every figure (and every run) reads the same.
_OPERATOR_COLORS = {
    "noop": "#9e9e9e",
    "gaussian": "#1f77b4",
    "activation": "#2ca02c",
    "architecture": "#ff7f0e",
    "hyperparameter": "#d62728",
    "init": "white",
}
_SPARE_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
_ACTOR_COLOR, _CRITIC_COLOR, _NODES_COLOR = "#d62728", "#1f77b4", "#2ca02c"  # paper fig. 4: actor red, critic blue
_DPI = 120


@dataclass
class _Run:
    """The logs of one run directory, parsed once for all plots."""

    name: str
    progress: list[dict[str, float]]
    lineage: list[dict[str, Any]]
    interactions: dict[int, float]  # generation -> interactions spent once it was evaluated
    by_generation: dict[int, list[dict[str, Any]]]  # generation -> its members, by slot

    def generations(self) -> list[int]:
        return sorted(self.by_generation)

    def members(self, generation: int) -> list[dict[str, Any]]:
        return self.by_generation.get(generation, [])

    def fitness_band(self) -> tuple[list[int], list[float], list[float]]:
        """Generations with a finite fitness, and the lowest and highest finite fitness of each."""
        band = [(g, [f for f in map(_fitness, self.members(g)) if math.isfinite(f)]) for g in self.generations()]
        band = [(g, fit) for g, fit in band if fit]
        return [g for g, _ in band], [min(f) for _, f in band], [max(f) for _, f in band]


def plot_run(run_dir: str | Path | RunDirectory, out_dir: str | Path | None = None) -> list[Path]:
    """Write every plot of a run directory as PNG and return their paths.

    :param run_dir: a run directory (as ``run_experiment`` writes it) holding ``progress.csv`` and ``lineage.jsonl``.
    :param out_dir: where the PNGs go; default ``RUN_DIR/plots/`` (created if missing).
    :return: the written files, in the order of :data:`PLOT_FILES`.
    :raises FileNotFoundError: ``run_dir`` has no logs yet.
    :raises ImportError: matplotlib is not installed.
    """
    _matplotlib()
    run = _load(run_dir)
    out = Path(out_dir) if out_dir is not None else _run_directory(run_dir).path / "plots"
    out.mkdir(parents=True, exist_ok=True)
    drawers = (_draw_elite_return, _draw_hyperparameters, _draw_operators, _draw_lineage)
    return [_save(draw(run), out / name) for draw, name in zip(drawers, PLOT_FILES)]


def plot_elite_return(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot the elite's noise-free test return, the best and mean fitness and the population's fitness range.

    The x-axis is the fair-evaluation one: all environment interactions the
    whole population has spent when each generation's evaluation ended.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return _save(_draw_elite_return(_load(run_dir)), Path(path))


def plot_hyperparameters(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot every member's total hidden nodes, actor lr and critic lr (log scale) over interactions.

    One faint line per population slot; the final elite's ancestry (one member
    per generation, see :func:`elite_ancestry`) is drawn thick in black.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return _save(_draw_hyperparameters(_load(run_dir)), Path(path))


def plot_operators(run_dir: str | Path | RunDirectory, path: str | Path) -> Path:
    """Plot how many members each mutation operator was applied to, stacked per generation.

    Generation 0 (the initial population, operator ``init``) has no mutations.

    :param run_dir: the run directory.
    :param path: the PNG to write.
    :return: ``path``.
    """
    return _save(_draw_operators(_load(run_dir)), Path(path))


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
    return _save(_draw_lineage(_load(run_dir)), Path(path))


def elite_ancestry(lineage: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The lineage records of the final elite's ancestors, generation 0 first, one per generation.

    The final population's elite is a clone of the best member of the last
    generation (the first one on ties, ``nan`` below ``-inf``, as selection ranks);
    from there ``parent_id`` links lead back one generation at a time. The
    walk stops early if a parent is missing from the log.

    :param lineage: records as ``RunDirectory.read_lineage()`` returns them.
    :return: the ancestors' records (the last one is the final elite's parent); empty for an empty log.
    """
    if not lineage:
        return []
    by_key = {(int(r["generation"]), r["id"]): r for r in lineage}
    last = max(int(r["generation"]) for r in lineage)
    members = sorted((r for r in lineage if int(r["generation"]) == last), key=lambda r: r["slot"])
    best = max(members, key=lambda r: (_rank_key(r), -r["slot"]))
    chain = [best]
    while chain[-1].get("parent_id") is not None:
        parent = by_key.get((int(chain[-1]["generation"]) - 1, chain[-1]["parent_id"]))
        if parent is None:
            break
        chain.append(parent)
    return chain[::-1]


# ---- drawing -------------------------------------------------------------------------------------------------------


def _draw_elite_return(run: _Run):
    fig, ax = _figure(8.0, 4.6)
    rows = run.progress
    x = [r["interactions"] for r in rows]
    band = [(run.interactions[g], lo, hi) for g, lo, hi in zip(*run.fitness_band()) if g in run.interactions]
    if band:
        ax.fill_between(*zip(*band), color="0.85", label="population fitness range")
    dots = {"marker": "o", "ms": 2.5} if len(rows) <= 40 else {}  # a lone generation needs a marker to show at all
    _finite_line(
        ax,
        x,
        [r["mean_fitness"] for r in rows],
        color="#2ca02c",
        ls=":",
        lw=1.5,
        **dots,
        label="mean fitness (with exploration noise)",
    )
    _finite_line(
        ax,
        x,
        [r["best_fitness"] for r in rows],
        color="#ff7f0e",
        ls="--",
        lw=1.5,
        **dots,
        label="best fitness (with exploration noise)",
    )
    _finite_line(
        ax,
        x,
        [r["elite_test_return"] for r in rows],
        color="#1f77b4",
        lw=2.2,
        marker="o",
        ms=3.5,
        label="elite test return (no exploration noise)",
    )
    _interaction_axis(ax)
    ax.set_ylabel("return")
    ax.set_title(
        f"{run.name}: elite return, " + (f"generations 0-{len(rows) - 1}" if len(rows) > 1 else "generation 0")
    )
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
    else:
        _no_data(ax, "no finite returns logged")
    return fig


def _draw_hyperparameters(run: _Run):
    fig, axes = _figure(8.0, 8.0, nrows=3, sharex=True)
    panels = (
        ("total hidden nodes", lambda r: float(sum(r.get("hidden_sizes") or [])) or math.nan, _NODES_COLOR, False),
        ("actor learning rate", lambda r: _number(r.get("actor_lr")), _ACTOR_COLOR, True),
        ("critic learning rate", lambda r: _number(r.get("critic_lr")), _CRITIC_COLOR, True),
    )
    timed = sorted((r for r in run.lineage if int(r["generation"]) in run.interactions), key=lambda r: r["generation"])
    slots = sorted({r["slot"] for r in timed})
    by_slot = {slot: [r for r in timed if r["slot"] == slot] for slot in slots}
    ancestry = elite_ancestry(run.lineage)
    for ax, (label, value, color, log) in zip(axes, panels):
        for slot, members in by_slot.items():
            xs = [run.interactions[int(r["generation"])] for r in members]
            # Faint: a slot holds a different lineage after every selection, so its line is context, not a story.
            _finite_line(
                ax,
                xs,
                [value(r) for r in members],
                color=color,
                alpha=0.35,
                lw=0.7,
                marker="o",
                ms=2.5,
                mew=0,
                drawstyle="steps-post",
                label="population (one line per slot)" if slot == slots[0] else None,
            )
        chain = [r for r in ancestry if int(r["generation"]) in run.interactions]
        _finite_line(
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
            from matplotlib.ticker import LogFormatterSciNotation

            ax.set_yscale("log")
            ax.yaxis.set_minor_formatter(LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(2, 1)))
            ax.tick_params(axis="y", which="minor", labelsize=7)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both" if log else "major")
        if not ax.has_data():
            _no_data(ax, "not logged")
    if axes[0].has_data():
        axes[0].legend(loc="upper left", fontsize=8, framealpha=0.9)
    _interaction_axis(axes[-1])
    axes[0].set_title(f"{run.name}: hyperparameter schedules")
    return fig


def _draw_operators(run: _Run):
    generations = [g for g in run.generations() if g > 0]
    fig, ax = _figure(max(7.0, min(24.0, 4.0 + 0.12 * len(generations))), 4.4)
    names = _operator_names(run.lineage)
    bottom = [0] * len(generations)
    for name in names:
        counts = [sum(r["operator"] == name for r in run.members(g)) for g in generations]
        if any(counts):
            ax.bar(
                generations,
                counts,
                bottom=bottom,
                width=0.85,
                color=_operator_color(name, names),
                label=f"{name} ({sum(counts)})",
                linewidth=0,
            )
            bottom = [b + c for b, c in zip(bottom, counts)]
    ax.set_xlabel("generation")
    ax.set_ylabel("members mutated")
    ax.set_title(f"{run.name}: mutation operators per generation")
    _integer_axis(ax.xaxis)
    _integer_axis(ax.yaxis)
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
        _no_data(ax, "no mutations yet (generation 0 only)")
    return fig


def _draw_lineage(run: _Run):
    generations = run.generations()
    last = generations[-1] if generations else 0
    fig, (ax, ax_fit) = _figure(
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
    names = _operator_names(run.lineage)
    gx = [int(r["generation"]) for r in ancestry]
    ax.plot(gx, [r["slot"] for r in ancestry], color="black", lw=2.0, zorder=3)
    ax.scatter(
        gx,
        [r["slot"] for r in ancestry],
        s=46,
        c=[_operator_color(r["operator"], names) for r in ancestry],
        edgecolors="black",
        linewidths=0.8,
        zorder=4,
    )
    if ancestry:
        final_id = _final_elite_id(run)
        ax.plot([gx[-1], gx[-1] + 1], [ancestry[-1]["slot"], 0], color="black", lw=1.5, ls="--", zorder=3)
        ax.scatter(gx[-1] + 1, 0, s=160, marker="*", color="gold", edgecolors="black", linewidths=0.8, zorder=5)
        final = "final elite" + (f" #{final_id}" if final_id is not None else "")
        top = ax.secondary_xaxis("top")
        if len(ancestry) <= 150:  # beyond that the labels cannot be read; the colours still tell the operator
            top.set_ticks([*gx, gx[-1] + 1], labels=[*(_step_label(r) for r in ancestry), final])
        else:
            top.set_ticks([gx[-1] + 1], labels=[final])
        top.tick_params(labelsize=7, rotation=90, length=2)
    n_slots = max([r["slot"] for r in run.lineage], default=0) + 1
    ax.set_ylim(n_slots - 0.5, -0.7)  # slot 0 (the elite's slot) on top
    ax.set_xlim(-0.6, last + 1.6)
    _integer_axis(ax.yaxis)
    ax.set_ylabel("population slot")
    handles = [
        ax.scatter([], [], s=46, color=_operator_color(n, names), edgecolors="black", linewidths=0.8, label=n)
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
    _finite_line(
        ax_fit, gx, [_fitness(r) for r in ancestry], color="black", lw=1.8, marker="o", ms=4, label="ancestor's fitness"
    )
    ax_fit.set_xlabel("generation")
    ax_fit.set_ylabel("fitness")
    ax_fit.grid(alpha=0.3)
    _integer_axis(ax_fit.xaxis)
    if ax_fit.has_data():
        ax_fit.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    else:
        _no_data(ax_fit, "no finite fitness logged")
    return fig


# ---- helpers -------------------------------------------------------------------------------------------------------


def _matplotlib():
    try:
        import matplotlib
    except ImportError as exc:
        raise ImportError(
            "plotting needs matplotlib: pip install 'autorl-gym[plot]' (or pip install matplotlib)"
        ) from exc
    return matplotlib


def _figure(width: float, height: float, nrows: int = 1, sharex: bool = False, height_ratios=None):
    _matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=True, gridspec_kw={"height_ratios": height_ratios})
    return fig, axes


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=_DPI)
    return path


def _run_directory(run_dir: str | Path | RunDirectory) -> RunDirectory:
    return run_dir if isinstance(run_dir, RunDirectory) else RunDirectory(run_dir)


def _load(run_dir: str | Path | RunDirectory) -> _Run:
    rd = _run_directory(run_dir)
    missing = [p.name for p in (rd.progress, rd.lineage) if not p.exists()]
    if missing:
        raise FileNotFoundError(
            f"cannot plot {str(rd.path)!r}: {' and '.join(missing)} missing (not a run directory, or no generation logged yet)"
        )
    progress = sorted(rd.read_progress(), key=lambda r: r["generation"])
    interactions = {int(r["generation"]): r["interactions"] for r in progress if math.isfinite(r["interactions"])}
    lineage = rd.read_lineage()
    by_generation: dict[int, list[dict[str, Any]]] = {}
    for record in sorted(lineage, key=lambda r: (r["generation"], r["slot"])):
        by_generation.setdefault(int(record["generation"]), []).append(record)
    return _Run(_task_name(rd), progress, lineage, interactions, by_generation)


def _task_name(rd: RunDirectory) -> str:
    try:
        import yaml

        with open(rd.config, encoding="utf-8") as f:
            return str(yaml.safe_load(f)["run"]["task"])
    except Exception:  # a missing or foreign config only costs the title
        return rd.path.name


def _final_elite_id(run: _Run) -> int | None:
    if not run.progress or not math.isfinite(run.progress[-1].get("elite_id", math.nan)):
        return None
    return int(run.progress[-1]["elite_id"])


def _number(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else math.nan


def _fitness(record: dict[str, Any]) -> float:
    return _number(record.get("fitness"))


def _rank_key(record: dict[str, Any]) -> tuple[bool, float]:
    """Selection's order: by fitness, ``nan`` below everything (even ``-inf``)."""
    fitness = _fitness(record)
    return (not math.isnan(fitness), -math.inf if math.isnan(fitness) else fitness)


def _finite_line(ax, xs, ys, **style) -> None:
    """Plot only the points with a finite y (diverged members and untested elites are skipped)."""
    points = [(x, y) for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y)]
    if points:
        ax.plot([p[0] for p in points], [p[1] for p in points], **style)


def _interaction_axis(ax) -> None:
    from matplotlib.ticker import EngFormatter

    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_xlabel("environment interactions (whole population)")


def _integer_axis(axis) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _operator_names(lineage: list[dict[str, Any]]) -> list[str]:
    """The known operators in code order, then any other logged name (new operators) in order of appearance."""
    seen = [r["operator"] for r in lineage if r.get("operator") not in (None, "init")]
    extra = [n for n in dict.fromkeys(seen) if n not in OPERATORS]
    return list(OPERATORS) + extra


def _operator_color(name: str, names: list[str]) -> str:
    """The fixed colour of a known operator; spare colours, in order, for operators added later."""
    if name in _OPERATOR_COLORS:
        return _OPERATOR_COLORS[name]
    extra = [n for n in names if n not in _OPERATOR_COLORS]
    return _SPARE_COLORS[extra.index(name) % len(_SPARE_COLORS)] if name in extra else "#7f7f7f"


def _step_label(record: dict[str, Any]) -> str:
    """A short label of the operator (and argument) that made this member, e.g. ``arch +32@L0`` or ``critic lr x0.8``."""
    op, arg = record.get("operator"), record.get("argument") or {}
    if op == "architecture":
        change = arg.get("change")
        if change == "add_nodes":
            return f"arch +{arg.get('nodes')}@L{arg.get('layer')}"
        if change == "add_layer":
            return f"arch +layer {arg.get('size')}"
        return "arch (at cap)"
    if op == "hyperparameter" and "name" in arg:
        return f"{str(arg['name']).replace('_lr', '')} lr x{arg.get('factor')}"
    if op == "activation" and "actor" in arg:
        return f"act {arg['actor']}"
    if op == "gaussian":
        return "gauss"
    return str(op)
