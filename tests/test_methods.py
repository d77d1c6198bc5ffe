"""The paper's comparisons: per-member replays, truncation selection, PBT's explore, random search, single TD3,
and the method presets."""

from __future__ import annotations

import csv
import logging
import math
import re
import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from tiny import agents_from_specs, max_weight_diff, tiny

from agents import PBTExplorePolicy, make_controller
from agents.pbt import copied_slots
from autorl_gym import SEARLEnv
from autorl_gym.algorithms.td3 import make_trainer
from autorl_gym.app.cli import main
from autorl_gym.app.random_search import read_trials, trial_plan
from autorl_gym.app.runner import RunDirectory
from autorl_gym.cnn import EvolvableCNN, check_layers
from autorl_gym.config import EXPLORE_OPERATORS, METHODS, SEARLConfig
from autorl_gym.replay import ReplayMemory
from autorl_gym.search_space import (
    DQN_CNN_SPACE,
    DQN_RANDOM_SEARCH_SPACE,
    PBT_SPACE,
    RANDOM_SEARCH_SPACE,
    sample_cnn,
    sample_hyperparameters,
)
from autorl_gym.searl import SEARL
from autorl_gym.selection import truncation_select
from autorl_gym.trainers import phase
from autorl_gym.trainers.phase import stacked_draws

TINY = tiny(population_size=4, budget=3000)
CLI_TINY = [
    "--task", "Pendulum-v1", "--hidden-sizes", "8", "--min-eval-steps", "50", "--min-train-steps", "20",
    "--train-fraction", "0.05", "--torch-threads", "1", "--test-episodes", "1", "--verbosity", "quiet",
]  # fmt: skip


