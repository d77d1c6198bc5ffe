"""REINFORCE with a baseline, across meta-episodes, for :class:`agents.flat_policy.LearnedMutationPolicy`.

One meta-episode is one SEARL run (``reset`` to termination). The policy's
log-probability of a step's action is the sum over slots of each slot's
categorical log-probability; its weight is the advantage of the step's
return-to-go over a running baseline. Rewards are in task units (fitness),
so both the baseline and the advantage scale are kept per task (and the
baseline per generation index): a Pendulum run and a Reacher run then
count alike.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation

if TYPE_CHECKING:
    from agents.flat_policy import LearnedMutationPolicy


class ReturnBaseline:
    """Running mean of the return-to-go per (task, generation), and a running advantage scale per task.

    :param rate: weight of a new value in the exponential moving averages, in (0, 1].
    """

    def __init__(self, rate: float = 0.2) -> None:
        if not 0 < rate <= 1:
            raise ValueError(f"baseline rate must be in (0, 1], got {rate}")
        self.rate = rate
        self.mean: dict[tuple[str, int], float] = {}
        self.square: dict[str, float] = {}

    def advantages(self, task: str, returns: np.ndarray) -> np.ndarray:
        """Normalised advantages of one episode's returns-to-go, then update the statistics with them."""
        baseline = np.array([self.mean.get((task, t), g) for t, g in enumerate(returns)])
        advantage = returns - baseline
        mean_square = float(np.mean(advantage**2))
        if task in self.square:
            self.square[task] += self.rate * (mean_square - self.square[task])
        elif mean_square > 0:
            self.square[task] = mean_square
        scale = math.sqrt(self.square.get(task, 0.0))
        for t, g in enumerate(returns):
            old = self.mean.get((task, t), g)
            self.mean[(task, t)] = old + self.rate * (g - old)
        return advantage / scale if scale > 0 else advantage


def returns_to_go(rewards: Sequence[float], gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma * G_{t+1}`` for every step of one episode."""
    out = np.zeros(len(rewards))
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = float(rewards[t]) + gamma * running
        out[t] = running
    return out


def train_reinforce(
    policy: LearnedMutationPolicy,
    env: Any,
    episodes: int,
    *,
    tasks: Sequence[str] | None = None,
    lr: float = 3e-3,
    episodes_per_update: int = 2,
    entropy_coef: float = 0.01,
    gamma: float = 1.0,
    baseline: ReturnBaseline | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Train ``policy`` for ``episodes`` meta-episodes on ``env``; returns one dict per episode.

    :param policy: the policy to train (in place, sampling from its own generators).
    :param env: a ``SEARLEnv`` (or ``gymnasium.make`` of it); a Dict observation is wrapped in
        ``FlattenObservation``.
    :param episodes: meta-episodes to run.
    :param tasks: inner tasks to cycle through (``reset(options={"task": ...})``); ``None`` leaves
        the choice to the env (its ``task`` or ``task_pool``).
    :param lr: Adam learning rate.
    :param episodes_per_update: meta-episodes per gradient step.
    :param entropy_coef: weight of the mean per-slot entropy bonus (keeps the policy exploring).
    :param gamma: discount of the meta-reward within an episode (1: the episode's return is
        the final best fitness minus the initial one).
    :param baseline: running baseline to use and update (a new one if ``None``).
    :param callback: called with each episode's dict as soon as it is done (progress output; ``loss``
        is there once the episode's update ran). Each call makes a new Adam optimiser.
    :returns: per episode ``episode``, ``task``, ``return``, ``initial_best``, ``final_best``,
        ``generations``, ``interactions``, ``seconds`` and ``loss`` (of the update it fed).
    """
    if episodes < 1 or episodes_per_update < 1:
        raise ValueError(f"episodes ({episodes}) and episodes_per_update ({episodes_per_update}) must be >= 1")
    policy.check_env(env)
    flat_env = FlattenObservation(env) if isinstance(env.observation_space, spaces.Dict) else env
    baseline = baseline if baseline is not None else ReturnBaseline()
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=lr)
    history: list[dict[str, Any]] = []
    batch_obs: list[np.ndarray] = []
    batch_actions: list[np.ndarray] = []
    batch_advantages: list[np.ndarray] = []
    pending: list[dict[str, Any]] = []
    for episode in range(episodes):
        start = time.perf_counter()
        options = {"task": tasks[episode % len(tasks)]} if tasks else None
        obs, info = flat_env.reset(seed=int(policy.rng.integers(2**31 - 1)), options=options)
        task = str(flat_env.unwrapped.task)
        initial_best = float(info["best_fitness"])
        observations, actions, rewards = [], [], []
        terminated = truncated = False
        while not (terminated or truncated):
            action = policy.act(obs, greedy=False)
            observations.append(policy.flatten(obs))
            actions.append(action)
            obs, reward, terminated, truncated, info = flat_env.step(action)
            rewards.append(float(reward))
        batch_obs.extend(observations)
        batch_actions.extend(actions)
        batch_advantages.append(baseline.advantages(task, returns_to_go(rewards, gamma)))
        entry = {
            "episode": policy.trained_episodes,
            "task": task,
            "return": float(sum(rewards)),
            "initial_best": initial_best,
            "final_best": float(info["best_fitness"]),
            "generations": len(rewards),
            "interactions": int(info["interactions"]),
            "seconds": time.perf_counter() - start,
        }
        policy.trained_episodes += 1
        history.append(entry)
        pending.append(entry)
        if len(pending) == episodes_per_update or episode == episodes - 1:
            loss = _reinforce_step(
                policy, optimizer, batch_obs, batch_actions, np.concatenate(batch_advantages), entropy_coef
            )
            for done in pending:
                done["loss"] = loss
            batch_obs, batch_actions, batch_advantages, pending = [], [], [], []
        if callback is not None:
            callback(entry)
    return history


def _reinforce_step(
    policy: LearnedMutationPolicy,
    optimizer: torch.optim.Optimizer,
    observations: list[np.ndarray],
    actions: list[np.ndarray],
    advantages: np.ndarray,
    entropy_coef: float,
) -> float:
    """One gradient step on ``-(advantage * log pi(a|s)) - entropy_coef * entropy``; returns the loss."""
    obs = torch.from_numpy(np.stack(observations).astype(np.float32))
    act = torch.from_numpy(np.stack(actions).astype(np.int64))
    adv = torch.from_numpy(advantages.astype(np.float32))
    log_probs = torch.log_softmax(policy.net(obs), dim=-1)  # (steps, slots, ops)
    taken = log_probs.gather(-1, act.unsqueeze(-1)).squeeze(-1).sum(-1)  # log pi(a|s), slots independent
    entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
    loss = -(adv * taken).mean() - entropy_coef * entropy
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return float(loss.detach())
