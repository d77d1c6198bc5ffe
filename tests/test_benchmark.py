"""The controller benchmark: the anytime score, one run, resuming, normalising, rliable aggregates, the CLI."""

import dataclasses
import hashlib
import json
import math
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from gymnasium.spaces import MultiDiscrete

from agents.benchmark import (
    BENCHMARK,
    BENCHMARKS,
    REFERENCE_DIR,
    UniformOver,
    aggregate,
    anytime_score,
    bootstrap_interval,
    random_return,
    read_runs,
    reference_runs,
    run_benchmark,
    run_one,
)
from agents.experiments import PACKAGED_LEARNED
from agents.slot_policy import WEIGHTS_FILE
from autorl_gym.app.cli import main
from tests.tiny import tiny

TINY_SPEC = dataclasses.replace(
    BENCHMARK,
    version="tiny",
    settings=tiny(population_size=2, budget=1200),
    test_tasks=("Pendulum-v1",),
    seeds=(0, 1),
    validate_every=1,
    validation_episodes=1,
    random_episodes=2,
)


def test_the_anytime_score_is_the_mean_best_so_far_over_the_budget():
    # 1 on [0, 50), then the best so far is 3 (the later 2 does not lower it) up to the budget of 200.
    assert anytime_score([[0, 1.0], [50, 3.0], [100, 2.0]], budget=200) == pytest.approx((50 * 1 + 150 * 3) / 200)
    # a failed validation (NaN) is skipped; what lies past the budget (the last generation's overshoot) is not counted
    assert anytime_score([[0, 1.0], [50, math.nan], [100, 5.0], [300, 9.0]], budget=200) == pytest.approx(3.0)
    assert math.isnan(anytime_score([], budget=10))


def test_one_run_validates_the_elite_and_records_its_decisions():
    run = run_one("uniform", "Pendulum-v1", seed=0, spec=TINY_SPEC)
    assert run["controller"] == "uniform" and run["task"] == "Pendulum-v1" and run["seed"] == 0
    assert run["interactions"] >= 1200 and run["generations"] >= 1
    assert len(run["curve"]) == run["generations"] + 1  # the start and every generation (validate_every=1)
    assert run["final"] == max(v for _, v in run["curve"])
    assert len(run["decisions"]) == 2 * run["generations"]
    assert all(0 <= spent <= 1 and 0 <= rank <= 1 and 0 <= code < 5 for spent, rank, code in run["decisions"])
    again = run_one("uniform", "Pendulum-v1", seed=0, spec=TINY_SPEC)
    assert again["curve"] == run["curve"] and again["decisions"] == run["decisions"]  # seeded


class GrowWhileYoung:
    """A new controller as score() takes it: built with (env, seed)."""

    def __init__(self, env, seed):
        self.slots = len(env.action_space.nvec)

    def __call__(self, observation, info):
        return np.full(self.slots, 3 if observation["budget_spent"][0] < 0.5 else 4)


def test_a_new_controller_runs_from_its_factory_under_its_own_name(tmp_path):
    runs = run_benchmark({"grow": GrowWhileYoung}, tmp_path, TINY_SPEC, workers=2, progress=False)
    mine = [r for r in runs if r["controller"] == "grow"]
    assert sorted(r["seed"] for r in mine) == [0, 1]
    assert {code for r in mine for _, _, code in r["decisions"]} <= {3, 4}


def test_an_operator_ablation_never_draws_the_operator_it_removes(tmp_path):
    without = UniformOver(("noop", "gaussian", "activation", "hyperparameter"))  # no architecture: code 3
    runs = run_benchmark({"without-architecture": without}, tmp_path, TINY_SPEC, workers=2, progress=False)
    codes = {code for r in runs if r["controller"] == "without-architecture" for _, _, code in r["decisions"]}
    assert 3 not in codes and len(codes) > 1
    with pytest.raises(ValueError, match="non-empty subset"):
        UniformOver(("grow",))(SimpleNamespace(action_space=MultiDiscrete([5, 5])), 0)


