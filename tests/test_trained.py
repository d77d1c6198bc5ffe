"""The trained agent in your own code: ``autorl_gym.load_agent`` and ``predict``, as a user calls them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from tiny import TINY_DQN, tiny

import autorl_gym
from autorl_gym.app.runner import run_experiment
from autorl_gym.checkpoint import CheckpointError
from autorl_gym.config import SEARLConfig


def trained_run(path, **settings) -> None:
    cfg = SEARLConfig.from_kwargs(**settings, out=str(path), test_episodes=1, verbosity="quiet", seed=0)
    run_experiment(cfg)
    assert (path / "best_agent.pt").is_file()


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("pendulum")
    trained_run(path, **tiny(population_size=2, budget=800))
    return path


def test_a_run_directory_or_its_file_loads_and_predicts_one_or_a_batch(pendulum_run):
    agent = autorl_gym.load_agent(pendulum_run)
    same = autorl_gym.load_agent(pendulum_run / "best_agent.pt")
    env = gym.make(agent.task)
    obs, _ = env.reset(seed=0)
    action, state = agent.predict(obs, deterministic=True)
    assert state is None and action.shape == env.action_space.shape and env.action_space.contains(action)
    np.testing.assert_array_equal(action, same.predict(obs, deterministic=True)[0])  # the same agent, the same action
    batch = np.stack([obs, env.observation_space.sample().astype(np.float32), obs])
    actions, _ = agent.predict(batch, deterministic=True)
    assert actions.shape == (3, *env.action_space.shape)
    np.testing.assert_allclose(actions[0], action, rtol=1e-6)
    np.testing.assert_allclose(actions[2], action, rtol=1e-6)
    env.step(action)  # the action is the task's own
    env.close()


def test_exploration_is_seeded_and_differs_from_the_deterministic_action(pendulum_run):
    obs = np.zeros(3, dtype=np.float32)
    a, b = autorl_gym.load_agent(pendulum_run, seed=1), autorl_gym.load_agent(pendulum_run, seed=1)
    noisy = [a.predict(obs, deterministic=False)[0] for _ in range(3)]
    assert all(np.array_equal(x, b.predict(obs, deterministic=False)[0]) for x in noisy)
    assert not all(np.array_equal(x, a.predict(obs, deterministic=True)[0]) for x in noisy)


def test_predict_takes_stable_baselines3s_signature_and_explores_by_default(pendulum_run):
    import inspect

    parameters = inspect.signature(autorl_gym.TrainedAgent.predict).parameters
    assert [(p.name, p.default) for p in list(parameters.values())[1:]] == [
        ("observation", inspect.Parameter.empty), ("state", None), ("episode_start", None), ("deterministic", False)
    ]  # fmt: skip
    sb3 = pytest.importorskip("stable_baselines3")
    theirs = inspect.signature(sb3.common.base_class.BaseAlgorithm.predict).parameters
    assert [(p.name, p.default) for p in parameters.values()] == [(p.name, p.default) for p in theirs.values()]
    obs = np.zeros(3, dtype=np.float32)
    a, b = autorl_gym.load_agent(pendulum_run, seed=2), autorl_gym.load_agent(pendulum_run, seed=2)
    np.testing.assert_array_equal(a.predict(obs)[0], b.predict(obs, deterministic=False)[0])  # the default explores
    assert not np.array_equal(a.predict(obs)[0], a.predict(obs, deterministic=True)[0])


def test_a_discrete_agent_returns_action_indices(tmp_path):
    trained_run(tmp_path / "cartpole", **{**TINY_DQN, "budget": 600})
    agent = autorl_gym.load_agent(tmp_path / "cartpole")
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert env.action_space.contains(int(action))
    actions, _ = agent.predict(np.stack([obs] * 4))
    assert actions.shape == (4,) and all(env.action_space.contains(int(a)) for a in actions)
    env.close()


def test_bad_paths_and_observations_are_one_clear_error(pendulum_run, tmp_path):
    with pytest.raises(CheckpointError, match="holds no best_agent.pt"):
        autorl_gym.load_agent(tmp_path)
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        autorl_gym.load_agent(tmp_path / "x.pt")
    agent = autorl_gym.load_agent(pendulum_run)
    with pytest.raises(ValueError, match=r"observation of shape \[1, 1, 3\]: this agent reads vectors"):
        agent.predict(np.zeros((1, 1, 3)))
