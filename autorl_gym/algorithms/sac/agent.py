"""SAC (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and Applications"): the agent and its update, the
readable reference.

Twin critics with target networks, a squashed Gaussian actor and automatic entropy tuning (target entropy
``-|A|``), following the paper's second version and Stable-Baselines3's defaults where the paper is silent: the
order of one gradient step (the entropy coefficient first, then the critics, then the actor, then the targets), the
``log_std`` clamp ``[-20, 2]``, the log-probability in the squashed ``[-1, 1]`` space with ``1e-6`` inside the
log, a critic loss of half the sum of the two mean squared errors, ``tau = 0.005``, a batch of 256, the entropy
coefficient starting at 1. Its deviations from both are in the deviations table (docs/algorithms.md).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn

from autorl_gym.algorithms.learner import ADAM_KWARGS
from autorl_gym.algorithms.sac.settings import SACConfig
from autorl_gym.algorithms.td3 import TD3Agent, critic_input

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""The clamp of the actor's ``log_std`` (Stable-Baselines3's)."""
SQUASH_EPS = 1e-6
"""Inside ``log(1 - tanh(u)^2 + eps)`` of the squashed log-probability (Stable-Baselines3's)."""


class SACAgent(TD3Agent):
    """A squashed Gaussian actor (its network outputs the mean and ``log_std`` of each action dimension), twin
    critics and a learned entropy coefficient ``alpha = exp(log_alpha)``, with three learning rates.

    The networks, their growth and :meth:`clone`, :meth:`to` and :meth:`parameters_finite` are TD3's (the critics
    read the action in the task's units, as TD3's, so the shared replay holds one kind of transition).
    """

    KIND = "sac"
    LEARNING_RATES: tuple[str, ...] = ("actor_lr", "critic_lr", "alpha_lr")
    ACTOR_OUTPUTS = 2
    ACTOR_OUTPUT_ACTIVATION = None

    def __init__(
        self,
        obs_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        hidden_sizes,
        activation: str = "relu",
        layer_norm: bool = True,
        actor_lr: float = 3e-4,
        critic_lr: float = 3e-4,
        alpha_lr: float = 3e-4,
        log_alpha: float = 0.0,
        max_layers: int = 3,
        max_units: int = 500,
        generator: torch.Generator | None = None,
        device: str | torch.device = "cpu",
        n_critics: int = 2,
    ) -> None:
        if n_critics != 2:
            raise ValueError(f"invalid n_critics={n_critics!r}: SAC's update has twin critics")
        self.alpha_lr = float(alpha_lr)
        self.log_alpha = torch.tensor(float(log_alpha))
        """``log`` of the entropy coefficient, learned with its own Adam (``alpha_lr``); part of the agent's state."""
        super().__init__(
            obs_dim, action_low, action_high, hidden_sizes, activation=activation, layer_norm=layer_norm,
            actor_lr=actor_lr, critic_lr=critic_lr, max_layers=max_layers, max_units=max_units, generator=generator,
            device=device, critic_output_scale=None,  # the critics' outputs as initialised (SB3's)
        )  # fmt: skip
        self.learner: SACLearner | None = None

    def to(self, device: str | torch.device) -> SACAgent:
        super().to(device)
        self.log_alpha = self.log_alpha.to(self.device)
        return self

    @property
    def act_dim(self) -> int:
        return self.action_scale.numel()

    def state(self) -> dict:
        return {**super().state(), "alpha_lr": self.alpha_lr, "log_alpha": float(self.log_alpha.detach())}

    @classmethod
    def saved_settings(cls, state: dict) -> dict:
        return {"alpha_lr": state["alpha_lr"], "log_alpha": state["log_alpha"]}

    def trained_state(self) -> dict:
        """A training phase also tunes the entropy coefficient."""
        return {"log_alpha": float(self.log_alpha.detach())}

    def load_trained_state(self, state: dict) -> None:
        if "log_alpha" in state:
            self.log_alpha = torch.tensor(float(state["log_alpha"]), device=self.device)

    def make_learner(self) -> SACLearner:
        return SACLearner(self)

    # -------------------------------------------------------------- acting
    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Gaussian's mean and ``log_std`` (clamped) before the squashing."""
        return split_output(self.actor(obs))

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """Actions in the task's units: the squashed mean where ``noise`` is ``None`` or 0 (noise-free), else a
        sample of the policy, its Gaussian draws from ``rng``."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        mean, log_std = self.distribution(obs_t)
        if noise:
            eps = torch.as_tensor(rng.standard_normal(mean.shape).astype(np.float32), device=self.device)
            mean = mean + log_std.exp() * eps
        action = torch.tanh(mean) * self.action_scale + self.action_bias
        low, high = self.action_low.cpu().numpy(), self.action_high.cpu().numpy()
        return np.clip(action.cpu().numpy(), low, high).astype(np.float32)


def split_output(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An actor's output ``(..., 2 A)`` as the mean and the clamped ``log_std`` of each action dimension."""
    mean, log_std = out.chunk(2, dim=-1)
    return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


