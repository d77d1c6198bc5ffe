"""Drawing helpers and the fixed colours every figure of :mod:`autorl_gym.app.plots` shares."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from autorl_gym.config import OPERATORS

# One fixed colour per operator, so every figure (and every run) reads the same.
OPERATOR_COLORS = {
    "noop": "#9e9e9e",
    "gaussian": "#1f77b4",
    "activation": "#2ca02c",
    "architecture": "#ff7f0e",
    "hyperparameter": "#d62728",
    "init": "white",
}
SPARE_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
ACTOR_COLOR, CRITIC_COLOR, NODES_COLOR = "#d62728", "#1f77b4", "#2ca02c"  # paper fig. 4: actor red, critic blue
DPI = 120


def load_matplotlib():
    try:
        import matplotlib
    except ImportError as exc:
        raise ImportError(
            "plotting needs matplotlib: pip install 'autorl-gym[plot]' (or pip install matplotlib)"
        ) from exc
    return matplotlib


def figure(width: float, height: float, nrows: int = 1, sharex: bool = False, height_ratios=None):
    load_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=True, gridspec_kw={"height_ratios": height_ratios})
    return fig, axes


def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI)
    return path


def finite_line(ax, xs, ys, **style) -> None:
    """Plot only the points with a finite y (diverged members and untested elites are skipped)."""
    points = [(x, y) for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y)]
    if points:
        ax.plot([p[0] for p in points], [p[1] for p in points], **style)


def interaction_axis(ax) -> None:
    from matplotlib.ticker import EngFormatter

    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_xlabel("environment interactions (whole population)")


def integer_axis(axis) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def operator_names(lineage: list[dict[str, Any]]) -> list[str]:
    """The known operators in code order, then any other logged name (new operators) in order of appearance."""
    seen = [r["operator"] for r in lineage if r.get("operator") not in (None, "init")]
    extra = [n for n in dict.fromkeys(seen) if n not in OPERATORS]
    return list(OPERATORS) + extra


def operator_color(name: str, names: list[str]) -> str:
    """The fixed colour of a known operator; spare colours, in order, for operators added later."""
    if name in OPERATOR_COLORS:
        return OPERATOR_COLORS[name]
    extra = [n for n in names if n not in OPERATOR_COLORS]
    return SPARE_COLORS[extra.index(name) % len(SPARE_COLORS)] if name in extra else "#7f7f7f"


def step_label(record: dict[str, Any]) -> str:
    """A short label of the operator (and argument) that made this member, e.g. ``arch +32@L0``, ``critic lr x0.8``."""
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
