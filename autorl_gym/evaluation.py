"""Evaluation rollouts: each member acts in its own copy of the task, filling the shared replay."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from autorl_gym.algorithms.td3 import TD3Agent, add_exploration_noise
from autorl_gym.replay import SharedReplay


def make_task(task: str) -> gym.Env:
    """``gymnasium.make(task)`` with one clear error for unknown ids or spaces TD3 cannot handle."""
    try:
        env = gym.make(task)
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, DependencyNotInstalled...
        raise ValueError(f"unknown or unavailable task {task!r}: {exc}") from exc
    check_task_spaces(task, env)
    return env


def check_task_spaces(task: str, env: gym.Env) -> None:
    """TD3 needs a bounded ``Box`` action space and a ``Box`` observation space."""
    act, obs = env.action_space, env.observation_space
    if not isinstance(act, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"task {task!r} has action space {act}, but TD3 needs a continuous gymnasium.spaces.Box action space"
        )
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        env.close()
        raise ValueError(f"task {task!r} has an unbounded action space {act}; TD3 needs finite bounds")
    if not isinstance(obs, gym.spaces.Box):
        env.close()
        raise ValueError(f"task {task!r} has observation space {obs}, but the MLP agents need a gymnasium.spaces.Box")


@dataclass
class Rollout:
    """What one member's evaluation produced."""

    returns: list[float]
    steps: int
    transitions: dict[str, np.ndarray] = field(repr=False)

    @property
    def fitness(self) -> float:
        """Mean return of the completed episodes."""
        return float(np.mean(self.returns))


def rollout(
    agent: TD3Agent,
    env: gym.Env,
    rng: np.random.Generator,
    min_steps: int,
    noise: float,
    random_actions: bool = False,
    min_episodes: int = 1,
) -> Rollout:
    """Act until at least ``min_episodes`` episodes have ended and ``min_steps`` steps were taken.

    The last episode is always completed. Every episode starts from
    ``env.reset(seed=...)`` with a seed from ``rng``. ``terminated`` is stored
    as the true end of the episode; a truncation (time limit) is not terminal.
    """
    low, high = env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
    obs_buf, act_buf, rew_buf, next_buf, term_buf = [], [], [], [], []
    returns: list[float] = []
    steps = 0
    while len(returns) < min_episodes or steps < min_steps:
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        episode_return, done = 0.0, False
        while not done:
            if random_actions:
                action = rng.uniform(low, high).astype(np.float32)
            else:
                action = agent.act(obs[None], noise, rng)[0]
            next_obs, reward, terminated, truncated, _ = env.step(action.reshape(env.action_space.shape))
            next_obs = np.asarray(next_obs, dtype=np.float32).reshape(-1)
            obs_buf.append(obs)
            act_buf.append(action.reshape(-1))
            rew_buf.append(float(reward))
            next_buf.append(next_obs)
            term_buf.append(float(terminated))
            episode_return += float(reward)
            steps += 1
            obs = next_obs
            done = terminated or truncated
        returns.append(episode_return)
    transitions = {
        "obs": np.stack(obs_buf),
        "actions": np.stack(act_buf),
        "rewards": np.asarray(rew_buf, dtype=np.float32),
        "next_obs": np.stack(next_buf),
        "terminated": np.asarray(term_buf, dtype=np.float32),
    }
    return Rollout(returns=returns, steps=steps, transitions=transitions)


def store(replay: SharedReplay, result: Rollout) -> None:
    t = result.transitions
    replay.add(t["obs"], t["actions"], t["rewards"], t["next_obs"], t["terminated"])


def noise_free_return(agent: TD3Agent, env: gym.Env, episodes: int, rng: np.random.Generator) -> float:
    """Mean return of ``episodes`` noise-free episodes (for reporting; nothing is stored)."""
    result = rollout(agent, env, rng, min_steps=0, noise=0.0, min_episodes=episodes)
    return result.fitness


__all__ = ["Rollout", "add_exploration_noise", "make_task", "rollout", "noise_free_return", "store"]
