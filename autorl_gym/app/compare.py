"""Compare HPO methods across run directories: the paper's fair-evaluation figure (figure 2).

``autorl-gym compare DIR... --out FILE.png`` reads every run directory's ``config.yaml`` and
``progress.csv`` and groups the runs into lines by (task, label). The label is the method plus every
setting that differs from that method's preset (:func:`~autorl_gym.app.run_labels.run_label`, e.g.
``searl shared_replay=False``, ``random-search trials=20``); run bookkeeping (seed, out, budget, validation
schedule..., :data:`~autorl_gym.app.run_labels.IGNORED_FIELDS`) never splits a line, so the seeds of one
configuration form one line. Where the runs of one task used different algorithms (TD3 and SAC on a ``Box``
task), the labels of that task name the algorithm too (``searl algorithm=sac``, :func:`group_runs`), so that runs
of different algorithms never share a line.

Every method's ``progress.csv`` is read the same way: ``interactions`` is everything the whole method
spent so far (for random search the top-level file is already the best trial's curve against all trials'
interactions), ``elite_test_return`` the noise-free validated return of the elite (``nan`` where the
elite was not validated). A run's curve is the step function "the latest validated return at
interactions <= x", defined from its first validated row to its last row. A line's mean, std (over seeds,
``ddof=0``), min and max are taken on a common grid of log-spaced x values (:func:`common_grid`); at a grid
x outside a run's curve that run does not count (the CSV's ``runs``).

The computation (:func:`load_runs`, :func:`group_runs`, :func:`aggregate`, :func:`first_crossing`,
:func:`write_csv`, :func:`summary_rows`) needs no matplotlib; :func:`draw_comparison` draws the figure.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.app.run_labels import run_label, with_algorithms
from autorl_gym.config import SEARLConfig

GRID_POINTS = 200
"""Points of the common log-spaced interaction grid of each line."""

CSV_COLUMNS = ("task", "label", "interactions", "mean", "std", "min", "max", "runs")
"""Columns of the CSV written next to the figure, one row per line and grid point."""


class CompareError(ValueError):
    """A run directory that cannot be compared (no config, no progress, nothing validated)."""


@dataclass
class ComparedRun:
    """One run directory's fair-evaluation curve."""

    path: Path
    task: str
    label: str
    interactions: np.ndarray
    """Interactions of every row (positive and finite), ascending."""
    returns: np.ndarray
    """``elite_test_return`` of the same rows (``nan``: not validated)."""
    algorithm: str = "auto"
    """The inner algorithm its ``config.yaml`` records (resolved; a random search or TPE records ``"auto"``)."""

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def validated(self) -> np.ndarray:
        """Mask of the rows with a finite validated return."""
        return np.isfinite(self.returns)

    @property
    def first_x(self) -> float:
        """Interactions of the first validated row: where the curve starts."""
        return float(self.interactions[self.validated][0])

    @property
    def last_x(self) -> float:
        """Interactions of the last row: where the curve ends."""
        return float(self.interactions[-1])

    @property
    def final_return(self) -> float:
        """The last finite validated return."""
        return float(self.returns[self.validated][-1])

    def values(self, xs: Sequence[float] | np.ndarray) -> np.ndarray:
        """The step function at ``xs``: the latest validated return at interactions <= x; ``nan`` before the first
        validated row and after the last row.

        :param xs: interactions at which to read the curve.
        """
        xs = np.asarray(xs, dtype=float)
        vx, vy = self.interactions[self.validated], self.returns[self.validated]
        index = np.searchsorted(vx, xs, side="right") - 1
        out = np.where(index >= 0, vy[np.clip(index, 0, None)], np.nan)
        return np.where(xs <= self.last_x, out, np.nan)


@dataclass
class Curve:
    """One line of the figure: the runs of one (task, label) on their common grid."""

    task: str
    label: str
    runs: list[ComparedRun]
    grid: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray
    count: np.ndarray
    """Runs counted at each grid point."""


