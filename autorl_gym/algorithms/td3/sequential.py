"""The reference trainer: one member after another, each a plain loop of
:func:`~autorl_gym.algorithms.td3.td3_update`."""

from __future__ import annotations

import torch

from autorl_gym.algorithms.learner import phase_learner
from autorl_gym.algorithms.td3.agent import TD3Agent, td3_update
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.replay import ReplayMemory
from autorl_gym.trainers.base import SequentialTrainer as ReferenceBackend
from autorl_gym.trainers.phase import TrainStats, batch_to_torch, phase_draws, phase_stats


def train_td3(
    agent: TD3Agent, replay: ReplayMemory, steps: int, cfg: TD3Config, seed: int, keep: bool = False
) -> TrainStats:
    """One SEARL training phase of ``steps`` TD3 updates with batches from ``replay``.

    ``seed`` fixes the batch indices and the target-policy noise (see
    :func:`phase_draws`), so the result does not depend on which trainer
    backend ran it. ``keep``: continue with the agent's kept target networks and optimisers and keep them for
    the next phase (:func:`~autorl_gym.algorithms.learner.phase_learner`), else fresh ones (SEARL's rule).
    """
    learner = phase_learner(agent, keep)
    action_dim = agent.action_scale.numel()
    critic_sum = torch.zeros((), device=agent.device)
    actor_sum = torch.zeros((), device=agent.device)
    actor_updates = 0
    for start, indices, noises in phase_draws(replay, seed, steps, cfg.batch_size, action_dim, agent.device):
        for k in range(len(indices)):
            batch = batch_to_torch(replay.gather(indices[k]), agent.device)
            update_actor = (start + k + 1) % cfg.policy_delay == 0
            critic_loss, actor_loss = td3_update(learner, batch, cfg, update_actor, noises[k])
            critic_sum += critic_loss
            if actor_loss is not None:
                actor_sum += actor_loss
                actor_updates += 1
    return phase_stats([agent], steps, critic_sum[None], actor_sum[None], actor_updates)[0]


class SequentialTrainer(ReferenceBackend):
    """TD3's reference backend (``trainer="sequential"``): :func:`train_td3` for each member in turn."""

    phase = staticmethod(train_td3)