def test_a_benchmark_resumes_and_refuses_another_spec(tmp_path):
    runs = run_benchmark(["noop"], tmp_path, TINY_SPEC, progress=False)
    assert sorted((r["controller"], r["seed"]) for r in runs) == [("noop", 0), ("noop", 1), ("random", 0)]
    lines = (tmp_path / "runs.jsonl").read_text()
    (tmp_path / "runs.jsonl").write_text(lines + '{"torn')  # a run killed mid-write
    assert len(read_runs(tmp_path)) == 3
    again = run_benchmark(["noop"], tmp_path, TINY_SPEC, progress=False)  # nothing left to run
    assert len(again) == 3
    with pytest.raises(ValueError, match="another benchmark spec"):
        run_benchmark(["noop"], tmp_path, dataclasses.replace(TINY_SPEC, seeds=(5,)), progress=False)
    with pytest.raises(ValueError, match="workers"):
        run_benchmark(["noop"], tmp_path, TINY_SPEC, workers=0)


def test_a_random_policy_return_is_seeded():
    assert random_return("Pendulum-v1", 2, seed=3) == random_return("Pendulum-v1", 2, seed=3)


def synthetic_runs(offsets: dict[str, float], seeds=range(10), tasks=("A", "B")) -> list[dict]:
    """Runs whose raw score is 10 + offset + seed noise on task A and 100x that on task B; random scores 0."""
    rng = np.random.default_rng(0)
    noise = {s: float(rng.normal()) for s in seeds}
    runs = [{"controller": "random", "task": t, "seed": 0, "final": 0.0} for t in tasks]
    for name, offset in offsets.items():
        for j, task in enumerate(tasks):
            for seed in seeds:
                value = (10 + offset + noise[seed]) * 100**j
                runs.append({"controller": name, "task": task, "seed": seed, "final": value, "anytime": value / 2})
    return runs


def test_scores_are_normalised_between_random_and_uniforms_median_and_aggregated_paired():
    runs = synthetic_runs({"uniform": 0.0, "twin": 0.0, "better": 2.0, "worse": -3.0})
    report = aggregate(runs, ["twin", "better", "worse"], ["A", "B"], range(10), reps=200)
    assert report.controllers == ["uniform", "twin", "better", "worse"]
    for metric in ("final", "anytime"):
        np.testing.assert_allclose(np.median(report.scores[metric]["uniform"], axis=0), [1.0, 1.0])
        rows = report.aggregates[metric]
        # the same scores as uniform: the paired difference is exactly zero, its interval too
        assert rows["twin"]["iqm_minus_uniform"] == 0 and rows["twin"]["iqm_minus_uniform_ci"] == [0, 0]
        assert rows["better"]["iqm_minus_uniform_ci"][0] > 0 and rows["better"]["p_improvement"] > 0.9
        assert rows["worse"]["iqm_minus_uniform_ci"][1] < 0
        lo, hi = rows["uniform"]["iqm_ci"]
        assert lo <= rows["uniform"]["iqm"] <= hi
    # task B is on a 100x larger scale, yet both tasks count alike once normalised
    np.testing.assert_allclose(report.scores["final"]["better"][:, 0], report.scores["final"]["better"][:, 1])
    assert "| better |" in report.markdown() and json.dumps(report.to_json())


def test_the_bootstrap_is_rliables_drawn_from_its_own_seed_not_the_global_state():
    from rliable import library as rly
    from rliable import metrics

    scores = np.random.default_rng(0).normal(size=(10, 3))
    other = scores + np.random.default_rng(1).normal(0.1, 0.5, size=(10, 3))

    def iqm_difference(x, y):
        return np.array([metrics.aggregate_iqm(x) - metrics.aggregate_iqm(y)])

    ours = bootstrap_interval(iqm_difference, [other, scores], reps=300, seed=7)
    np.random.seed(123)  # the global state that rliable's own draws come from: ours ignore it
    assert np.array_equal(bootstrap_interval(iqm_difference, [other, scores], reps=300, seed=7), ours)
    assert not np.array_equal(bootstrap_interval(iqm_difference, [other, scores], reps=300, seed=8), ours)
    np.random.seed(7)  # rliable's StratifiedBootstrap, its global draws seeded alike: the same interval
    reference = rly.StratifiedBootstrap(other, scores).conf_int(
        iqm_difference, reps=300, size=0.95, method="percentile"
    )
    np.testing.assert_array_equal(ours, reference)
    lo, hi = ours[:, 0]
    assert lo < iqm_difference(other, scores)[0] < hi


