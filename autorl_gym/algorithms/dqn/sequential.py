"""The DQN trainer: one member after another, each a plain loop of :func:`~autorl_gym.algorithms.dqn.dqn_update`."""

from __future__ import annotations

import math

import numpy as np
import torch

from autorl_gym.algorithms.dqn.agent import DQNAgent, dqn_update
from autorl_gym.algorithms.dqn.settings import DQNConfig
from autorl_gym.algorithms.learner import phase_learner
from autorl_gym.replay import ReplayMemory
from autorl_gym.trainers.base import SequentialTrainer
from autorl_gym.trainers.phase import DRAW_BLOCK, TrainStats, batch_to_torch


def train_dqn(
    agent: DQNAgent, replay: ReplayMemory, steps: int, cfg: DQNConfig, seed: int, keep: bool = False
) -> TrainStats:
    """One SEARL training phase of ``steps`` DQN updates with batches from ``replay``.

    ``seed`` fixes everything random: ``np.random.default_rng(seed)`` draws the
    batch indices (``replay.sample_indices``, one call per block of
    ``DRAW_BLOCK`` updates, as :func:`~autorl_gym.trainers.phase.phase_draws`)
    and ``torch.Generator().manual_seed(seed)`` the NoisyNet noise of every
    update. ``replay.gather`` must give ``obs, actions, rewards, next_obs,
    terminated, discounts``. The agent is left noise-free. ``keep``: continue with the agent's kept target networks
    and optimiser (see :func:`~autorl_gym.algorithms.td3.sequential.train_td3`).
    """
    learner = phase_learner(agent, keep)
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(int(seed))
    loss_sum = torch.zeros((), device=agent.device)
    for start in range(0, steps, DRAW_BLOCK):
        indices = replay.sample_indices((min(DRAW_BLOCK, steps - start), cfg.dqn_batch_size), rng)
        for idx in indices:
            batch = batch_to_torch(replay.gather(idx), agent.device)
            loss_sum += dqn_update(learner, batch, cfg, generator)
    agent.clear_noise()
    loss = float(loss_sum) / max(steps, 1)
    return TrainStats(
        steps=steps,
        value_loss=loss,
        actor_loss=0.0,
        diverged=not (math.isfinite(loss) and agent.parameters_finite()),
    )


class DQNTrainer(SequentialTrainer):
    """The reference DQN backend (``trainer="sequential"``): :func:`train_dqn` for each member in turn."""

    phase = staticmethod(train_dqn)
