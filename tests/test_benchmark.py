"""The controller benchmark: the anytime score, one run, resuming, normalising, rliable aggregates, the CLI."""

import dataclasses
import hashlib
import json
import math
import multiprocessing
import sys
import time
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from click.testing import CliRunner
from gymnasium.spaces import MultiDiscrete

from agents import CONTROLLERS, PACKAGED_LEARNED, PACKAGED_PPO
from agents.saved import WEIGHTS_FILE
from autorl_gym import SEARLEnv
from autorl_gym.app.benchmark import (
    BENCHMARK,
    BENCHMARKS,
    FRESH_SEED_OFFSET,
    REFERENCE_DIR,
    UniformOver,
    aggregate,
    anytime_score,
    benchmark,
    bootstrap_interval,
    compact_run,
    interval_figure,
    load_factory,
    random_return,
    read_runs,
    reference_runs,
    run_benchmark,
    run_one,
    runner,
    score,
    stop_on_interrupt,
)
from autorl_gym.app.benchmark import reference as packaged
from autorl_gym.app.cli import main
from tests.tiny import tiny

TINY_SPEC = dataclasses.replace(
    BENCHMARK,
    version="tiny",
    settings=tiny(population_size=2, budget=1200),
    validation_tasks=("Pendulum-v1",),
    test_tasks=("Pendulum-v1",),
    seeds=(0, 1),
    validate_every=1,
    validation_episodes=1,
    random_episodes=2,
    final_episodes=2,
)
PACKAGED = [spec for spec in BENCHMARKS.values() if reference_runs(spec)]
"""The versions with packaged reference runs."""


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
    assert run["best_validated"] == max(v for _, v in run["curve"])
    assert len(run["decisions"]) == 2 * run["generations"]
    assert all(0 <= spent <= 1 and 0 <= rank <= 1 and 0 <= code < 5 for spent, rank, code in run["decisions"])
    again = run_one("uniform", "Pendulum-v1", seed=0, spec=TINY_SPEC)
    assert again["curve"] == run["curve"] and again["decisions"] == run["decisions"]  # seeded
    assert again["final"] == run["final"]


def test_the_final_score_is_the_best_validated_agent_on_fresh_episodes_no_validation_played(monkeypatch):
    """The best of the validations, scored on the episodes that chose it, is optimistic: controllers-v3 scores the
    chosen agent on final_episodes episodes whose seeds lie apart from every other episode's."""
    seeds = []
    reset = gym.Env.reset

    def recording(self, *, seed=None, options=None):
        if seed is not None and not isinstance(self, SEARLEnv):
            seeds.append(int(seed))
        return reset(self, seed=seed, options=options)

    monkeypatch.setattr(gym.Env, "reset", recording)
    run = run_one("uniform", "Pendulum-v1", seed=0, spec=dataclasses.replace(TINY_SPEC, final_episodes=3))
    fresh = [s for s in seeds if s >= FRESH_SEED_OFFSET]
    assert len(fresh) == 3 and len(set(fresh)) == 3  # the final episodes, and only they, above the offset
    assert len(seeds) > 3 and all(0 <= s < FRESH_SEED_OFFSET for s in seeds if s not in fresh)
    assert math.isfinite(run["final"]) and run["final"] != run["best_validated"]
    legacy = run_one("uniform", "Pendulum-v1", seed=0, spec=dataclasses.replace(TINY_SPEC, final_episodes=0))
    assert legacy["final"] == legacy["best_validated"] == run["best_validated"]  # the first definition, the same run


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


def test_aggregating_without_a_uniform_run_is_one_clear_error():
    runs = synthetic_runs({"uniform": 0.0, "bandit": 1.0})
    with pytest.raises(ValueError, match="no run of 'uniform' on A with seed 10"):
        aggregate(runs, ["bandit"], ["A", "B"], range(11), reps=100)