def invoke(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


# ------------------------------------------------------------------ selection
def test_truncation_replaces_the_bottom_fraction_by_copies_of_the_top():
    fitness = np.array([5.0, -1.0, 9.0, 3.0, 7.0, 0.0, 8.0, 1.0, 6.0, 2.0])
    rng = np.random.default_rng(0)
    for _ in range(20):
        chosen = truncation_select(fitness, 0.2, rng)
        ranked = np.argsort(-fitness, kind="stable")
        assert chosen[:8].tolist() == ranked[:8].tolist()  # survivors in rank order, the best in slot 0
        assert set(chosen[8:].tolist()) <= set(ranked[:2].tolist())  # the bottom 2 are copies of the top 2
        assert not set(chosen.tolist()) & set(ranked[8:].tolist())  # the bottom 2 are gone


def test_truncation_replaces_at_least_one_and_ranks_nan_last():
    chosen = truncation_select(np.array([1.0, np.nan, 2.0, -np.inf]), 0.2, np.random.default_rng(0))
    assert chosen[:3].tolist() == [2, 0, 3] and chosen[3] == 2  # floor(0.8) -> 1 replaced: nan, by the best
    with pytest.raises(ValueError, match="fraction"):
        truncation_select(np.zeros(4), 0.7, np.random.default_rng(0))


def test_copied_slots_are_the_second_and_later_takes_of_a_source():
    assert copied_slots([2, 0, 3, 2]).tolist() == [False, False, False, True]
    assert copied_slots([0, 1, 2]).tolist() == [False, False, False]


def test_pbt_controller_explores_only_the_copies(tmp_path):
    env = SEARLEnv(**TINY)
    policy = PBTExplorePolicy(env.action_space, seed=0)
    actions = np.stack([policy(None, {"selected": [1, 3, 2, 1]}) for _ in range(50)])
    assert (actions[:, :3] == 0).all()  # survivors: noop
    explore_codes = {2, 3, 4}  # activation, architecture, hyperparameter
    assert set(actions[:, 3].tolist()) == explore_codes
    with pytest.raises(ValueError, match="teleport"):
        PBTExplorePolicy(env.action_space, operators=["teleport"])


def test_pbt_first_exploits_after_the_first_training_phase():
    """Regression: PBT's start replaced members on the fitness of untrained (random-action) episodes. Now the start
    population goes on whole (no copies, the same ids, so the controller explores nothing), and the first
    truncation comes after the first training phase."""
    env = SEARLEnv(**{**TINY, "selection": "truncation", "truncation_fraction": 0.5, "shared_replay": False})
    policy = PBTExplorePolicy(env.action_space, seed=0)
    obs, info = env.reset(seed=0)
    start_ids = [r["id"] for r in info["records"]]
    assert info["selected"] == list(range(len(start_ids)))
    assert [m.id for m in env.unwrapped.searl.population] == start_ids
    first = policy(obs, info)
    assert (first == 0).all()  # nothing was copied: every member trains as it started
    obs, _, _, _, info = env.step(first)
    assert [r["id"] for r in info["records"]] == start_ids  # the start members trained, then were selected
    assert sorted(set(info["selected"])) != list(range(len(start_ids)))  # the first exploit: the bottom replaced
    assert any(policy(obs, info) != 0)


# ------------------------------------------------------------ per-member replays
def filled_replays(values, size=300):
    """One replay per member whose every observation equals the member's value."""
    replays = []
    for value in values:
        replay = ReplayMemory(1000, (3,), (2,))
        obs = np.full((size, 3), value, dtype=np.float32)
        replay.add(obs, np.zeros((size, 2)), np.zeros(size), obs, np.zeros(size))
        replays.append(replay)
    return replays


def test_stacked_draws_sample_each_member_from_its_own_replay():
    replays = filled_replays([1.0, 2.0, 3.0])
    for _, batch, _ in stacked_draws(replays, [0, 1, 2], 7, 16, 2, torch.device("cpu")):
        for member, value in enumerate([1.0, 2.0, 3.0]):
            assert (batch["obs"][member] == value).all() and (batch["next_obs"][member] == value).all()


def test_stacked_draws_give_the_same_batches_however_many_updates_one_gather_copies(monkeypatch):
    """A shared replay's batches are gathered several updates at a time, within GATHER_BYTES: the same batches,
    update by update, as one gather per update (a cap smaller than one update's observations)."""
    rng = np.random.default_rng(0)
    replay = ReplayMemory(500, (3,), (2,))
    replay.add(rng.normal(size=(400, 3)), rng.uniform(-1, 1, (400, 2)), rng.normal(size=400),
               rng.normal(size=(400, 3)), np.zeros(400))  # fmt: skip

    def draws():
        return [
            (k, {n: v.clone() for n, v in b.items()}) for k, b, _ in stacked_draws(replay, [0, 1], 150, 8, 2, "cpu")
        ]

    assert phase.updates_per_gather(replay, 16) == phase.DRAW_BLOCK
    blocked = draws()
    monkeypatch.setattr(phase, "GATHER_BYTES", 1)
    assert phase.updates_per_gather(replay, 16) == 1
    single = draws()
    assert [k for k, _ in blocked] == list(range(150)) == [k for k, _ in single]
    for (_, a), (_, b) in zip(blocked, single):
        assert a.keys() == b.keys() and all(torch.equal(a[n], b[n]) for n in a)


@pytest.mark.parametrize("backend", ["stacked", "fused"])
def test_every_backend_trains_on_per_member_replays_as_the_reference(backend):
    specs = [([16], "relu", "relu", 1e-3, 1e-3), ([16], "tanh", "elu", 3e-4, 2e-3), ([24], "elu", "relu", 1e-3, 1e-3)]
    rng = np.random.default_rng(0)
    replays = []
    for _ in specs:  # different data per member
        replay = ReplayMemory(500, (3,), (2,))
        n = 400
        replay.add(rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 2)), rng.normal(size=n), rng.normal(size=(n, 3)),
                   (rng.uniform(size=n) < 0.05).astype(np.float32))  # fmt: skip
        replays.append(replay)
    cfg = SEARLConfig().td3
    reference, fast = agents_from_specs(specs), agents_from_specs(specs)
    make_trainer("sequential", cfg).train(reference, replays, 30, [1, 2, 3])
    make_trainer(backend, cfg).train(fast, replays, 30, [1, 2, 3])
    for a, b in zip(reference, fast):
        assert max_weight_diff(a, b) < 1e-5
    shared = agents_from_specs(specs)
    make_trainer("sequential", cfg).train(shared, replays[0], 30, [1, 2, 3])
    assert max_weight_diff(shared[1], reference[1]) > 1e-3  # the data did matter