def load_run(path: str | Path) -> ComparedRun:
    """Read one run directory's config and fair-evaluation curve.

    :param path: a run directory.
    :raises CompareError: no ``config.yaml`` or ``progress.csv``, an unreadable config, or no validated row.
    """
    rd = RunDirectory(path)
    where = f"run directory {str(rd.path)!r}"
    for needed in (rd.config, rd.progress):
        if not needed.is_file():
            raise CompareError(f"{where} has no {needed.name} (not a run directory, or nothing logged yet)")
    try:
        cfg = SEARLConfig.from_yaml(str(rd.config))
    except (TypeError, ValueError) as exc:
        raise CompareError(f"{where}: {exc}") from exc
    try:
        rows = sorted(rd.read_progress(), key=lambda r: r["interactions"])
    except (RuntimeError, ValueError) as exc:  # a log that is not a regular file, too large, or a link
        raise CompareError(f"{where}: {exc}") from exc
    rows = [r for r in rows if math.isfinite(r["interactions"]) and r["interactions"] > 0]
    x = np.array([r["interactions"] for r in rows], dtype=float)
    y = np.array([r.get("elite_test_return", math.nan) for r in rows], dtype=float)
    if not np.isfinite(y).any():
        raise CompareError(f"{where}: no validated generation in progress.csv (elite_test_return is empty)")
    return ComparedRun(rd.path, cfg.run.task, run_label(cfg), x, y, cfg.run.algorithm)


def load_runs(paths: Iterable[str | Path]) -> list[ComparedRun]:
    """:func:`load_run` of every path (a path given twice counts once).

    :param paths: run directories.
    :raises CompareError: as :func:`load_run`.
    """
    seen, runs = set(), []
    for path in paths:
        key = Path(path).resolve()
        if key not in seen:
            seen.add(key)
            runs.append(load_run(path))
    return runs


def group_runs(runs: Iterable[ComparedRun]) -> dict[tuple[str, str], list[ComparedRun]]:
    """Runs by (task, label), in order of first appearance; where one task's runs used different algorithms,
    by (task, label with the algorithm) (:func:`~autorl_gym.app.run_labels.with_algorithms`).

    :param runs: the runs, as :func:`load_runs` reads them.
    """
    runs = list(runs)
    labels = with_algorithms([(r.task, r.label, r.algorithm) for r in runs])
    groups: dict[tuple[str, str], list[ComparedRun]] = {}
    for run, label in zip(runs, labels):
        run = run if label == run.label else dataclasses.replace(run, label=label)
        groups.setdefault((run.task, run.label), []).append(run)
    return groups


def common_grid(runs: Sequence[ComparedRun], points: int = GRID_POINTS) -> np.ndarray:
    """``points`` log-spaced interactions from the earliest first validated row to the latest last row
    (both ends exact; one point if they are equal).

    :param runs: the runs of one line (at least one).
    :param points: how many grid points.
    """
    low, high = min(r.first_x for r in runs), max(r.last_x for r in runs)
    if high <= low:
        return np.array([low])
    grid = np.geomspace(low, high, points)
    grid[0], grid[-1] = low, high
    return grid


def aggregate(runs: Sequence[ComparedRun], points: int = GRID_POINTS) -> Curve:
    """Mean, std (``ddof=0``), min, max and number of counted runs of the runs' step functions on their grid.

    :param runs: the runs of one (task, label), at least one.
    :param points: points of their grid (:func:`common_grid`).
    """
    grid = common_grid(runs, points)
    values = np.array([r.values(grid) for r in runs])  # runs x grid, nan where a run does not count
    count = np.isfinite(values).sum(axis=0)
    stats = {name: np.full(len(grid), np.nan) for name in ("mean", "std", "min", "max")}
    counted = count > 0
    if counted.any():
        v = values[:, counted]
        stats["mean"][counted] = np.nanmean(v, axis=0)
        stats["std"][counted] = np.nanstd(v, axis=0)
        stats["min"][counted] = np.nanmin(v, axis=0)
        stats["max"][counted] = np.nanmax(v, axis=0)
    return Curve(runs[0].task, runs[0].label, list(runs), grid, count=count, **stats)