def test_a_task_uniform_does_not_learn_is_named_and_left_out_of_that_metrics_aggregate():
    runs = synthetic_runs({"uniform": 0.0, "bandit": 1.0})
    flat = [{**r, "final": -1.0} if r["controller"] == "uniform" and r["task"] == "A" else r for r in runs]
    report = aggregate(flat, ["bandit"], ["A", "B"], range(10), reps=100)
    assert report.kept == {"final": ["B"], "anytime": ["A", "B"]}  # A's anytime scores still normalise
    assert report.excluded["final"] == {"A": {"uniform_median": -1.0, "random": 0.0}}
    assert report.scores["final"]["bandit"].shape == (10, 1) and report.aggregates["final"]["bandit"]["iqm"] > 1
    assert "Left out of the final aggregate: A, where uniform's median -1.0" in report.markdown()
    nowhere = [{**r, "final": -1.0} if r["controller"] == "uniform" else r for r in runs]
    report = aggregate(nowhere, ["bandit"], ["A", "B"], range(10), reps=100)
    assert report.aggregates["final"] == {} and report.aggregates["anytime"]["bandit"]["iqm"] > 1
    assert "No final aggregate: uniform's median beats the random policy on none of the tasks" in report.markdown()
    assert json.dumps(report.to_json())


def test_a_benchmark_whose_normaliser_fails_still_writes_its_report(tmp_path):
    out = tmp_path / "bench"
    out.mkdir()
    # a random-policy return above anything these tiny runs reach: no task can be normalised
    stored = {"controller": "random", "task": "Pendulum-v1", "seed": 0, "final": 1e5}
    (out / "runs.jsonl").write_text(json.dumps(stored) + "\n")
    report, written = benchmark(["noop"], out, TINY_SPEC, reps=100, progress=False)
    text = (out / "report.md").read_text()
    assert "Left out of the final aggregate: Pendulum-v1" in text and "No anytime aggregate" in text
    assert report.controllers == ["uniform", "noop"] and (out / "report.json").is_file()
    assert (out / "plots" / "operators_uniform.png") in written and not (out / "plots" / "iqm.png").exists()


def test_the_bootstrap_resamples_uniforms_median_with_the_runs():
    """A controller whose runs all score alike still has an interval: the normaliser, uniform's median, is a
    statistic of uniform's runs and is resampled with them (paired by seed)."""
    runs = synthetic_runs({"uniform": 0.0})
    runs += [
        {"controller": "steady", "task": t, "seed": s, "final": 11.0 * 100**j, "anytime": 5.5 * 100**j}
        for j, t in enumerate(("A", "B"))
        for s in range(10)
    ]
    rows = aggregate(runs, ["steady"], ["A", "B"], range(10), reps=300).aggregates["final"]
    lo, hi = rows["steady"]["iqm_ci"]
    assert hi - lo > 0.02 and lo <= rows["steady"]["iqm"] <= hi
    dlo, dhi = rows["steady"]["iqm_minus_uniform_ci"]
    assert dlo < rows["steady"]["iqm_minus_uniform"] < dhi


def test_p_improvement_is_the_paired_chance_of_beating_uniforms_run_of_the_same_seed():
    from rliable import metrics

    runs = synthetic_runs({"uniform": 0.0, "twin": 0.0}, tasks=("A",))
    uniform = {r["seed"]: r["final"] for r in runs if r["controller"] == "uniform"}
    # a hair above uniform's run on 8 seeds, a hair below on 2: it beats uniform's run of its seed 8 times in 10
    nudged = {s: v + (0.01 if s < 8 else -0.01) for s, v in uniform.items()}
    runs += [{"controller": "nudged", "task": "A", "seed": s, "final": v, "anytime": v} for s, v in nudged.items()]
    report = aggregate(runs, ["twin", "nudged"], ["A"], range(10), reps=100)
    rows = report.aggregates["final"]
    assert rows["nudged"]["p_improvement"] == pytest.approx(0.8)
    assert rows["twin"]["p_improvement"] == 0.5 and rows["uniform"]["p_improvement"] == 0.5  # ties count half
    unpaired = metrics.probability_of_improvement(report.scores["final"]["nudged"], report.scores["final"]["uniform"])
    assert unpaired < 0.6  # rliable's P(X > Y) over all pairs of runs: not this
    assert "P(run beats uniform's run of its seed)" in report.markdown()