def run_recording_buffers(**settings):
    """A tiny run that records, at every evaluation, which member (by id) stored which rows in which slot."""
    searl = SEARL(SEARLConfig.from_kwargs(**{**TINY, **settings}), seed=0)
    stored: dict[int, np.ndarray] = {}  # member id -> the observations its evaluation stored
    parents: dict[int, int | None] = {}
    original = searl._evaluate  # the evaluation phase of start() and of every generation

    def evaluate(*args, **kwargs):
        before = [len(r) for r in searl.replays]
        frames = yield from original(*args, **kwargs)
        for slot, member in enumerate(searl.population):
            replay = searl.replays[slot]
            start = before[slot] if not searl.cfg.run.shared_replay else None
            if start is not None:  # a member evaluated twice (PBT's start population trains whole) adds its rows
                rows = replay.obs[start : len(replay)].copy()
                stored[member.id] = np.concatenate([stored[member.id], rows]) if member.id in stored else rows
            parents[member.id] = member.parent_id
        return frames

    searl._evaluate = evaluate
    searl.start()
    codes = np.random.default_rng(1)
    while searl.interactions < searl.cfg.run.budget:
        searl.generation(codes.integers(0, 5, size=4))
    return searl, stored, parents


@pytest.mark.parametrize("settings", [dict(shared_replay=False), dict(method="pbt", min_eval_steps=50)])
def test_without_a_shared_replay_each_buffer_holds_exactly_its_lineages_transitions(settings):
    searl, stored, parents = run_recording_buffers(**settings)
    assert searl.generation_count >= 3
    assert len({id(r) for r in searl.replays}) == len(searl.replays)  # one buffer per slot, never shared
    for slot, member in enumerate(searl.population):
        lineage, member_id = [], member.parent_id  # the current member is a fresh clone: its parent was evaluated
        while member_id is not None:
            lineage.append(member_id)
            member_id = parents[member_id]
        expected = np.concatenate([stored[i] for i in reversed(lineage)])
        replay = searl.replays[slot]
        np.testing.assert_array_equal(replay.obs[: len(replay)], expected)
        others = [stored[i] for i in stored if i not in lineage and len(stored[i])]
        for rows in others:  # and no transition any other member collected
            assert not (replay.obs[: len(replay), None, :] == rows[None]).all(-1).any()


def test_per_member_replays_resume_exactly(tmp_path):
    settings = dict(TINY, shared_replay=False)
    actions = np.random.default_rng(0).integers(0, 5, size=(3, 4))
    straight = SEARLEnv(**settings)
    straight.reset(seed=5)
    for a in actions:
        straight.step(a)
    env = SEARLEnv(**settings)
    env.reset(seed=5)
    env.step(actions[0])
    resumed = SEARLEnv.load(env.save(tmp_path / "c.pt"))
    for a in actions[1:]:
        resumed.step(a)
    for a, b in zip(straight.searl.replays, resumed.searl.replays):
        np.testing.assert_array_equal(a.obs[: len(a)], b.obs[: len(b)])
    for a, b in zip(straight.searl.population, resumed.searl.population):
        assert max_weight_diff(a.agent, b.agent) == 0.0


def test_a_shared_replay_checkpoint_does_not_load_into_a_per_member_run(tmp_path):
    env = SEARLEnv(**TINY)
    env.reset(seed=0)
    state = env.searl.state()
    other = SEARL(SEARLConfig.from_kwargs(**TINY, shared_replay=False), seed=0)
    with pytest.raises(ValueError, match="shared_replay=False"):
        other.load_state(state)


def test_member_train_frames_is_a_members_share():
    settings = {**TINY, "train_fraction": 1.0, "min_train_steps": 0}
    assert SEARL(SEARLConfig.from_kwargs(**settings, train_frames="member"), 0).train_steps(1000) == 250
    assert SEARL(SEARLConfig.from_kwargs(**settings), 0).train_steps(1000) == 1000


