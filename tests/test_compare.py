"""``autorl-gym compare`` (the fair-evaluation figure) and the several-runs views of ``show`` and ``plot``."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from autorl_gym.app.cli import main
from autorl_gym.app.compare import (
    CSV_COLUMNS,
    aggregate,
    curves_of,
    first_crossing,
    format_summary,
    group_runs,
    load_run,
    load_runs,
    summary_rows,
)
from autorl_gym.app.elite_table import architecture_summary
from autorl_gym.app.run_directory import CSV_FIELDS, RunDirectory
from autorl_gym.app.run_labels import run_label, with_algorithms
from autorl_gym.app.run_logs import agents_directory
from autorl_gym.config import SEARLConfig

PNG = b"\x89PNG\r\n\x1a\n"
NAN = math.nan


def make_run(path: Path, rows, config: SEARLConfig | None = None, **settings) -> Path:
    """A run directory with ``config.yaml`` and a ``progress.csv`` of ``(interactions, elite_test_return)`` rows
    (``nan``: the elite was not validated in that generation)."""
    path.mkdir(parents=True)
    cfg = config or SEARLConfig.from_kwargs(task=settings.pop("task", "Pendulum-v1"), **settings)
    cfg.to_yaml(str(path / "config.yaml"))
    rd = RunDirectory(path)
    best = -math.inf
    for generation, (interactions, test) in enumerate(rows):
        best = max(best, test) if math.isfinite(test) else best
        row = {
            "generation": generation,
            "interactions": interactions,
            "elite_test_return": test if math.isfinite(test) else "",
            "best_test_return": best if math.isfinite(best) else "",
        }
        assert set(row) <= set(CSV_FIELDS)
        rd.append_progress(row)
    return path


def invoke(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args])


# ---- labels and grouping -------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("settings", "label"),
    [
        ({}, "searl"),
        ({"seed": 3, "out": "runs/x", "budget": 50_000, "test_every": 5, "test_episodes": 2}, "searl"),
        ({"verbosity": "quiet", "trainer": "sequential", "checkpoint_every": 0, "torch_threads": 1}, "searl"),
        ({"shared_replay": False}, "searl shared_replay=False"),
        ({"operators": ("noop", "architecture", "hyperparameter")}, "searl operators=noop,architecture,hyperparameter"),
        ({"trials": 5}, "searl"),  # trials means nothing outside random search
        ({"method": "pbt"}, "pbt"),
        ({"method": "pbt", "shared_replay": True}, "pbt shared_replay=True"),
        ({"method": "random-search"}, "random-search trials=20"),
        ({"method": "random-search", "trials": 5, "seed": 1}, "random-search trials=5"),
        ({"method": "random-search", "hidden_sizes": (8,), "actor_lr": 1e-4}, "random-search trials=20"),  # drawn
        ({"method": "random-search", "max_units": 256}, "random-search trials=20 max_units=256"),
        ({"method": "tpe", "algorithm": "sac", "alpha_lr": 3e-3}, "tpe trials=20"),  # alpha_lr drawn
        ({"method": "single"}, "single"),
        ({"method": "single", "hidden_sizes": (64, 64), "actor_lr": 3e-4}, "single hidden_sizes=64,64 actor_lr=0.0003"),
    ],
)
def test_run_label(settings, label):
    assert run_label(SEARLConfig.from_kwargs(task="Pendulum-v1", **settings)) == label


def test_label_is_relative_to_the_method_preset_on_the_run_task():
    cfg = SEARLConfig.from_kwargs(task="InvertedPendulum-v5", method="pbt", population_size=8)
    assert run_label(cfg) == "pbt population_size=8"


def test_grouping_by_task_and_label(tmp_path):
    rows = [(100, 1.0), (200, 2.0)]
    made = {
        "searl_0": {"seed": 0},
        "searl_1": {"seed": 1, "out": "elsewhere", "budget": 90_000},
        "ablation": {"shared_replay": False},
        "pbt_0": {"method": "pbt"},
        "pbt_1": {"method": "pbt", "seed": 1},
        "rs": {"method": "random-search", "trials": 4},
        "td3_hopper": {"method": "single", "task": "InvertedPendulum-v5"},
    }
    paths = [make_run(tmp_path / name, rows, **settings) for name, settings in made.items()]
    # a run written before experiment.method existed: no method key, read as SEARL
    old = SEARLConfig.from_kwargs(task="Pendulum-v1", shared_replay=False).to_dict()
    del old["experiment"]["method"]
    legacy = tmp_path / "legacy"
    make_run(legacy, rows)
    (legacy / "config.yaml").write_text(yaml.safe_dump(old))
    paths.append(legacy)

    groups = group_runs(load_runs([*paths, paths[0]]))  # a directory given twice counts once
    assert {key: [r.name for r in runs] for key, runs in groups.items()} == {
        ("Pendulum-v1", "searl"): ["searl_0", "searl_1"],
        ("Pendulum-v1", "searl shared_replay=False"): ["ablation", "legacy"],
        ("Pendulum-v1", "pbt"): ["pbt_0", "pbt_1"],
        ("Pendulum-v1", "random-search trials=4"): ["rs"],
        ("InvertedPendulum-v5", "single"): ["td3_hopper"],
    }


def test_runs_of_different_algorithms_on_one_task_are_different_lines(tmp_path):
    """Regression: a SAC run and TD3 runs of the same method were one line with one label. Where one task's runs
    used several algorithms, its labels name them (a random search records ``"auto"``: what the task picks); a task
    whose runs share one algorithm keeps its labels."""
    rows = [(100, 1.0), (200, 2.0)]
    made = {
        "td3_0": {"algorithm": "td3"},
        "td3_1": {"algorithm": "td3", "seed": 1},
        "sac": {"algorithm": "sac"},
        "sac_ablation": {"algorithm": "sac", "shared_replay": False},
        "rs": {"method": "random-search", "trials": 4},  # "auto": TD3 on Pendulum
        "dqn": {"task": "CartPole-v1", "algorithm": "dqn"},
    }
    paths = [make_run(tmp_path / name, rows, **settings) for name, settings in made.items()]
    groups = group_runs(load_runs(paths))
    assert {key: [r.name for r in runs] for key, runs in groups.items()} == {
        ("Pendulum-v1", "searl algorithm=td3"): ["td3_0", "td3_1"],
        ("Pendulum-v1", "searl algorithm=sac"): ["sac"],
        ("Pendulum-v1", "searl algorithm=sac shared_replay=False"): ["sac_ablation"],
        ("Pendulum-v1", "random-search algorithm=td3 trials=4"): ["rs"],
        ("CartPole-v1", "searl"): ["dqn"],
    }
    assert [c.label for c in curves_of(load_runs(paths[:3]))] == ["searl algorithm=td3", "searl algorithm=sac"]
    assert [c.label for c in curves_of(load_runs(paths[:2]))] == ["searl"]  # one algorithm: no change


def test_an_auto_run_of_a_task_that_cannot_be_made_here_keeps_auto():
    runs = [("Nowhere-v0", "searl", "auto"), ("Nowhere-v0", "searl", "sac")]
    assert with_algorithms(runs) == ["searl algorithm=auto", "searl algorithm=sac"]


# ---- the step-hold grid ----------------------------------------------------------------------------------------------
@pytest.fixture
def two_seeds(tmp_path):
    """Seed a: validated at 200 (10) and 400 (20), not at 100 and 800. Seed b: 300 (0), 600 (30)."""
    a = make_run(tmp_path / "a", [(100, NAN), (200, 10.0), (400, 20.0), (800, NAN)], seed=0)
    b = make_run(tmp_path / "b", [(300, 0.0), (600, 30.0)], seed=1)
    return load_runs([a, b])


def test_a_run_holds_its_latest_validated_return_until_its_last_row(two_seeds):
    a, b = two_seeds
    values = a.values([150, 199.9, 200, 399, 400, 799, 800, 800.1])
    np.testing.assert_array_equal(values, [NAN, NAN, 10, 10, 20, 20, 20, NAN])
    np.testing.assert_array_equal(b.values([299, 300, 600, 601]), [NAN, 0, 30, NAN])
    assert (a.first_x, a.last_x, a.final_return) == (200, 800, 20)
    assert (b.first_x, b.last_x, b.final_return) == (300, 600, 30)


def test_grid_mean_std_and_runs_by_hand(two_seeds):
    curve = aggregate(two_seeds, points=5)
    # log-spaced from the earliest first validation (200) to the latest last row (800)
    np.testing.assert_allclose(curve.grid, [200, 200 * 2**0.5, 400, 400 * 2**0.5, 800])
    assert curve.grid[0] == 200 and curve.grid[-1] == 800
    # 200: a=10 (b not validated yet); 282.8: a=10 (b starts at 300); 400: a=20, b=0; 565.7: a=20, b=0;
    # 800: a=20 (held), b has ended at 600 and no longer counts
    np.testing.assert_array_equal(curve.count, [1, 1, 2, 2, 1])
    np.testing.assert_allclose(curve.mean, [10, 10, 10, 10, 20])
    np.testing.assert_allclose(curve.std, [0, 0, 10, 10, 0])
    np.testing.assert_allclose(curve.min, [10, 10, 0, 0, 20])
    np.testing.assert_allclose(curve.max, [10, 10, 20, 20, 20])
    assert aggregate(two_seeds).grid.shape == (200,)


def test_target_crossing(two_seeds):
    curve = aggregate(two_seeds, points=5)
    assert first_crossing(curve, 10.0) == 200  # reached at the first point (>=)
    assert first_crossing(curve, 15.0) == pytest.approx(800)
    assert first_crossing(curve, 20.0) == pytest.approx(800)
    assert first_crossing(curve, 20.5) is None
    [row] = summary_rows([curve], target=15.0)
    assert row["runs"] == 2 and row["final_median"] == 25 and (row["final_min"], row["final_max"]) == (20, 30)
    assert row["reaches_target_at"] == pytest.approx(800)
    assert "not reached" in format_summary(summary_rows([curve], target=99.0), target=99.0)
    assert summary_rows([curve])[0]["reaches_target_at"] is None


def test_a_gap_where_no_run_counts(tmp_path):
    early = make_run(tmp_path / "early", [(10, 1.0), (20, 3.0)], seed=0)
    late = make_run(tmp_path / "late", [(500, NAN), (1000, 5.0), (2000, 7.0)], seed=1)
    [curve] = curves_of(load_runs([early, late]), points=3)
    np.testing.assert_allclose(curve.grid, [10, 10 * 200**0.5, 2000])
    np.testing.assert_array_equal(curve.count, [1, 0, 1])
    assert curve.mean[0] == 1 and math.isnan(curve.mean[1]) and curve.mean[2] == 7


# ---- the command -----------------------------------------------------------------------------------------------------
def test_compare_writes_the_figure_the_csv_and_the_table(tmp_path, two_seeds):
    pbt = make_run(tmp_path / "pbt", [(400, -5.0), (1600, 40.0)], method="pbt")
    td3 = make_run(tmp_path / "td3", [(50, 1.0), (100, 2.0)], method="single", task="InvertedPendulum-v5")
    out = tmp_path / "figures" / "fair.png"
    result = invoke("compare", tmp_path / "a", tmp_path / "b", pbt, td3, "--out", out, "--target", 15)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[-2:] == [str(out), str(out.with_suffix(".csv"))]
    assert out.read_bytes()[:8] == PNG and out.stat().st_size > 5000
    table = {line.split()[1]: line for line in lines[1:-2]}
    assert set(table) == {"searl", "pbt", "single"}
    assert table["searl"].split()[2] == "2" and "25.00 [20.00..30.00]" in table["searl"]
    # the mean is 10 while both seeds count; past 600 seed b has ended and a alone holds 20
    crossing = first_crossing(aggregate(two_seeds), 15.0)
    grid = aggregate(two_seeds).grid
    assert crossing == grid[grid > 600][0] and 600 < crossing < 610
    assert table["searl"].endswith(f"{crossing:,.0f}") and table["single"].endswith("not reached")
    # pbt's mean: -5 until 1600, where it is 40: reached at its last grid point
    assert table["pbt"].endswith("1,600")

    with open(out.with_suffix(".csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    by_line = {}
    for row in rows:
        by_line.setdefault((row["task"], row["label"]), []).append(row)
    assert list(by_line) == [("Pendulum-v1", "searl"), ("Pendulum-v1", "pbt"), ("InvertedPendulum-v5", "single")]
    searl = by_line[("Pendulum-v1", "searl")]
    assert len(searl) == 200
    assert float(searl[0]["interactions"]) == 200 and float(searl[-1]["interactions"]) == 800
    expected = aggregate(two_seeds)
    np.testing.assert_allclose([float(r["mean"]) for r in searl], expected.mean)
    np.testing.assert_allclose([float(r["std"]) for r in searl], expected.std)
    assert [int(r["runs"]) for r in searl] == expected.count.tolist()
    assert {int(r["runs"]) for r in searl} == {1, 2}
    first = searl[0]
    assert (float(first["mean"]), float(first["std"]), float(first["min"]), float(first["max"])) == (10, 0, 10, 10)


def test_a_gap_where_no_run_counts_has_empty_csv_cells(tmp_path):
    early = make_run(tmp_path / "early", [(10, 1.0), (20, 3.0)], seed=0)
    late = make_run(tmp_path / "late", [(1000, 5.0), (2000, 7.0)], seed=1)
    result = invoke("compare", early, late, "--out", tmp_path / "gap.png")
    assert result.exit_code == 0, result.output
    with open(tmp_path / "gap.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    empty = [r for r in rows if r["runs"] == "0"]
    assert empty and all(r["mean"] == r["std"] == r["min"] == r["max"] == "" for r in empty)


@pytest.mark.parametrize("missing", ["progress.csv", "config.yaml"])
def test_a_directory_without_its_logs_is_one_clear_error(tmp_path, missing):
    good = make_run(tmp_path / "good", [(100, 1.0)])
    bad = make_run(tmp_path / "bad", [(100, 1.0)])
    (bad / missing).unlink()
    result = invoke("compare", good, bad, "--out", tmp_path / "x.png")
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)  # a click error, not a crash
    assert "Traceback" not in result.output and result.output.startswith("Error: ")
    assert f"run directory {str(bad)!r} has no {missing}" in result.output
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "x.csv").exists()


def test_a_run_without_a_validated_row_is_refused(tmp_path):
    never = make_run(tmp_path / "never", [(100, NAN), (200, NAN)])
    result = invoke("compare", never, "--out", tmp_path / "x.png")
    assert result.exit_code == 1 and "no validated generation" in result.output and str(never) in result.output
    with pytest.raises(ValueError, match="no validated generation"):
        load_run(never)


def test_out_must_be_a_png(tmp_path):
    run = make_run(tmp_path / "run", [(100, 1.0)])
    result = invoke("compare", run, "--out", tmp_path / "figure.pdf")
    assert result.exit_code == 2 and "must end with .png" in result.output
    assert invoke("compare", run).exit_code == 2  # --out is required


def test_random_search_agents_are_its_best_trials(tmp_path):
    rd = RunDirectory(tmp_path / "rs")
    rd.trials.mkdir(parents=True)
    with open(rd.progress, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*CSV_FIELDS, "trial", "trial_interactions"], extrasaction="ignore")
        writer.writeheader()
        writer.writerow({"generation": 0, "interactions": 800, "trial": 3, "trial_interactions": 200})
    assert agents_directory(rd).path == rd.trial(3).path
    plain = make_run(tmp_path / "plain", [(100, 1.0)])
    assert agents_directory(plain).path == plain


def test_architecture_summary():
    rows = [
        {"task": "T", "label": "searl", "layers": 1, "mean_units": 100.0},
        {"task": "T", "label": "searl", "layers": 3, "mean_units": 200.0},
        {"task": "T", "label": "pbt", "layers": 2, "mean_units": 50.0},
    ]
    assert architecture_summary(rows) == [
        {"task": "T", "label": "searl", "runs": 2, "layers_mean": 2.0, "layers_std": 1.0, "units_mean": 150.0,
         "units_std": 50.0},
        {"task": "T", "label": "pbt", "runs": 1, "layers_mean": 2.0, "layers_std": 0.0, "units_mean": 50.0,
         "units_std": 0.0},
    ]  # fmt: skip


# ---- end to end: two real runs ---------------------------------------------------------------------------------------
def test_two_real_runs_compare_show_and_plot(tmp_path):
    tiny = ["--task", "Pendulum-v1", "--population-size", "2", "--hidden-sizes", "8", "--min-eval-steps", "50"]
    tiny += ["--budget", "600", "--train-fraction", "0.05", "--min-train-steps", "20", "--test-episodes", "1"]
    dirs = [tmp_path / "seed0", tmp_path / "seed1"]
    for seed, out in enumerate(dirs):
        result = invoke("run", *tiny, "--seed", seed, "--out", out, "--verbosity", "quiet")
        assert result.exit_code == 0, result.output

    label = "searl min_eval_steps=50 train_fraction=0.05 min_train_steps=20 population_size=2 hidden_sizes=8"
    result = invoke("compare", *dirs, "--out", tmp_path / "fair.png", "--target", -1e9)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "fair.png").read_bytes()[:8] == PNG
    with open(tmp_path / "fair.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(r["task"], r["label"]) for r in rows} == {("Pendulum-v1", label)}
    assert max(int(r["runs"]) for r in rows) == 2
    finals = [load_run(d).final_return for d in dirs]
    table = result.output.splitlines()[1]
    assert f"{np.median(finals):.2f} [{min(finals):.2f}..{max(finals):.2f}]" in table
    first_x = min(load_run(d).first_x for d in dirs)
    assert table.endswith(f"{first_x:,.0f}")  # a target below everything is reached at the first point

    result = invoke("show", *dirs, "--json")
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    assert [r["name"] for r in shown] == ["seed0", "seed1"]
    for row in shown:
        assert row["task"] == "Pendulum-v1" and row["label"] == label
        assert row["layers"] == len(row["hidden_sizes"]) >= 1
        assert row["mean_units"] == pytest.approx(np.mean(row["hidden_sizes"]))
        progress = RunDirectory(row["run"]).read_progress()
        assert row["elite_test_return"] == pytest.approx(progress[-1]["elite_test_return"])
        assert row["generation"] == int(progress[-1]["generation"])
    text = invoke("show", *dirs).output
    assert "seed0" in text and "seed1" in text and "2 runs, layers" in text
    assert invoke("show", dirs[0]).output.startswith("Pendulum-v1: generation")  # one run: as before

    result = invoke("plot", *dirs)
    assert result.exit_code == 0, result.output
    figure = dirs[0] / "plots" / "hyperparameters_runs.png"
    assert result.output.split() == [str(figure)]
    assert figure.read_bytes()[:8] == PNG and figure.stat().st_size > 5000


def test_several_runs_without_checkpoints_or_lineage_are_clear_errors(tmp_path):
    a = make_run(tmp_path / "a", [(100, 1.0)])
    b = make_run(tmp_path / "b", [(100, 2.0)])
    shown = invoke("show", a, b)
    assert shown.exit_code == 1 and f"run directory {str(a)!r}" in shown.output
    assert "no usable checkpoint" in shown.output
    plotted = invoke("plot", a, b, "--out-dir", tmp_path / "plots")
    assert plotted.exit_code == 1 and "lineage.jsonl missing" in plotted.output
    assert "Traceback" not in shown.output + plotted.output
    assert invoke("compare", "--help").exit_code == 0