@pytest.mark.parametrize("spec", PACKAGED, ids=[s.version for s in PACKAGED])
def test_the_packaged_reference_covers_every_shipped_controller_at_each_version(spec):
    runs = reference_runs(spec)
    names = {r["controller"] for r in runs}
    assert {"noop", "uniform", "bandit", "pbt", "learned", "random"} <= names
    assert names <= {*CONTROLLERS, "random"}  # shipped controllers only, not a benchmark factory's variant
    if spec is BENCHMARK:  # the current version's reference holds PB2 and PPO too
        assert {"pb2", "ppo"} <= names
    report = aggregate(runs, sorted(names - {"random"}), spec.test_tasks, spec.seeds, reps=200)
    assert set(report.aggregates["final"]) == names - {"random"}
    assert reference_runs(dataclasses.replace(spec, seeds=(0,))) == []  # another spec: not comparable


def test_the_current_version_scores_fresh_episodes_on_seeds_no_shipped_controller_was_developed_on():
    assert BENCHMARK is BENCHMARKS["controllers-v3"] and len(BENCHMARK.seeds) == 30 and BENCHMARK.final_episodes == 10
    assert not set(BENCHMARK.seeds) & set(BENCHMARKS["controllers-v1"].seeds)
    v2 = BENCHMARKS["controllers-v2"]
    assert dataclasses.replace(BENCHMARK, version="controllers-v2", final_episodes=0) == v2
    assert dataclasses.replace(v2, version="controllers-v1", seeds=tuple(range(10))) == BENCHMARKS["controllers-v1"]
    # the versions of the first definition keep the spec files written before final_episodes existed
    assert "final_episodes" not in v2.as_dict() and BENCHMARK.as_dict()["final_episodes"] == 10
    assert [s.version for s in PACKAGED] == ["controllers-v1", "controllers-v2", "controllers-v3"]
    option = next(p for p in main.commands["bench-controllers"].params if p.name == "version")
    assert list(option.type.choices) == list(BENCHMARKS) and option.default is None  # None: BENCHMARK's version


@pytest.mark.parametrize("spec", PACKAGED, ids=[s.version for s in PACKAGED])
def test_the_reference_learned_rows_are_the_packaged_controllers(spec):
    """Swapping the packaged controller without rerunning the reference's learned rows fails here."""
    reference = json.loads((REFERENCE_DIR / f"{spec.version}.json").read_text())
    weights = hashlib.sha256((PACKAGED_LEARNED / WEIGHTS_FILE).read_bytes()).hexdigest()
    assert reference["learned"] == {"name": PACKAGED_LEARNED.name, "sha256": weights}
    if "ppo" in reference["controllers"]:  # so are its ppo rows
        weights = hashlib.sha256((PACKAGED_PPO / WEIGHTS_FILE).read_bytes()).hexdigest()
        assert reference["ppo"] == {"name": PACKAGED_PPO.name, "sha256": weights}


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
    assert json.loads((out / "spec.json").read_text())["version"] == "controllers-v3-custom"  # BENCHMARK's, smaller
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


def package(runs, directory, spec=TINY_SPEC):
    """Write ``runs`` as ``spec``'s packaged reference in ``directory`` (as the release script
    benchmarks/release/package_reference.py does)."""
    directory.mkdir(exist_ok=True)
    data = {"spec": spec.as_dict(), "packaged_at_commit": "abc1234", "runs": [compact_run(r) for r in runs]}
    (directory / f"{spec.version}.json").write_text(json.dumps(data))