# ------------------------------------------------------------------ the spaces
@pytest.mark.parametrize("space", [PBT_SPACE, RANDOM_SEARCH_SPACE, DQN_RANDOM_SEARCH_SPACE])
def test_sampled_configurations_cover_their_space_and_keep_the_caps(space):
    cfg = SEARLConfig()
    rng = np.random.default_rng(0)
    samples = [sample_hyperparameters(space, rng, cfg) for _ in range(400)]
    depths = {len(s["hidden_sizes"]) for s in samples}
    assert depths == set(range(space.layers[0], space.layers[1] + 1))
    units = [u for s in samples for u in s["hidden_sizes"]]
    assert space.units[0] <= min(units) < space.units[0] + 20 and space.units[1] - 20 < max(units) <= space.units[1]
    lrs = np.log10([s[k] for s in samples for k in ("actor_lr", "critic_lr")])
    assert -5 <= lrs.min() < -4.7 and np.log10(5e-3) - 0.3 < lrs.max() <= np.log10(5e-3)
    assert {s["activation"] for s in samples} == {"relu", "tanh", "elu"}
    capped = SEARLConfig.from_kwargs(max_layers=1, max_units=100, hidden_sizes=[64])
    assert all(len(s["hidden_sizes"]) == 1 and max(s["hidden_sizes"]) <= 100
               for s in (sample_hyperparameters(space, rng, capped) for _ in range(50)))  # fmt: skip


def test_sampled_torsos_cover_appendix_i_build_and_keep_the_caps():
    cfg = SEARLConfig()
    rng = np.random.default_rng(1)
    torsos = [sample_cnn(DQN_CNN_SPACE, rng, cfg) for _ in range(300)]
    assert {len(t["cnn_channels"]) for t in torsos} == {1, 2, 3}
    channels = [c for t in torsos for c in t["cnn_channels"]]
    assert 64 <= min(channels) < 80 and 240 < max(channels) <= cfg.population.max_channels  # 384 capped at 256
    assert {k for t in torsos for k in t["cnn_kernels"]} == {3, 4, 5, 8}  # 8: a single layer's, for its stride 8
    for t in torsos[:40]:
        assert math.prod(t["cnn_strides"]) == 8 and len(t["cnn_strides"]) == len(t["cnn_kernels"])
        EvolvableCNN(4, (84, 84), t["cnn_channels"], t["cnn_kernels"], t["cnn_strides"])  # builds and runs
    capped = SEARLConfig.from_kwargs(max_conv_layers=2, max_channels=96)
    assert all(len(t["cnn_channels"]) <= 2 and max(t["cnn_channels"]) <= 96
               for t in (sample_cnn(DQN_CNN_SPACE, rng, capped) for _ in range(50)))  # fmt: skip