def squashed_sample(out: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised sample ``tanh(mean + std * eps)`` in ``[-1, 1]`` and its log-probability there (summed over
    the action dimensions): the Gaussian's, less ``sum log(1 - tanh(u)^2 + eps)``."""
    mean, log_std = split_output(out)
    u = mean + log_std.exp() * eps
    gaussian = (-0.5 * eps.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    squashed = torch.tanh(u)
    return squashed, gaussian - torch.log(1.0 - squashed.square() + SQUASH_EPS).sum(-1)


class SACLearner:
    """A training phase's state: target critics and the three Adam optimisers (actor, critics, ``log_alpha``)."""

    def __init__(self, agent: SACAgent) -> None:
        self.agent = agent
        self.critic_1_target = copy.deepcopy(agent.critic_1).requires_grad_(False)
        self.critic_2_target = copy.deepcopy(agent.critic_2).requires_grad_(False)
        self.actor_params = list(agent.actor.parameters())
        self.critic_params = list(agent.critic_1.parameters()) + list(agent.critic_2.parameters())
        agent.log_alpha = agent.log_alpha.detach().clone().requires_grad_(True)
        self.actor_optimizer = torch.optim.Adam(self.actor_params, lr=agent.actor_lr, **ADAM_KWARGS)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=agent.critic_lr, **ADAM_KWARGS)
        self.alpha_optimizer = torch.optim.Adam([agent.log_alpha], lr=agent.alpha_lr)
        self.targets = [self.critic_1_target, self.critic_2_target]
        self.target_params = [p for net in self.targets for p in net.parameters()]

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.actor_optimizer, self.critic_optimizer, self.alpha_optimizer]

    def learning_rates(self) -> list[float]:
        return [self.agent.actor_lr, self.agent.critic_lr, self.agent.alpha_lr]


def sac_update(learner: SACLearner, batch: dict[str, torch.Tensor], cfg: SACConfig, noise: torch.Tensor):
    """One SAC gradient step on ``batch``; returns (critic loss, actor loss).

    ``noise``: raw ``N(0, 1)`` draws ``(B, 2 A)``, the first ``A`` columns for the actions sampled at the batch's
    observations (the actor's and the entropy coefficient's losses), the last ``A`` for those at the next
    observations (the target); a trainer draws them per member from its seed.
    """
    agent = learner.agent
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    next_obs, terminated = batch["next_obs"], batch["terminated"]
    eps_pi, eps_next = noise.chunk(2, dim=-1)
    target_entropy = -agent.act_dim if cfg.target_entropy is None else cfg.target_entropy

    squashed_pi, log_prob = squashed_sample(agent.actor(obs), eps_pi)
    alpha_loss = -(agent.log_alpha * (log_prob + target_entropy).detach()).mean()
    alpha = agent.log_alpha.detach().exp()
    learner.alpha_optimizer.zero_grad()
    alpha_loss.backward()
    learner.alpha_optimizer.step()

    with torch.no_grad():
        next_squashed, next_log_prob = squashed_sample(agent.actor(next_obs), eps_next)
        next_in = critic_input(next_obs, next_squashed * agent.action_scale + agent.action_bias)
        next_q = torch.min(learner.critic_1_target(next_in), learner.critic_2_target(next_in)).squeeze(-1)
        target_q = rewards + cfg.sac_gamma * (1.0 - terminated) * (next_q - alpha * next_log_prob)

    q_in = critic_input(obs, actions)
    q1, q2 = agent.critic_1(q_in).squeeze(-1), agent.critic_2(q_in).squeeze(-1)
    critic_loss = 0.5 * (nn.functional.mse_loss(q1, target_q) + nn.functional.mse_loss(q2, target_q))
    learner.critic_optimizer.zero_grad()
    critic_loss.backward()
    learner.critic_optimizer.step()

    pi_in = critic_input(obs, squashed_pi * agent.action_scale + agent.action_bias)
    q_pi = torch.min(agent.critic_1(pi_in), agent.critic_2(pi_in)).squeeze(-1)
    actor_loss = (alpha * log_prob - q_pi).mean()
    learner.actor_optimizer.zero_grad()
    actor_loss.backward()
    learner.actor_optimizer.step()
    with torch.no_grad():
        online = [p for net in (agent.critic_1, agent.critic_2) for p in net.parameters()]
        torch._foreach_lerp_(learner.target_params, online, cfg.sac_tau)
    return critic_loss.detach(), actor_loss.detach()