def test_packaged_runs_are_used_only_where_a_spot_check_reproduces_them_here(tmp_path, monkeypatch):
    made = run_benchmark(["uniform", "noop"], tmp_path / "made", TINY_SPEC, progress=False)
    monkeypatch.setattr(packaged, "REFERENCE_DIR", tmp_path / "reference")
    package(made, tmp_path / "reference")
    same = tmp_path / "same"
    report, _ = benchmark(
        {"grow": GrowWhileYoung}, same, TINY_SPEC, plots=False, reps=100, progress=False, check_runs=1
    )
    record = report.baselines["reference"]
    assert record["reproduced"] and record["spot_check"][0]["matched"] and report.baselines["uniform"] == "packaged"
    assert report.controllers == ["uniform", "grow", "noop"]  # the packaged noop joins
    ran = sorted((r["controller"], r["seed"]) for r in read_runs(same))
    assert ran == [("grow", 0), ("grow", 1), ("random", 0), ("uniform", 0)]  # one uniform run: the spot check
    assert "reproduced exactly" in (same / "report.md").read_text()
    assert json.loads((same / "report.json").read_text())["baselines"]["reference"]["used"] == ["uniform", "noop"]

    tampered = [{**r, "final": r["final"] + 1.0} if (r["controller"], r["seed"]) == ("uniform", 0) else r for r in made]
    package(tampered, tmp_path / "reference")  # as a run made on another machine
    other = tmp_path / "other"
    report, _ = benchmark(
        {"grow": GrowWhileYoung}, other, TINY_SPEC, plots=False, reps=100, progress=False, check_runs=1
    )
    record = report.baselines["reference"]
    check = record["spot_check"][0]
    assert not record["reproduced"] and check["differs"] == ["final"] and report.baselines["uniform"] == "here"
    assert check["final_packaged"] == pytest.approx(check["final_here"] + 1.0, abs=1e-3)
    assert record["left_out"] == ["noop"] and report.controllers == ["uniform", "grow"]  # never paired with these
    assert sorted(r["seed"] for r in read_runs(other) if r["controller"] == "uniform") == [0, 1]  # all of them here
    text = (other / "report.md").read_text()
    assert "do not reproduce on this machine (Pendulum-v1 seed 0: final" in text and "noop are left out" in text


