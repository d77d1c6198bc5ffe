"""Plots of a run directory: every PNG is written and valid, edge cases (generation 0 only, nan/-inf) draw."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from autorl_gym.app import plots  # noqa: E402
from autorl_gym.app.runner import RunDirectory, run_experiment  # noqa: E402
from autorl_gym.config import SEARLConfig  # noqa: E402
from autorl_gym.selection import tournament_select  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DRAWERS = (plots.plot_elite_return, plots.plot_hyperparameters, plots.plot_operators, plots.plot_lineage)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A real, tiny run: 3 members on Pendulum, 3 generations (0, 1, 2)."""
    out = tmp_path_factory.mktemp("plots") / "run"
    cfg = SEARLConfig.from_kwargs(
        task="Pendulum-v1",
        population_size=3,
        budget=1500,
        min_eval_steps=50,
        hidden_sizes=[8],
        test_episodes=1,
        verbosity="quiet",
        torch_threads=1,
        seed=3,
        out=str(out),
    )
    run_experiment(cfg)
    return out


def _assert_png(path):
    import matplotlib.image

    assert path.is_file() and path.stat().st_size > 0
    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert image.shape[0] >= 200 and image.shape[1] >= 200


def _derived_run(src, dst, keep=lambda record: True, edit=lambda record: record, edit_row=lambda row: row):
    """A copy of run directory ``src`` with lineage records filtered/edited and progress rows edited."""
    dst.mkdir()
    shutil.copy(src / "config.yaml", dst / "config.yaml")
    records = [edit(r) for r in RunDirectory(src).read_lineage() if keep(r)]
    with open(dst / "lineage.jsonl", "w", encoding="utf-8") as f:
        f.writelines(json.dumps(r, allow_nan=True) + "\n" for r in records)
    generations = {r["generation"] for r in records}
    with open(src / "progress.csv", newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = [edit_row(row) for row in reader if int(row["generation"]) in generations]
        fields = reader.fieldnames
    with open(dst / "progress.csv", "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return dst


def test_plot_run_writes_every_png_into_plots_dir(run_dir):
    paths = plots.plot_run(run_dir)
    assert paths == [run_dir / "plots" / name for name in plots.PLOT_FILES]
    for path in paths:
        _assert_png(path)


def test_plot_run_out_dir(run_dir, tmp_path):
    paths = plots.plot_run(RunDirectory(run_dir), out_dir=tmp_path / "figs")
    assert [p.parent for p in paths] == [tmp_path / "figs"] * len(plots.PLOT_FILES)
    for path in paths:
        _assert_png(path)


@pytest.mark.parametrize("draw", DRAWERS, ids=lambda f: f.__name__)
def test_each_plot_alone(run_dir, tmp_path, draw):
    path = tmp_path / "sub" / "figure.png"
    assert draw(str(run_dir), path) == path
    _assert_png(path)


def test_elite_ancestry_follows_parent_links_to_generation_zero(run_dir):
    lineage = RunDirectory(run_dir).read_lineage()
    last = max(r["generation"] for r in lineage)
    chain = plots.elite_ancestry(lineage)
    assert [r["generation"] for r in chain] == list(range(last + 1))
    assert chain[0]["operator"] == "init"
    for parent, child in zip(chain, chain[1:]):
        assert child["parent_id"] == parent["id"]
    final = [r for r in lineage if r["generation"] == last]
    assert chain[-1]["fitness"] == max(r["fitness"] for r in final)


def test_elite_ancestry_picks_the_member_selection_kept(run_dir):
    """Our 'best member' rule is the one selection used: slot 0 of generation g+1 is a clone of it."""
    lineage = RunDirectory(run_dir).read_lineage()
    last = max(r["generation"] for r in lineage)
    for g in range(last):
        upto = [r for r in lineage if r["generation"] <= g]
        elite_next = next(r for r in lineage if r["generation"] == g + 1 and r["slot"] == 0)
        assert plots.elite_ancestry(upto)[-1]["id"] == elite_next["parent_id"]


def test_elite_ancestry_ties_and_non_finite():
    def rec(generation, slot, id_, parent, fitness):
        return {
            "generation": generation,
            "slot": slot,
            "id": id_,
            "parent_id": parent,
            "fitness": fitness,
            "operator": "init" if parent is None else "noop",
        }

    lineage = [
        rec(0, 0, 0, None, -5.0),
        rec(0, 1, 1, None, 1.0),
        rec(0, 2, 2, None, math.nan),
        rec(1, 0, 3, 1, math.nan),
        rec(1, 1, 4, 0, 2.0),
        rec(1, 2, 5, 1, 2.0),
        rec(1, 3, 6, 1, -math.inf),
    ]
    assert [r["id"] for r in plots.elite_ancestry(lineage)] == [0, 4]  # first of the tied 2.0s
    for bad in ([math.nan, -math.inf], [-math.inf, math.nan], [math.nan, math.nan, 0.0]):
        members = [rec(0, slot, slot, None, f) for slot, f in enumerate(bad)]
        kept = tournament_select(np.array(bad), 1, np.random.default_rng(0))[0]  # the elite selection keeps
        assert plots.elite_ancestry(members)[0]["id"] == kept
    assert plots.elite_ancestry([]) == []


def test_generation_zero_only(run_dir, tmp_path):
    only0 = _derived_run(run_dir, tmp_path / "gen0", keep=lambda r: r["generation"] == 0)
    for path in plots.plot_run(only0):
        _assert_png(path)
    assert [r["generation"] for r in plots.elite_ancestry(RunDirectory(only0).read_lineage())] == [0]


def test_non_finite_fitness_is_skipped(run_dir, tmp_path):
    def edit(record):
        if record["slot"] == 0:
            record["fitness"] = math.nan
        elif record["generation"] == 1:
            record["fitness"] = -math.inf
        return record

    def edit_row(row):
        if row["generation"] == "1":
            row.update(best_fitness="-inf", mean_fitness="nan", median_fitness="", elite_test_return="nan")
        return row

    broken = _derived_run(run_dir, tmp_path / "nan", edit=edit, edit_row=edit_row)
    for path in plots.plot_run(broken):
        _assert_png(path)
    chain = plots.elite_ancestry(RunDirectory(broken).read_lineage())
    assert chain[-1]["slot"] != 0 and math.isfinite(chain[-1]["fitness"])


def test_missing_logs_are_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="progress.csv and lineage.jsonl missing"):
        plots.plot_run(tmp_path)


def test_missing_matplotlib_names_the_extra(run_dir, tmp_path, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"autorl-gym\[plot\]"):
        plots.plot_run(run_dir, out_dir=tmp_path)