def test_aggregating_without_uniform_or_with_a_task_uniform_does_not_learn_is_one_clear_error():
    runs = synthetic_runs({"uniform": 0.0, "bandit": 1.0})
    with pytest.raises(ValueError, match="no run of 'uniform' on A with seed 10"):
        aggregate(runs, ["bandit"], ["A", "B"], range(11), reps=100)
    flat = [{**r, "final": -1.0} if r["controller"] == "uniform" and r["task"] == "A" else r for r in runs]
    with pytest.raises(ValueError, match=r"does not beat a random policy on \['A'\]"):
        aggregate(flat, ["bandit"], ["A", "B"], range(10), reps=100)


@pytest.mark.parametrize("spec", BENCHMARKS.values(), ids=list(BENCHMARKS))
def test_the_packaged_reference_covers_every_shipped_controller_at_each_version(spec):
    runs = reference_runs(spec)
    names = {r["controller"] for r in runs}
    assert {"noop", "uniform", "bandit", "pbt", "learned", "random"} <= names
    report = aggregate(runs, sorted(names - {"random"}), spec.test_tasks, spec.seeds, reps=200)
    assert set(report.aggregates["final"]) == names - {"random"}
    assert reference_runs(dataclasses.replace(spec, seeds=(0,))) == []  # another spec: not comparable


def test_the_current_version_runs_seeds_that_no_shipped_controller_was_developed_on():
    assert BENCHMARK is BENCHMARKS["controllers-v2"] and len(BENCHMARK.seeds) == 30
    assert not set(BENCHMARK.seeds) & set(BENCHMARKS["controllers-v1"].seeds)
    assert (
        dataclasses.replace(BENCHMARK, version="controllers-v1", seeds=tuple(range(10))) == BENCHMARKS["controllers-v1"]
    )
    option = next(p for p in main.commands["bench-controllers"].params if p.name == "version")
    assert list(option.type.choices) == list(BENCHMARKS) and option.default == BENCHMARK.version


@pytest.mark.parametrize("spec", BENCHMARKS.values(), ids=list(BENCHMARKS))
def test_the_reference_learned_rows_are_the_packaged_controllers(spec):
    """Swapping the packaged controller without rerunning the reference's learned rows fails here."""
    reference = json.loads((REFERENCE_DIR / f"{spec.version}.json").read_text())
    weights = hashlib.sha256((PACKAGED_LEARNED / WEIGHTS_FILE).read_bytes()).hexdigest()
    assert reference["learned"] == {"name": PACKAGED_LEARNED.name, "sha256": weights}


def test_the_bench_command_runs_scores_plots_and_resumes(tmp_path):
    out = tmp_path / "bench"
    out.mkdir()
    # a stored random-policy return far below anything, so that these tiny runs normalise (and it is not rerun)
    stored = {"controller": "random", "task": "Pendulum-v1", "seed": 0, "final": -1e5}
    (out / "runs.jsonl").write_text(json.dumps(stored) + "\n")
    args = ["bench-controllers", "uniform", "noop", "--out", str(out), "--seeds", "2", "--budget", "2400"]
    args += ["--tasks", "Pendulum-v1", "--reps", "100"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "IQM - uniform" in result.output and "| noop |" in result.output
    for name in ("report.md", "report.json", "plots/iqm.png", "plots/performance_profiles.png"):
        assert (out / name).is_file(), name
    assert (out / "plots" / "operators_uniform.png").is_file() and not (out / "plots" / "operators_noop.png").exists()
    assert json.loads((out / "spec.json").read_text())["version"] == "controllers-v2-custom"
    lines = (out / "runs.jsonl").read_text()
    assert len(lines.splitlines()) == 5 and lines.startswith(json.dumps(stored))
    assert CliRunner().invoke(main, args).exit_code == 0 and (out / "runs.jsonl").read_text() == lines  # resumed
    bad = CliRunner().invoke(main, ["bench-controllers", "tpe", "--out", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "'tpe'" in bad.output and not (tmp_path / "x").exists()


def test_without_the_bench_extra_the_command_stops_before_any_run(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rliable", None)  # what an environment without rliable imports
    monkeypatch.setitem(sys.modules, "rliable.library", None)
    result = CliRunner().invoke(main, ["bench-controllers", "uniform", "--out", str(tmp_path / "b"), "--seeds", "1"])
    assert result.exit_code != 0 and "pip install 'autorl-gym[bench]'" in result.output
    assert not (tmp_path / "b").exists()