def test_score_runs_the_validation_split_by_default_on_a_subset_with_a_time_estimate(tmp_path, capsys):
    report = score(GrowWhileYoung, out=tmp_path, spec=TINY_SPEC, seeds=[1], reps=100)
    assert report.seeds == [1] and report.controllers == ["uniform", "GrowWhileYoung"]
    assert json.loads((tmp_path / "report.json").read_text())["split"] == "validation"
    assert sorted((r["controller"], r["seed"]) for r in read_runs(tmp_path)) == [
        ("GrowWhileYoung", 1),
        ("random", 0),
        ("uniform", 1),
    ]
    err = capsys.readouterr().err
    assert "2 runs to go with 1 worker(s); a time estimate follows the first finished run" in err
    assert "the first run took" in err and "the 1 run left need about" in err
    assert "no packaged runs of tiny cover these tasks and seeds" in report.markdown()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"split": "tests"}, "unknown split 'tests'"),
        ({"seeds": [0, 99]}, r"invalid seeds=\[99\]: must be a non-empty subset of tiny's seeds \[0, 1\]"),
        ({"seeds": []}, "invalid seeds=\\[\\]"),
        ({"tasks": ["Hopper-v5"]}, r"invalid tasks=\['Hopper-v5'\]: must be a non-empty subset of the validation"),
        ({"check_runs": -1}, "invalid check_runs=-1"),
        ({"workers": 0}, "invalid workers=0"),
    ],
)
def test_score_refuses_a_bad_split_seed_or_task_in_one_line_before_any_run(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        score(GrowWhileYoung, out=tmp_path / "x", spec=TINY_SPEC, progress=False, **kwargs)
    assert not (tmp_path / "x").exists()


def test_ctrl_c_in_score_stops_with_one_line_keeping_the_finished_runs(tmp_path, monkeypatch, capsys):
    calls = []

    def interrupted_second(*args, **kwargs):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return run_one(*args, **kwargs)

    monkeypatch.setattr(runner, "run_one", interrupted_second)
    with pytest.raises(SystemExit) as stop:
        score(GrowWhileYoung, out=tmp_path, spec=TINY_SPEC, progress=False)
    assert stop.value.code == 130
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [
        f"interrupted: {tmp_path / 'runs.jsonl'} keeps its finished runs (2); call score() again with "
        f"out={str(tmp_path)!r} to go on from there"
    ]
    assert sorted(r["controller"] for r in read_runs(tmp_path)) == ["random", "uniform"]  # kept: resuming skips them


class InterruptedAtSeed1:
    """A controller interrupted for seed 1 as Ctrl-C in a worker would be, while seed 0's run takes long."""

    def __init__(self, env, seed):
        if seed == 1:
            raise KeyboardInterrupt
        time.sleep(60)


def test_ctrl_c_stops_the_worker_processes_too(tmp_path, capsys):
    start = time.perf_counter()
    with pytest.raises(SystemExit) as stop, stop_on_interrupt(tmp_path, "run it again"):
        run_benchmark({"stopped": InterruptedAtSeed1}, tmp_path, TINY_SPEC, workers=2, progress=False)
    assert stop.value.code == 130 and "run it again to go on from there" in capsys.readouterr().err
    assert not multiprocessing.active_children() and time.perf_counter() - start < 50  # seed 0's run stopped too
    assert "stopped" not in {r["controller"] for r in read_runs(tmp_path)}


def test_a_controller_given_as_module_factory_runs_only_with_allow_imports(tmp_path):
    target = f"{GrowWhileYoung.__module__}:GrowWhileYoung"
    out = tmp_path / "bench"
    args = ["bench-controllers", target, "--out", str(out), "--seeds", "1", "--budget", "1200"]
    args += ["--tasks", "Pendulum-v1", "--reps", "100", "--no-plots"]
    refused = CliRunner().invoke(main, args)
    assert refused.exit_code != 0 and "runs only with --allow-imports" in refused.output and not out.exists()
    result = CliRunner().invoke(main, [*args, "--allow-imports"])
    assert result.exit_code == 0, result.output
    assert {r["controller"] for r in read_runs(out)} == {"random", "uniform", "GrowWhileYoung"}
    assert json.loads((out / "report.json").read_text())["split"] == "validation"  # a controller in development
    assert "| GrowWhileYoung |" in result.output
    missing = CliRunner().invoke(main, ["bench-controllers", "no_such_module:F", "--allow-imports", "--out", str(out)])
    assert missing.exit_code != 0 and "no module 'no_such_module'" in missing.output
    with pytest.raises(ValueError, match="must be module:factory"):
        load_factory("GrowWhileYoung")
    with pytest.raises(ValueError, match="has no attribute 'Nothing'"):
        load_factory(f"{GrowWhileYoung.__module__}:Nothing")
    assert load_factory(target) is GrowWhileYoung


def test_the_interval_figures_x_label_sits_below_its_tick_labels_with_two_controllers():
    import matplotlib.pyplot as plt

    report = aggregate(synthetic_runs({"uniform": 0.0, "better": 2.0}), ["better"], ["A", "B"], range(10), reps=100)
    fig = interval_figure(report)
    renderer = fig.canvas.get_renderer()
    label = fig.texts[-1].get_window_extent(renderer)
    ticks = [t.get_window_extent(renderer) for ax in fig.axes for t in ax.get_xticklabels() if t.get_text()]
    assert ticks and label.y1 <= min(t.y0 for t in ticks)
    plt.close(fig)
