"""SEARLEnv: the meta-environment contract (spaces, determinism, info, reward, termination, errors)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import autorl_gym  # noqa: F401  (registers autorl_gym/SEARL-v0)
from agents import MutationPolicy, UniformMutationPolicy
from autorl_gym import OPERATORS, SEARLConfig, SEARLEnv
from autorl_gym.env import FITNESS_CLIP, symlog

# The brief's tiny config; FAST also trims the gradient steps (20 per member) to keep the suite quick.
TINY = dict(task="Pendulum-v1", population_size=2, budget=6000, min_eval_steps=200, hidden_sizes=[16])
FAST = dict(TINY, min_train_steps=20, train_fraction=0.05)
PENDULUM_EPISODE = 200


def make_env(**overrides) -> SEARLEnv:
    return SEARLEnv(**{**FAST, **overrides})


def run(env: SEARLEnv, seed, actions):
    """reset(seed) and step through ``actions``; returns the whole trajectory."""
    obs, info = env.reset(seed=seed)
    traj = [(obs, None, False, info)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(np.asarray(action))
        assert truncated is False
        traj.append((obs, reward, terminated, info))
    return traj


def assert_obs_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def assert_traj_equal(t1, t2) -> None:
    assert len(t1) == len(t2)
    for (o1, r1, d1, i1), (o2, r2, d2, i2) in zip(t1, t2):
        assert_obs_equal(o1, o2)
        assert r1 == r2
        assert d1 == d2
        assert i1 == i2


def population_state(env: SEARLEnv) -> list[dict]:
    return [
        {f"{n}.{k}": v.clone() for n, net in m.agent.networks.items() for k, v in net.state_dict().items()}
        for m in env.unwrapped.searl.population
    ]


ACTIONS = [[1, 3], [2, 4], [3, 0]]


@pytest.fixture(scope="module")
def trajectory():
    """One short run shared by the read-only tests below."""
    env = make_env()
    traj = run(env, 0, ACTIONS)
    yield env, traj
    env.close()


# ------------------------------------------------------------------ checkers
def test_gymnasium_check_env_passes():
    env = SEARLEnv(**TINY)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_gymnasium_make_works():
    env = gym.make("autorl_gym/SEARL-v0", **FAST)
    try:
        assert isinstance(env.unwrapped, SEARLEnv)
        assert env.unwrapped.config.population.population_size == 2
        obs, info = env.reset(seed=1)
        assert env.observation_space.contains(obs)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and not terminated and not truncated
    finally:
        env.close()


def test_registered_once_on_import():
    assert "autorl_gym/SEARL-v0" in gym.registry
    assert gym.registry["autorl_gym/SEARL-v0"].entry_point == "autorl_gym.env:SEARLEnv"


def test_built_from_config_object_and_dict():
    cfg = SEARLConfig.from_kwargs(**FAST)
    for config in (cfg, cfg.to_dict()):
        env = SEARLEnv(config)
        resolved = SEARLConfig.from_kwargs(cfg, trainer=env.trainer_backend, algorithm="td3")  # both "auto"s
        assert env.config == resolved
        assert cfg.run.trainer == "auto" and cfg.run.algorithm == "auto"  # the caller's config is not changed
        assert env.action_space == gym.spaces.MultiDiscrete([5, 5])
    env = SEARLEnv(cfg, population_size=3)  # keywords override the config
    assert env.config.population.population_size == 3
    assert cfg.population.population_size == 2


# --------------------------------------------------------------- determinism
@pytest.mark.parametrize(
    "backends", [{}, {"trainer": "sequential", "evaluator": "sequential"}], ids=["default", "sequential"]
)
def test_same_seed_same_actions_same_trajectory(backends):
    actions = ACTIONS + [[4, 1]]
    env_a, env_b = make_env(**backends), make_env(**backends)
    try:
        torch.manual_seed(1)  # the global RNGs must play no part
        np.random.seed(1)
        ta = run(env_a, 42, actions)
        torch.manual_seed(2)
        np.random.seed(2)
        tb = run(env_b, 42, actions)
        assert_traj_equal(ta, tb)
        for ma, mb in zip(population_state(env_a), population_state(env_b)):
            assert ma.keys() == mb.keys()
            for k in ma:
                assert torch.equal(ma[k], mb[k]), k
        # and the same env, reset with the same seed, repeats it too
        assert_traj_equal(run(env_a, 42, actions), ta)
    finally:
        env_a.close()
        env_b.close()


def test_different_seeds_differ():
    env = make_env()
    try:
        ((o1, _, _, i1),) = run(env, 1, [])
        ((o2, _, _, i2),) = run(env, 2, [])
        assert i1["best_fitness"] != i2["best_fitness"]
        assert not np.array_equal(o1["fitness"], o2["fitness"])
    finally:
        env.close()


def test_unseeded_reset_after_seeded_one_is_reproducible():
    def sequence(env):
        first = env.reset(seed=7)
        second = env.reset()  # no seed: continues from np_random
        step = env.step(np.array([1, 2]))
        return first, second, step

    env_a, env_b = make_env(), make_env()
    try:
        (o1a, i1a), (o2a, i2a), sa = sequence(env_a)
        (o1b, i1b), (o2b, i2b), sb = sequence(env_b)
        assert_obs_equal(o1a, o1b)
        assert i1a == i1b
        assert_obs_equal(o2a, o2b)
        assert i2a == i2b
        assert_obs_equal(sa[0], sb[0])
        assert sa[1:] == sb[1:]
        # the unseeded reset built a new run, not a copy of the seeded one
        assert i2a["best_fitness"] != i1a["best_fitness"]
    finally:
        env_a.close()
        env_b.close()


# ------------------------------------------------------------ spaces and obs
def test_spaces(trajectory):
    env, _ = trajectory
    assert env.action_space == gym.spaces.MultiDiscrete([len(OPERATORS)] * 2)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    for key in (
        "fitness",
        "actor_lr",
        "critic_lr",
        "num_layers",
        "layer_sizes",
        "activation",
        "age",
        "generation",
        "budget_spent",
        "replay_fill",
    ):
        assert key in env.observation_space.spaces, key
    for key, box in env.observation_space.spaces.items():
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high)), key
        assert box.shape[0] in (2, 1), key  # one row per slot, or a global field


def test_observations_are_in_the_observation_space(trajectory):
    env, traj = trajectory
    for obs, _, _, _ in traj:
        assert env.observation_space.contains(obs)
        for key, value in obs.items():
            assert value.dtype == np.float32 and np.all(np.isfinite(value)), key


def test_observation_describes_the_selected_population(trajectory):
    env, traj = trajectory
    budget = FAST["budget"]
    for step, (obs, _, _, info) in enumerate(traj):
        records, selected = info["records"], info["selected"]
        assert obs["generation"][0] == info["generation"] == step
        assert obs["budget_spent"][0] == pytest.approx(min(info["interactions"] / budget, 1.0))
        assert obs["replay_fill"][0] == pytest.approx(info["interactions"] / 1_000_000)
        for slot, parent in enumerate(selected):
            rec = records[parent]
            assert obs["fitness"][slot, 0] == pytest.approx(
                np.clip(symlog(rec["fitness"]), -FITNESS_CLIP, FITNESS_CLIP)
            )
            assert obs["actor_lr"][slot] == pytest.approx(math.log10(rec["actor_lr"]), abs=1e-6)
            assert obs["critic_lr"][slot] == pytest.approx(math.log10(rec["critic_lr"]), abs=1e-6)
            assert obs["num_layers"][slot] == len(rec["hidden_sizes"])
            sizes = obs["layer_sizes"][slot]
            assert list(sizes[: len(rec["hidden_sizes"])]) == rec["hidden_sizes"]
            assert not sizes[len(rec["hidden_sizes"]) :].any()
            assert obs["age"][slot] == step
            assert obs["last_operator"][slot] == (-1 if step == 0 else ACTIONS[step - 1][parent])
    # the architecture operators of the run show up in the observation
    final = traj[-1][0]
    assert final["layer_sizes"].sum() > 2 * 16


def test_flatten_observation_works():
    env = gym.wrappers.FlattenObservation(make_env())
    try:
        obs, _ = env.reset(seed=0)
        assert obs.ndim == 1 and obs.shape == env.observation_space.shape
        assert obs.shape[0] == gym.spaces.flatdim(env.unwrapped.observation_space)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.array([0, 3]))
        assert env.observation_space.contains(obs)
    finally:
        env.close()


# ---------------------------------------------------------------------- info
def test_info_keys_and_types(trajectory):
    _, traj = trajectory
    for _, _, _, info in traj:
        assert isinstance(info["interactions"], int)
        assert isinstance(info["best_fitness"], float)
        assert isinstance(info["generation"], int)
        assert len(info["records"]) == 2
        for slot, rec in enumerate(info["records"]):
            for key in ("id", "parent_id", "operator", "fitness"):
                assert key in rec, key
            assert rec["slot"] == slot
            assert isinstance(rec["fitness"], float) and math.isfinite(rec["fitness"])
        assert info["best_fitness"] == max(r["fitness"] for r in info["records"])
        assert "timings" not in info and "last_timings" not in info


def test_info_records_operators_and_lineage(trajectory):
    env, traj = trajectory
    first = traj[0][3]
    assert [r["operator"] for r in first["records"]] == ["init", "init"]
    assert [r["parent_id"] for r in first["records"]] == [None, None]
    seen_ids = {r["id"] for r in first["records"]}
    for step in range(1, len(traj)):
        prev, info = traj[step - 1][3], traj[step][3]
        action = ACTIONS[step - 1]
        for slot, rec in enumerate(info["records"]):
            assert rec["operator"] == OPERATORS[action[slot]]
            assert rec["code"] == action[slot]
            # the member in this slot is a fresh copy (new id) of the one selected into it
            assert rec["parent_id"] == prev["records"][prev["selected"][slot]]["id"]
            assert rec["id"] not in seen_ids
            seen_ids.add(rec["id"])
            assert rec["train_steps"] == 20
            assert rec["diverged"] is False
        # elitism: slot 0 holds the copy of the best evaluated member
        fit = [r["fitness"] for r in prev["records"]]
        assert prev["selected"][0] == int(np.argmax(fit))
    assert set(env.unwrapped.last_timings) == {"mutate", "train", "evaluate", "select"}


def test_interactions_count_every_step(trajectory):
    _, traj = trajectory
    previous = 0
    for _, _, _, info in traj:
        spent = info["interactions"] - previous
        # each of the 2 members: at least min_eval_steps and whole 200-step episodes
        assert spent == 2 * PENDULUM_EPISODE
        previous = info["interactions"]


# ----------------------------------------------------- reward and termination
def test_reward_is_improvement_of_best_fitness_until_termination():
    env = make_env(budget=2000)  # reset (400) + 4 generations of 400
    try:
        obs, info = env.reset(seed=3)
        initial_best = info["best_fitness"]
        policy = UniformMutationPolicy(env.action_space, seed=0)
        rewards, best, terminated, steps = [], initial_best, False, 0
        while not terminated:
            assert info["interactions"] < 2000
            obs, reward, terminated, truncated, info = env.step(policy(obs, info))
            assert reward == pytest.approx(info["best_fitness"] - best, abs=1e-9)
            best = info["best_fitness"]
            rewards.append(reward)
            steps += 1
        assert steps == 4
        assert info["interactions"] >= 2000
        assert sum(rewards) == pytest.approx(info["best_fitness"] - initial_best, abs=1e-6)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.array([0, 0]))
        # reset starts a new meta-episode
        env.reset(seed=3)
        env.step(np.array([0, 0]))
    finally:
        env.close()


def test_last_generation_may_overshoot_the_budget():
    env = make_env(budget=700)  # reset spends 400; the next generation 400 more
    try:
        env.reset(seed=0)
        *_, terminated, _, info = env.step(np.array([0, 0]))
        assert terminated and info["interactions"] == 800
    finally:
        env.close()


@pytest.mark.parametrize("reward", ["best", "mean_improvement"])
def test_reward_options(reward):
    env = make_env(reward=reward)
    try:
        _, info0 = env.reset(seed=0)
        _, r, _, _, info1 = env.step(np.array([0, 0]))
        if reward == "best":
            assert r == info1["best_fitness"]
        else:
            mean = lambda info: float(np.mean([x["fitness"] for x in info["records"]]))  # noqa: E731
            assert r == pytest.approx(mean(info1) - mean(info0))
    finally:
        env.close()


def test_step_before_reset_raises():
    env = make_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0, 0]))


def test_mutate_elite_false_ignores_slot_zero_action():
    env = make_env(mutate_elite=False)
    try:
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.array([3, 3]))
        assert info["records"][0]["operator"] == "noop"
        assert info["records"][1]["operator"] == "architecture"
    finally:
        env.close()


def test_a_diverged_member_does_not_crash_the_run():
    env = make_env(population_size=3)
    try:
        env.reset(seed=0)
        member = env.unwrapped.searl.population[1]
        with torch.no_grad():
            member.agent.actor.out.weight.fill_(float("nan"))
        obs, reward, _, _, info = env.step(np.array([0, 0, 0]))
        rec = info["records"][1]
        assert rec["fitness"] == float("-inf")
        assert math.isfinite(reward) and math.isfinite(info["best_fitness"])
        assert env.observation_space.contains(obs)
        assert info["selected"][0] != 1  # never the elite
        assert info["interactions"] == 3 * PENDULUM_EPISODE + 2 * PENDULUM_EPISODE  # the diverged one did not act
    finally:
        env.close()


# ----------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "kwargs,error,needle",
    [
        (dict(task="NoSuchTask-v0"), ValueError, "NoSuchTask-v0"),
        (dict(task="Pendulum-v99"), ValueError, "Pendulum-v99"),
        (dict(task="CartPole-v1", algorithm="td3"), ValueError, "invalid algorithm='td3' for task 'CartPole-v1'"),
        (dict(task="Pendulum-v1", algorithm="dqn"), ValueError, "DQN needs a gymnasium.spaces.Discrete"),
        (dict(population_size=1), ValueError, "population_size=1"),
        (dict(tournament_size=3), ValueError, "tournament_size=3"),  # > population_size 2
        (dict(budget=-100), ValueError, "budget=-100"),
        (dict(budget=300), ValueError, "budget=300"),  # one generation is >= 2 x 200
        (dict(hidden_sizes=[16, 16, 16, 16]), ValueError, "[16, 16, 16, 16]"),
        (dict(populaton_size=2), TypeError, "populaton_size"),
        (dict(budget="6000"), TypeError, "'6000'"),
    ],
)
def test_bad_config_raises_with_the_value(kwargs, error, needle):
    with pytest.raises(error) as err:
        make_env(**kwargs)
    assert needle in str(err.value)


def test_budget_smaller_than_one_generation_counts_whole_episodes():
    """An evaluation always completes a whole episode, so with min_eval_steps (50) below Pendulum's
    200-step episode one generation is 2 x 200 = 400 interactions: budget=300 is a configuration
    error (spec), even though 300 >= population_size x min_eval_steps = 100. Raising at construction
    or at the first reset are both fine; silently spending 400 of a 300 budget is not."""
    with pytest.raises(ValueError) as err:
        env = make_env(min_eval_steps=50, budget=300)
        try:
            env.reset(seed=0)
        finally:
            env.close()
    assert "300" in str(err.value)


@pytest.mark.parametrize(
    "action,needle",
    [
        ([0, 1, 2], "(3,)"),
        ([[0, 1]], "(1, 2)"),
        ([0], "(1,)"),
        ([5, 0], "5"),
        ([0, -1], "-1"),
        ([0.5, 1], "0.5"),
    ],
)
def test_bad_action_raises_with_the_value_and_changes_nothing(trajectory, action, needle):
    env, _ = trajectory
    before = env.unwrapped.searl.interactions
    with pytest.raises(ValueError) as err:
        env.step(action)
    assert needle in str(err.value)
    assert env.unwrapped.searl.interactions == before


def test_operator_code_errors_name_the_code():
    env = make_env()
    try:
        env.reset(seed=0)
        for code in (5, -1):
            with pytest.raises(ValueError) as err:
                env.step(np.array([0, code]))
            assert f"[{code}]" in str(err.value)
        env.step(np.array([0, 4]))  # still usable afterwards
    finally:
        env.close()


# ---------------------------------------------------------------- short runs
def test_short_pendulum_run_with_uniform_policy():
    env = make_env(population_size=3, budget=20_000)
    try:
        obs, info = env.reset(seed=11)
        policy = UniformMutationPolicy(env.action_space, seed=11)
        assert isinstance(policy, MutationPolicy)
        interactions = info["interactions"]
        assert interactions == 3 * PENDULUM_EPISODE
        for generation in range(1, 4):
            action = policy(obs, info)
            assert env.action_space.contains(action)
            obs, reward, terminated, truncated, info = env.step(action)
            assert not terminated and not truncated
            assert info["generation"] == generation
            assert info["interactions"] == interactions + 3 * PENDULUM_EPISODE
            interactions = info["interactions"]
            assert env.observation_space.contains(obs)
            assert math.isfinite(reward) and math.isfinite(info["best_fitness"])
            for slot, rec in enumerate(info["records"]):
                assert rec["operator"] == OPERATORS[int(action[slot])]
                assert math.isfinite(rec["fitness"])
                # the recorded architecture is the member's real one (actor and critics agree)
                assert len(rec["hidden_sizes"]) <= 3 and all(h <= 500 for h in rec["hidden_sizes"])
        for member in env.unwrapped.searl.population:
            sizes = {tuple(net.hidden_sizes) for net in member.agent.networks.values()}
            assert len(sizes) == 1
        assert len(env.unwrapped.searl.replay) == interactions
    finally:
        env.close()


def test_halfcheetah_smoke_generation(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT (a deprecation warning) into the cwd
    env = SEARLEnv(
        task="HalfCheetah-v5",
        population_size=2,
        budget=4000,
        min_eval_steps=10,
        hidden_sizes=[16],
        min_train_steps=10,
        train_fraction=0.0,
    )
    try:
        obs, info = env.reset(seed=0)
        assert info["interactions"] == 2 * 1000  # one whole 1000-step episode per member
        assert all(math.isfinite(r["fitness"]) for r in info["records"])
        obs, reward, terminated, truncated, info = env.step(np.array([1, 3]))
        assert info["interactions"] == 4000
        assert terminated and not truncated
        assert math.isfinite(reward) and math.isfinite(info["best_fitness"])
        assert all(math.isfinite(r["fitness"]) for r in info["records"])
        assert env.observation_space.contains(obs)
        assert env.unwrapped.searl.obs_dim == 17
    finally:
        env.close()


def test_budget_of_exactly_one_generation_is_refused_by_validation_with_the_reset_rule():
    """budget == population_size x min_eval_steps: the first evaluation alone spends all of it, so
    validation refuses it, with the same rule (and words) that reset uses for longer episodes."""
    with pytest.raises(ValueError, match=r"invalid budget=400: must be more than one generation") as at_build:
        make_env(population_size=2, min_eval_steps=200, budget=400)
    with pytest.raises(ValueError, match=r"invalid budget=300: must be more than one generation") as at_reset:
        make_env(population_size=2, min_eval_steps=50, budget=300).reset(seed=0)
    assert "first evaluation alone spends" in str(at_build.value) and "first evaluation alone spends" in str(
        at_reset.value
    )
    make_env(population_size=2, min_eval_steps=200, budget=401).reset(seed=0)  # one more interaction is enough


@pytest.mark.parametrize("trainer", ["auto", "sequential", "stacked"])
def test_trainer_backend_is_resolved_once_and_recorded(trainer, tmp_path):
    from autorl_gym.algorithms.td3 import BACKENDS, fused_available

    env = make_env(trainer=trainer)
    expected = ("fused" if fused_available() else "stacked") if trainer == "auto" else trainer
    assert env.trainer_backend == expected and expected in BACKENDS
    assert env.config.run.trainer == expected  # what config.yaml and checkpoints hold
    env.reset(seed=0)
    assert env.searl.trainer_backend == expected
    path = env.save(tmp_path / "ckpt.pt")
    assert SEARLEnv.load(path).trainer_backend == expected


def test_resume_under_another_backend_warns(tmp_path, caplog):
    env = make_env(trainer="sequential")
    env.reset(seed=0)
    path = env.save(tmp_path / "ckpt.pt")
    with caplog.at_level("WARNING", logger="autorl_gym.env"):
        resumed = SEARLEnv.load(path, trainer="stacked")
    assert resumed.trainer_backend == "stacked"
    assert "'sequential'" in caplog.text and "'stacked'" in caplog.text and "float rounding" in caplog.text


def test_observation_reports_actor_saturation_and_records_carry_it():
    env = make_env()
    obs, info = env.reset(seed=0)
    assert obs["saturation"].shape == (2,) and np.all((0 <= obs["saturation"]) & (obs["saturation"] <= 1))
    # Drive member 0's actor into saturation: a huge output bias puts tanh at +1 on every state.
    with torch.no_grad():
        env.unwrapped.searl.population[0].agent.actor.out.bias.fill_(100.0)
    env.unwrapped.searl.measure_saturation()
    assert env.unwrapped.current_observation()["saturation"][0] == 1.0
    obs, _, _, _, info = env.step(np.zeros(2, dtype=np.int64))
    assert all(0.0 <= r["saturation"] <= 1.0 for r in info["records"])


def test_random_initial_hyperparameters_come_from_the_pbt_space_and_are_seeded():
    cfg = dict(FAST, population_size=6, init_hyperparameters="random")
    a, b = SEARLEnv(**cfg), SEARLEnv(**cfg)
    a.reset(seed=3)
    b.reset(seed=3)
    members = [m.hyperparameters() for m in a.unwrapped.searl.population]
    assert members == [m.hyperparameters() for m in b.unwrapped.searl.population]  # same seed, same draws
    for hp in members:
        assert 1 <= len(hp["hidden_sizes"]) <= 2 and all(128 <= h <= 384 for h in hp["hidden_sizes"])
        assert 1e-5 <= hp["actor_lr"] <= 5e-3 and 1e-5 <= hp["critic_lr"] <= 5e-3
        assert len(set(hp["activation"].values())) == 1  # one activation per member, for actor and critics
    assert len({tuple(hp["hidden_sizes"]) for hp in members}) > 1  # a diverse start, not six copies
    fixed = make_env(population_size=6)
    fixed.reset(seed=3)
    assert {tuple(m.agent.hidden_sizes) for m in fixed.searl.population} == {tuple(FAST["hidden_sizes"])}


@pytest.mark.parametrize(
    "setting, needle",
    [
        (dict(init_hyperparameters="diverse"), "init_hyperparameters='diverse'"),
        (dict(operators=[]), "operators=[]"),
        (dict(operators=["noop", "teleport"]), "teleport"),
        (dict(operators=["noop", "noop"]), "each once"),
    ],
)
def test_ablation_settings_are_checked(setting, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        make_env(**setting)


def test_ablation_settings_round_trip_through_yaml():
    cfg = SEARLConfig.from_kwargs(operators=["noop", "architecture"], init_hyperparameters="random")
    assert SEARLConfig.from_yaml(cfg.to_yaml()) == cfg


@pytest.mark.parametrize(
    "settings",
    [dict(task="Pendulum-v1"), dict(task="Pendulum-v1", algorithm="sac", sac_batch_size=32), dict(task="CartPole-v1")],
    ids=["td3", "sac", "dqn"],
)
def test_every_observation_key_of_every_algorithm_is_in_the_manual_and_the_docs_page(settings):
    """Regression: a SAC run's ``alpha_lr`` row was in neither ``help(SEARLEnv)`` nor docs/meta-environment.md."""
    page = (Path(__file__).parents[1] / "docs" / "meta-environment.md").read_text(encoding="utf-8")
    env = make_env(**settings, population_size=2, min_eval_steps=50, dqn_batch_size=32, atoms=11)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key in obs:
        assert f"| `{key}`" in SEARLEnv.__doc__ and f"| `{key}` |" in page, key
    env.close()