def covered(size: int, kernels: list[int], strides: list[int]) -> np.ndarray:
    """Which of ``size`` input positions along one axis reach some output of a torso (no padding): the union of
    the windows of every output position, traced back layer by layer."""
    sizes = [size]
    for k, s in zip(kernels, strides):
        sizes.append((sizes[-1] - k) // s + 1)
    reach = np.ones(sizes[-1], dtype=bool)
    for layer in reversed(range(len(kernels))):
        k, s = kernels[layer], strides[layer]
        below = np.zeros(sizes[layer], dtype=bool)
        for i in np.flatnonzero(reach):
            below[i * s : i * s + k] = True
        reach = below
    return reach


def test_sampled_torsos_see_the_whole_screen():
    """Regression: kernels were drawn from {3, 4, 5} whatever the stride, so 54 % of torsos had a kernel below its
    stride and skipped pixels (a 1-layer torso, stride 8 and kernel <= 5, saw 35 % of the screen). Now every
    layer's kernel covers its stride, the strides multiply to 8, and along each axis the pixels that reach the
    features are one run from the first, short of the end by less than the total stride."""
    cfg = SEARLConfig()
    rng = np.random.default_rng(3)
    torsos = [sample_cnn(DQN_CNN_SPACE, rng, cfg) for _ in range(3000)]
    assert len({tuple(t["cnn_strides"]) for t in torsos}) == 1 + 2 + 7  # every allowed stride sequence is drawn
    for t in torsos:
        kernels, strides = t["cnn_kernels"], t["cnn_strides"]
        assert all(k >= s for k, s in zip(kernels, strides)) and math.prod(strides) == 8, t
        check_layers(t["cnn_channels"], kernels, strides, cfg.population.max_conv_layers, 384)
        reach = covered(84, kernels, strides)
        seen = int(reach.sum())
        assert reach[:seen].all() and seen > 84 - 8, t
    assert covered(84, [5], [8]).mean() ** 2 < 0.36  # what the old draw gave a 1-layer torso


def test_random_search_draws_dqn_trials_from_appendix_i():
    cfg = SEARLConfig.from_kwargs(task="CartPole-v1", method="random-search", trials=30, budget=30000)
    plan = trial_plan(cfg)
    assert max(u for t in plan for u in t["hidden_sizes"]) <= 384 and not any("cnn_channels" in t for t in plan)
    td3 = trial_plan(SEARLConfig.from_kwargs(task="Pendulum-v1", method="random-search", trials=30, budget=30000))
    assert max(u for t in td3 for u in t["hidden_sizes"]) > 384  # appendix D's 64..500


def test_random_search_draws_every_learning_rate_searls_operator_mutates(tmp_path):
    """Regression: random search never drew SAC's alpha_lr (the entropy coefficient's), which SEARL's
    hyperparameter operator mutates, so every SAC trial kept the config's. Now a trial draws every learning rate
    the algorithm declares (log-uniform in the same range), trains with it and trials.csv records it; TD3's and
    DQN's draws and columns are as before, and a trials.csv without the column is still read."""
    from autorl_gym.algorithms import get_algorithm
    from autorl_gym.app.random_search import TRIAL_FIELDS, trial_fields
    from autorl_gym.app.run_directory import load_best_agent
    from autorl_gym.app.runner import run_experiment
    from autorl_gym.search_space import other_learning_rates

    assert other_learning_rates(get_algorithm("sac").learning_rates) == ("alpha_lr",)
    for name in ("td3", "dqn"):
        assert trial_fields(other_learning_rates(get_algorithm(name).learning_rates)) == TRIAL_FIELDS
    out = tmp_path / "sac"
    settings = dict(method="random-search", trials=2, budget=1200, max_units=16, test_episodes=1, verbosity="quiet")
    cfg = SEARLConfig.from_kwargs(**tiny(algorithm="sac", sac_batch_size=32), **settings, out=str(out))
    plan = trial_plan(cfg)
    rates = [t["alpha_lr"] for t in trial_plan(SEARLConfig.from_kwargs(cfg, trials=40, budget=24000))]
    assert 1e-5 <= min(rates) < 3e-5 and 3e-3 < max(rates) <= 5e-3  # the whole range, log-uniform
    td3_cfg = SEARLConfig.from_kwargs(cfg, algorithm="td3")
    td3 = trial_plan(td3_cfg)
    assert all("alpha_lr" not in t for t in td3)
    drawn = ("hidden_sizes", "activation", "actor_lr", "critic_lr")
    assert [plan[0][k] for k in drawn] == [td3[0][k] for k in drawn]  # drawn last: before it, TD3's draws
    run_dir = RunDirectory(out)
    run_experiment(cfg)
    with open(run_dir.trials_csv, newline="") as f:
        header = next(csv.reader(f))
    assert header == list(trial_fields(("alpha_lr",)))
    for trial, planned in zip(read_trials(run_dir), plan):
        assert trial["alpha_lr"] == pytest.approx(planned["alpha_lr"], rel=1e-12)
        assert SEARLConfig.from_yaml(str(run_dir.trial(trial["trial"]).config)).sac.alpha_lr == planned["alpha_lr"]
        _, meta = load_best_agent(run_dir.trial(trial["trial"]).best_agent)
        assert meta["hyperparameters"]["alpha_lr"] == pytest.approx(planned["alpha_lr"])  # it trained with it
    # a trials.csv of before (no alpha_lr column) is read, and a SAC search of before is not resumed silently
    with open(run_dir.trials_csv, newline="") as f:
        old = [{k: v for k, v in row.items() if k != "alpha_lr"} for row in csv.DictReader(f)]
    assert list(old[0]) == list(TRIAL_FIELDS)
    write_trials(run_dir, old)
    assert [t["trial"] for t in read_trials(run_dir)] == [0, 1]
    result = invoke("resume", out, "--verbosity", "quiet")
    assert result.exit_code != 0 and "trial 0 has no alpha_lr" in result.output
    assert len(result.output.strip().splitlines()) == 1


# ------------------------------------------------------------------ the config
def test_each_method_brings_its_preset_and_what_is_given_wins():
    pbt = SEARLConfig.from_kwargs(method="pbt", min_eval_steps=300)
    assert (pbt.run.shared_replay, pbt.population.selection, pbt.population.init_hyperparameters) == (
        False, "truncation", "random",
    )  # fmt: skip
    assert pbt.experiment.controller == "pbt" and pbt.experiment.operators == EXPLORE_OPERATORS
    assert pbt.run.min_eval_steps == 300  # given with the method: wins over the preset's 1000
    single = SEARLConfig.from_kwargs(method="single")
    assert single.population.population_size == 1 and single.experiment.controller == "noop"
    with pytest.raises(ValueError, match="'td3' is now called 'single'"):  # a renamed value: one error naming it
        SEARLConfig.from_kwargs(method="td3")
    old = single.to_dict()
    old["experiment"]["method"] = "td3"
    with pytest.raises(ValueError, match="'td3' is now called 'single'"):
        SEARLConfig.from_dict(old)
    with pytest.raises(ValueError, match="invalid evaluator='batched'.*'batched' is now called 'lockstep'"):
        SEARLConfig.from_kwargs(evaluator="batched")
    searl = SEARLConfig.from_kwargs()
    assert searl.experiment.method == "searl" and searl.run.shared_replay and searl.population.selection == "tournament"
    for method in METHODS:  # every method round-trips through YAML, exactly
        cfg = SEARLConfig.from_kwargs(method=method, trials=3, budget=100_000)
        assert SEARLConfig.from_yaml(cfg.to_yaml()) == cfg
    # a hand-written YAML with only the method gets the preset for what it does not say
    partial = SEARLConfig.from_yaml("experiment:\n  method: pbt\nrun:\n  min_eval_steps: 200\n")
    assert partial.population.selection == "truncation" and partial.run.min_eval_steps == 200


@pytest.mark.parametrize(
    "settings, needle",
    [
        (dict(method="bayesopt"), "invalid method='bayesopt'"),
        (dict(method="random-search", trials=0), "invalid trials=0"),
        (dict(method="random-search", population_size=4), "invalid population_size=4: must be 1"),
        (dict(method="single", controller="uniform"), "invalid controller='uniform': must be 'noop'"),
        (dict(method="random-search", trials=20, budget=4000), "each of the 20 trials"),
        (dict(selection="roulette"), "invalid selection='roulette'"),
        (dict(truncation_fraction=0.6), "invalid truncation_fraction=0.6"),
        (dict(train_frames="all"), "invalid train_frames='all'"),
        (dict(operators=[]), "operators=[]"),
        (dict(operators=["noop", "teleport"]), "teleport"),
    ],
)
def test_bad_method_settings_get_one_clear_error(settings, needle):
    with pytest.raises(ValueError) as info:
        SEARLConfig.from_kwargs(**settings)
    assert needle in str(info.value)


def test_bad_method_on_the_command_line_is_one_line(tmp_path):
    result = invoke("run", *CLI_TINY, "--method", "bayesopt", "--out", tmp_path / "x")
    assert result.exit_code != 0 and "invalid method='bayesopt'" in result.output and "Traceback" not in result.output
    result = invoke("run", *CLI_TINY, "--method", "random-search", "--trials", "0", "--out", tmp_path / "y")
    assert result.exit_code != 0 and "invalid trials=0" in result.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


# ------------------------------------------------------------ runs end to end
def progress(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_random_search_end_to_end_counts_every_trial_and_resumes_exactly(tmp_path, caplog):
    args = [*CLI_TINY, "--method", "random-search", "--trials", "2", "--budget", "1200", "--max-units", "16",
            "--max-layers", "2", "--hidden-sizes", "8"]  # fmt: skip
    with caplog.at_level(logging.INFO, logger="autorl_gym.app.random_search"):
        result = invoke("run", *args, "--out", tmp_path / "rs")
    assert result.exit_code == 0, result.output
    trial_lines = [r.getMessage() for r in caplog.records if "random search: trial" in r.getMessage()]
    floats = [f for line in trial_lines for f in re.findall(r"\d+\.\d+", line)]
    assert floats and all(len(f.replace(".", "").lstrip("0")) <= 3 for f in floats)  # rounded, not 17 digits
    run_dir = RunDirectory(tmp_path / "rs")
    trials = read_trials(run_dir)
    assert [t["trial"] for t in trials] == [0, 1]
    spent = sum(t["interactions"] for t in trials)
    assert f"{spent:,} interactions" in result.output  # every trial's interactions are counted
    plan = trial_plan(SEARLConfig.from_yaml(str(run_dir.config)))
    for trial, planned in zip(trials, plan):
        assert trial["hidden_sizes"] == planned["hidden_sizes"] and trial["actor_lr"] == pytest.approx(
            planned["actor_lr"]
        )
        trial_cfg = SEARLConfig.from_yaml(str(run_dir.trial(trial["trial"]).config))
        assert trial_cfg.experiment.method == "single" and trial_cfg.run.budget == 600
        assert list(trial_cfg.population.hidden_sizes) == planned["hidden_sizes"]
    best = max(trials, key=lambda t: t["training_return"])
    fair = progress(run_dir.progress)
    own = progress(run_dir.trial(best["trial"]).progress)
    assert [int(r["interactions"]) for r in fair] == [2 * int(r["interactions"]) for r in own]  # x-axis x trials
    assert [r["elite_test_return"] for r in fair] == [r["elite_test_return"] for r in own]
    assert run_dir.best_agent.read_bytes() == run_dir.trial(best["trial"]).best_agent.read_bytes()
    for command in (["show"], ["plot"], ["evaluate", "--agent", "elite", "--episodes", "1"]):  # the best trial's
        result = invoke(*command, tmp_path / "rs")
        assert result.exit_code == 0, result.output
        assert f"a search of trials: its best trial, {run_dir.trial(best['trial']).path}" in result.output
    # a search killed after its first trial continues with the second, to the same result
    lines = run_dir.trials_csv.read_text().splitlines()
    run_dir.trials_csv.write_text("\n".join(lines[:2]) + "\n")
    shutil.rmtree(run_dir.trial(1).path)
    before = {t["trial"]: t for t in trials}
    result = invoke("resume", tmp_path / "rs", "--verbosity", "quiet")
    assert result.exit_code == 0, result.output
    again = read_trials(run_dir)
    for t in again:
        for key in ("interactions", "training_return", "final_test_return"):
            assert t[key] == before[t["trial"]][key] or (math.isnan(t[key]) and math.isnan(before[t["trial"]][key]))
    refused = invoke("resume", tmp_path / "rs", "--budget", "5000")
    assert refused.exit_code != 0 and "cannot be resumed with ['budget']" in refused.output
    # Regression: killed between a trial's end and its trials.csv line, the finished trial came back with a
    # final_test_return of nan; now its result is read back from its logs
    run_dir.trials_csv.write_text("\n".join(lines[:2]) + "\n")  # trial 1 finished, its line lost
    result = invoke("resume", tmp_path / "rs", "--verbosity", "quiet")
    assert result.exit_code == 0, result.output
    last = read_trials(run_dir)[1]
    assert math.isfinite(last["final_test_return"]) and last["final_test_return"] == before[1]["final_test_return"]


@pytest.mark.parametrize(
    "extra",
    [
        ["--method", "pbt", "--min-eval-steps", "50"],
        ["--no-shared-replay"],
        ["--operators", "noop,architecture,hyperparameter"],
        ["--hidden-sizes", "16,8", "--operators", "noop,gaussian,activation,hyperparameter"],  # fixed architecture
        ["--init-hyperparameters", "random", "--max-units", "32"],
        ["--method", "single", "--hidden-sizes", "8", "--population-size", "1"],
    ],
    ids=["pbt", "no-shared-replay", "no-gaussian-no-activation", "fixed-architecture", "random-init", "single"],
)
def test_methods_and_ablations_run_end_to_end(tmp_path, extra):
    result = invoke("run", *CLI_TINY, "--population-size", "3", "--budget", "1500", *extra, "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    run_dir = RunDirectory(tmp_path / "r")
    rows = progress(run_dir.progress)
    assert len(rows) >= 2 and all(r["interactions"] for r in rows) and rows[0]["elite_test_return"]
    cfg = SEARLConfig.from_yaml(str(run_dir.config))
    assert SEARLConfig.from_yaml(cfg.to_yaml()) == cfg and run_dir.has_run()
    if "--method" in extra:
        assert cfg.experiment.method == extra[extra.index("--method") + 1]
    if "--operators" in extra:  # the ablated operators never ran
        allowed = set(extra[extra.index("--operators") + 1].split(","))
        used = {r["operator"] for r in run_dir.read_lineage() if r["generation"] > 0}
        assert used <= allowed
    if "pbt" in extra:
        records = [r for r in run_dir.read_lineage() if r["generation"] > 0]
        assert {r["operator"] for r in records} <= {"noop", *EXPLORE_OPERATORS}
        assert not cfg.run.shared_replay and cfg.population.selection == "truncation"


def test_make_controller_passes_the_operator_subset_to_pbt():
    env = SEARLEnv(**TINY)
    policy = make_controller("pbt", env, seed=0, operators=["hyperparameter"])
    assert set(np.concatenate([policy(None, {"selected": [0, 0, 0, 0]}) for _ in range(10)]).tolist()) == {0, 4}


def tiny_random_search(tmp_path) -> tuple[RunDirectory, list[dict[str, str]]]:
    """A finished 2-trial random search in ``tmp_path / "rs"`` and the rows of its trials.csv."""
    args = [*CLI_TINY, "--method", "random-search", "--trials", "2", "--budget", "1200", "--max-units", "16",
            "--max-layers", "2", "--hidden-sizes", "8"]  # fmt: skip
    assert invoke("run", *args, "--out", tmp_path / "rs").exit_code == 0
    run_dir = RunDirectory(tmp_path / "rs")
    with open(run_dir.trials_csv, newline="") as f:
        return run_dir, list(csv.DictReader(f))


def write_trials(run_dir: RunDirectory, rows: list[dict[str, str]]) -> None:
    with open(run_dir.trials_csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda rows: rows[1].update(trial="7"), "is not one of the plan's trials 0..1"),
        (lambda rows: rows[1].update(trial="0"), "or is there twice"),
        (lambda rows: rows[1].update(training_return="1e300"), "training_return 1e+300: not a return"),
        (lambda rows: rows[1].update(actor_lr="0.5"), "other hyperparameters or another seed"),
        (lambda rows: rows[1].update(interactions="99999999"), "spent 99,999,999 interactions"),
        (lambda rows: rows[1].update(seed="x"), "line 3"),
        (lambda rows: [row.pop("training_return") for row in rows], "training_return"),
    ],
    ids=["phantom", "twice", "huge", "hyperparameters", "interactions", "not-a-number", "missing-column"],
)
def test_trials_csv_is_checked_against_the_plan(tmp_path, edit, needle):
    """Regression: missing columns gave a traceback; huge numbers and a phantom trial index were accepted and
    changed which trial is "best". Now trials.csv is checked like every run file: one line naming the fault."""
    run_dir, rows = tiny_random_search(tmp_path)
    edit(rows)
    write_trials(run_dir, rows)
    result = invoke("resume", tmp_path / "rs", "--verbosity", "quiet")
    assert result.exit_code != 0 and needle in result.output and len(result.output.strip().splitlines()) == 1


def test_trials_csv_with_a_nan_return_or_less_than_a_share_is_refused_naming_its_line(tmp_path):
    """Regression: a ``nan`` training_return was accepted (it ranks last, so it changed the winning trial) and so
    were interactions below a trial's share, which a trial never stops at (it runs until its share is spent).
    Now each is refused on resume with one line naming trials.csv and the line; the file as written resumes."""
    run_dir, rows = tiny_random_search(tmp_path)
    assert all(int(r["interactions"]) >= 600 for r in rows)  # every trial spent its share (1200 / 2) whole
    edits = [
        ({"training_return": "nan"}, "line 2: trial 0 has training_return nan"),
        ({"interactions": "599"}, "line 2: trial 0 spent 599 interactions in"),
        ({"generations": "0"}, "line 2: trial 0 spent"),
    ]
    for edit, needle in edits:
        write_trials(run_dir, [{**rows[0], **edit}, rows[1]])
        result = invoke("resume", tmp_path / "rs", "--verbosity", "quiet")
        assert result.exit_code != 0 and needle in result.output, result.output
        assert "trials.csv" in result.output and len(result.output.strip().splitlines()) == 1
    write_trials(run_dir, rows)
    assert invoke("resume", tmp_path / "rs", "--verbosity", "quiet").exit_code == 0
