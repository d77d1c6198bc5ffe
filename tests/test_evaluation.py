"""Evaluation rollouts: stopping rule, replay contents, lockstep == member by member."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.evaluation import make_task, noise_free_return, rollout, rollout_lockstep


def pendulum_agent(hidden, seed, activation="relu") -> TD3Agent:
    env = gym.make("Pendulum-v1")
    space = env.action_space
    return TD3Agent(
        3, space.low, space.high, hidden, activation=activation, generator=torch.Generator().manual_seed(seed)
    )


def test_rollout_runs_full_episodes_and_min_steps():
    env = make_task("Pendulum-v1")  # 200-step episodes
    result = rollout(pendulum_agent([16], 0), env, np.random.default_rng(0), min_steps=250, noise=0.1)
    assert result.steps == 400 and len(result.returns) == 2
    assert result.transitions["obs"].shape == (400, 3)
    assert result.transitions["actions"].shape == (400, 1)
    assert np.all(np.abs(result.transitions["actions"]) <= 2.0)
    # Pendulum only truncates: no transition is terminal, so TD3 bootstraps through the time limit.
    assert result.transitions["terminated"].sum() == 0
    assert result.fitness == pytest.approx(np.mean(result.returns))
    # Consecutive transitions chain within an episode.
    np.testing.assert_array_equal(result.transitions["next_obs"][:-1][:199], result.transitions["obs"][1:200])


def test_terminal_transitions_are_marked():
    env = make_task("MountainCarContinuous-v0")
    agent = TD3Agent(2, env.action_space.low, env.action_space.high, [8], generator=torch.Generator().manual_seed(0))
    result = rollout(agent, env, np.random.default_rng(0), min_steps=1, noise=0.0, random_actions=True)
    # 999-step time limit: either it truncated (no terminal) or the single terminal is the last step.
    term = result.transitions["terminated"]
    assert term.sum() <= 1
    if term.sum() == 1:
        assert term[-1] == 1


def test_lockstep_equals_member_by_member():
    agents = [pendulum_agent([16], 1), pendulum_agent([24], 2, "tanh"), pendulum_agent([16, 8], 3, "elu")]
    envs_a = [make_task("Pendulum-v1") for _ in agents]
    envs_b = [make_task("Pendulum-v1") for _ in agents]
    seq = [rollout(a, e, np.random.default_rng(10 + i), 250, 0.1) for i, (a, e) in enumerate(zip(agents, envs_a))]
    lock = rollout_lockstep(agents, envs_b, [np.random.default_rng(10 + i) for i in range(3)], 250, 0.1)
    for s, b in zip(seq, lock):
        assert s.steps == b.steps
        np.testing.assert_allclose(s.returns, b.returns, rtol=1e-5)
        np.testing.assert_allclose(s.transitions["actions"], b.transitions["actions"], atol=1e-5)


def test_lockstep_random_warmup_equals_sequential():
    agents = [pendulum_agent([8], i) for i in range(2)]
    seq = [
        rollout(a, make_task("Pendulum-v1"), np.random.default_rng(i), 10, 0.1, random_actions=True)
        for i, a in enumerate(agents)
    ]
    lock = rollout_lockstep(
        agents, [make_task("Pendulum-v1") for _ in agents], [np.random.default_rng(i) for i in range(2)], 10, 0.1, True
    )
    for s, b in zip(seq, lock):
        np.testing.assert_array_equal(s.transitions["actions"], b.transitions["actions"])


def test_noise_free_return_is_deterministic():
    agent = pendulum_agent([16], 4)
    env = make_task("Pendulum-v1")
    a = noise_free_return(agent, env, 2, np.random.default_rng(5))
    b = noise_free_return(agent, env, 2, np.random.default_rng(5))
    assert a == b and np.isfinite(a)
