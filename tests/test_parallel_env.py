"""SEARLParallelEnv: the PettingZoo API, per-agent spaces and rewards, and equality with SEARLEnv."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test
from tiny import TINY_META_EPISODE as TINY

import autorl_gym
from autorl_gym import SEARLEnv, SEARLParallelEnv


def test_parallel_api_test_passes():
    env = SEARLParallelEnv(**TINY)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the API test passes an unknown reset option on purpose
        parallel_api_test(env, num_cycles=10)
    env.close()


def test_exported_and_spaces_are_cached_per_agent():
    assert autorl_gym.SEARLParallelEnv is SEARLParallelEnv
    env = SEARLParallelEnv(task="Pendulum-v1", population_size=3, hidden_sizes=[8], budget=5000)
    assert env.possible_agents == ["slot_0", "slot_1", "slot_2"]
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.action_space(agent) == spaces.Discrete(5)
        space = env.observation_space(agent)
        assert space["fitness"].shape == (env.env.config.run.fitness_history,)
        assert space["layer_sizes"].shape == (3,) and space["activation"].shape == (3,)
        assert space["population_fitness"].shape == (2,) and space["slot"].high[0] == 2
    with pytest.raises(KeyError, match="unknown agent"):
        env.observation_space("slot_3")
    env.close()


def test_same_seed_and_actions_give_the_gymnasium_trajectory():
    gym_env = SEARLEnv(**TINY)
    par_env = SEARLParallelEnv(**TINY)
    shared = SEARLParallelEnv(shared_reward=True, **TINY)
    obs, info = gym_env.reset(seed=5)
    par_obs, par_infos = par_env.reset(seed=5)
    shared.reset(seed=5)
    rng = np.random.default_rng(0)
    terminated = False
    while not terminated:
        assert set(par_obs) == set(par_env.agents) == set(par_env.possible_agents)
        for i, agent in enumerate(par_env.possible_agents):
            row = par_obs[agent]
            assert par_env.observation_space(agent).contains(row)
            for key in par_env.slot_keys:
                np.testing.assert_array_equal(row[key], obs[key][i].reshape(-1))
            for key in ("generation", "budget_spent", "replay_fill"):
                np.testing.assert_array_equal(row[key], obs[key])
            current = obs["fitness"][:, 0]
            np.testing.assert_allclose(row["population_fitness"], [current.mean(), current.max()], rtol=1e-6)
            assert row["slot"][0] == i
            assert par_infos[agent]["record"] == info["records"][i]
            assert par_infos[agent]["interactions"] == info["interactions"]
        np.testing.assert_array_equal(par_env.state(), spaces.flatten(gym_env.observation_space, obs))
        action = rng.integers(0, 5, size=TINY["population_size"])
        obs, reward, terminated, truncated, info = gym_env.step(action)
        actions = {agent: int(a) for agent, a in zip(par_env.possible_agents, action)}
        par_obs, rewards, terminations, truncations, par_infos = par_env.step(actions)
        _, shared_rewards, _, _, _ = shared.step(actions)
        assert all(r == reward for r in shared_rewards.values())
        for i, agent in enumerate(par_env.possible_agents):
            rec = info["records"][i]
            gain = rec["fitness"] - rec["parent_fitness"]
            assert rewards[agent] == (gain if math.isfinite(gain) else 0.0)
            assert terminations[agent] is terminated and truncations[agent] is False
            assert par_infos[agent]["selected_from"] == info["selected"][i]
    for i, agent in enumerate(par_env.possible_agents):  # the terminal observation too
        np.testing.assert_array_equal(par_obs[agent]["fitness"], obs["fitness"][i])
    assert par_env.agents == [] and shared.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        par_env.step({})
    for env in (gym_env, par_env, shared):
        env.close()


def test_reset_passes_the_task_option_and_warns_about_others():
    env = SEARLParallelEnv(
        task_pool=("Pendulum-v1", "InvertedPendulum-v5"), **{k: v for k, v in TINY.items() if k != "task"}
    )
    env.reset(seed=0, options={"task": "InvertedPendulum-v5"})
    assert env.env.task == "InvertedPendulum-v5"
    with pytest.warns(UserWarning, match="ignores options"):
        env.reset(seed=0, options={"task": "Pendulum-v1", "speed": 2})
    assert env.env.task == "Pendulum-v1"
    env.close()


def test_step_rejects_missing_unknown_and_bad_actions():
    env = SEARLParallelEnv(**TINY)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"slot_0": 0})
    with pytest.raises(ValueError, match="unknown"):
        env.step({"slot_0": 0, "slot_1": 0, "slot_9": 0})
    with pytest.raises(ValueError, match="operator code"):
        env.step({"slot_0": 0, "slot_1": 7})
    with pytest.raises(ValueError, match="one operator code"):
        env.step({"slot_0": 0, "slot_1": [1, 2]})
    env.close()