def curves_of(runs: Iterable[ComparedRun], points: int = GRID_POINTS) -> list[Curve]:
    """One :class:`Curve` per (task, label) group.

    :param runs: the runs, as :func:`load_runs` reads them.
    :param points: points of each line's grid.
    """
    return [aggregate(group, points) for group in group_runs(runs).values()]


def first_crossing(curve: Curve, target: float) -> float | None:
    """The smallest grid x where the mean reaches ``target`` (``mean >= target``); None if it never does.

    :param curve: one line.
    :param target: the return to reach.
    """
    reached = np.flatnonzero(np.isfinite(curve.mean) & (curve.mean >= target))
    return float(curve.grid[reached[0]]) if reached.size else None


def write_csv(curves: Iterable[Curve], path: str | Path) -> Path:
    """The data behind the figure (:data:`CSV_COLUMNS`); an x where no run counts has empty statistics.

    :param curves: the lines.
    :param path: the CSV to write (its folder is made if missing).
    :return: ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def cell(value: float) -> Any:
        return float(value) if math.isfinite(value) else ""

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for c in curves:
            for i, x in enumerate(c.grid):
                stats = (cell(c.mean[i]), cell(c.std[i]), cell(c.min[i]), cell(c.max[i]))
                writer.writerow((c.task, c.label, float(x), *stats, int(c.count[i])))
    return path


def summary_rows(curves: Iterable[Curve], target: float | None = None) -> list[dict[str, Any]]:
    """Per line: runs, the final validated returns' median, min and max, the last interactions and (with a
    ``target``) the interactions at which the mean first reaches it (``None``: not reached).

    :param curves: the lines.
    :param target: a return to report the first crossing of (``None``: none).
    """
    rows = []
    for c in curves:
        finals = [r.final_return for r in c.runs]
        rows.append(
            {
                "task": c.task,
                "label": c.label,
                "runs": len(c.runs),
                "final_median": float(np.median(finals)),
                "final_min": float(min(finals)),
                "final_max": float(max(finals)),
                "interactions": float(c.grid[-1]),
                "reaches_target_at": first_crossing(c, target) if target is not None else None,
            }
        )
    return rows


def format_summary(rows: list[dict[str, Any]], target: float | None = None) -> str:
    """:func:`summary_rows` as a text table.

    :param rows: :func:`summary_rows`.
    :param target: the ``target`` the rows were made with (adds its column).
    """
    header = ["task", "label", "runs", "final elite test return: median [min..max]", "interactions"]
    if target is not None:
        header.append(f"mean reaches {target:g} at")
    table = [header]
    for r in rows:
        line = [
            r["task"],
            r["label"],
            str(r["runs"]),
            f"{r['final_median']:.2f} [{r['final_min']:.2f}..{r['final_max']:.2f}]",
            f"{r['interactions']:,.0f}",
        ]
        if target is not None:
            at = r["reaches_target_at"]
            line.append("not reached" if at is None else f"{at:,.0f}")
        table.append(line)
    return text_table(table, {2, 4, 5})


def compare_runs(
    paths: Iterable[str | Path], out: str | Path, target: float | None = None, points: int = GRID_POINTS
) -> tuple[Path, Path, str]:
    """Load, group and aggregate the runs; write the figure (``out``, a .png) and its CSV (same stem).

    :param paths: run directories.
    :param out: the figure to write (.png).
    :param target: also report where each line's mean first reaches this return.
    :param points: points of each line's grid.
    :return: the PNG path, the CSV path and the summary table (text).
    :raises CompareError: a run directory that cannot be compared, or ``out`` not a .png.
    :raises ImportError: matplotlib is not installed (checked before anything is written).
    """
    from autorl_gym.app.plot_style import load_matplotlib

    out = Path(out)
    if out.suffix.lower() != ".png":
        raise CompareError(f"the figure must be a .png file, got {str(out)!r}")
    load_matplotlib()
    curves = curves_of(load_runs(paths), points)
    csv_path = write_csv(curves, out.with_suffix(".csv"))
    draw_comparison(curves, out)
    return out, csv_path, format_summary(summary_rows(curves, target), target)


def draw_comparison(curves: Sequence[Curve], path: str | Path) -> Path:
    """Draw the fair-evaluation figure: one subplot per task, x = interactions (log), per line every seed's curve
    dashed, the mean solid and mean +- std shaded; one colour per label, the same in every subplot.

    :param curves: the lines, as :func:`curves_of` makes them.
    :param path: the PNG to write.
    :return: ``path``.
    :raises ImportError: matplotlib is not installed.
    """
    from autorl_gym.app.plot_style import DPI, interaction_axis, load_matplotlib, save

    load_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter, NullFormatter

    tasks = list(dict.fromkeys(c.task for c in curves))
    labels = list(dict.fromkeys(c.label for c in curves))
    palette = [f"C{i}" for i in range(10)]
    color = {label: palette[i % len(palette)] for i, label in enumerate(labels)}
    ncols = min(3, len(tasks))
    nrows = math.ceil(len(tasks) / ncols)
    legend_cols = 1 if max(map(len, labels)) > 30 else min(3, len(labels))
    width = max(6.0 * ncols, 1.0 + 0.065 * max(map(len, labels)) * legend_cols)  # long labels need the room
    fig = Figure(figsize=(width, 4.2 * nrows + 0.6 + 0.2 * len(labels) / legend_cols), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    handles = {}
    for ax, task in zip(axes, tasks):
        for c in (c for c in curves if c.task == task):
            col = color[c.label]
            for run in c.runs:
                ok = run.validated
                xs = [*run.interactions[ok], run.last_x]
                ys = [*run.returns[ok], run.final_return]
                ax.plot(xs, ys, color=col, lw=0.8, ls="--", alpha=0.55, drawstyle="steps-post")
            band = c.count > 0
            low, high = c.mean - c.std, c.mean + c.std
            ax.fill_between(c.grid, low, high, where=band, step="post", color=col, alpha=0.18, lw=0)
            (line,) = ax.plot(c.grid, c.mean, color=col, lw=2.0, drawstyle="steps-post")
            handles.setdefault(c.label, line)
        ax.set_xscale("log")
        interaction_axis(ax)
        low, high = ax.get_xlim()
        ax.xaxis.set_minor_formatter(EngFormatter(sep="") if high / low < 10 else NullFormatter())
        ax.set_xlabel("environment interactions (everything the method spent)")
        ax.set_ylabel("elite test return (noise-free)")
        ax.set_title(task)
        ax.grid(alpha=0.3, which="both")
    for ax in axes[len(tasks) :]:
        ax.set_axis_off()
    fig.legend(
        [handles[label] for label in labels],
        labels,
        loc="outside lower center",
        ncols=legend_cols,
        fontsize=8,
        frameon=False,
        title="mean over seeds (solid), +- std (band), each seed (dashed)",
        title_fontsize=8,
    )
    return save(fig, Path(path))


def text_table(table: list[list[str]], numeric: set[int]) -> str:
    """Rows of cells as aligned text columns, two spaces apart.

    :param table: the rows, the header first, each the same number of cells.
    :param numeric: the indices of the columns aligned right (numbers); the others are aligned left.
    """
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    return "\n".join(
        "  ".join(
            cell.rjust(w) if i in numeric else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths))
        ).rstrip()
        for row in table
    )
