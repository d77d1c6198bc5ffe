"""SAC (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and Applications") as SEARL's third inner algorithm:
the registry's ``"sac"``, in one module (the agent, its update, its three trainer backends and its
:class:`~autorl_gym.algorithms.base.Algorithm`), as a new algorithm is meant to be added. It is longer than the
other modules for that reason.

Twin critics with target networks, a squashed Gaussian actor and automatic entropy tuning (target entropy
``-|A|``), following the paper's second version and Stable-Baselines3's defaults where the paper is silent: the
order of one gradient step (the entropy coefficient first, then the critics, then the actor, then the targets), the
``log_std`` clamp ``[-20, 2]``, the log-probability in the squashed ``[-1, 1]`` space with ``1e-6`` inside the
log, a critic loss of half the sum of the two mean squared errors, ``tau = 0.005``, a batch of 256, the entropy
coefficient starting at 1. Its deviations from both are in the deviations table (docs/algorithms.md).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from autorl_gym.algorithms.learner import phase_learner
from autorl_gym.algorithms.td3 import ADAM_KWARGS, TD3Agent, critic_input
from autorl_gym.algorithms.td3_algorithm import ActorCritic
from autorl_gym.config import SACConfig
from autorl_gym.devices import check_device
from autorl_gym.replay import ReplayMemory
from autorl_gym.stacking import StackedMLP
from autorl_gym.trainers import Trainer, fused_available, resolve_trainer, with_precision
from autorl_gym.trainers.base import GroupedTrainer
from autorl_gym.trainers.fused import FlatAdam, FlatStack, FusedTrainer
from autorl_gym.trainers.phase import (
    Replays,
    TrainStats,
    batch_to_torch,
    member_replays,
    phase_draws,
    phase_stats,
    stacked_draws,
)
from autorl_gym.trainers.stacked import BatchedAdam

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
    ) -> None:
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


def train_sac(
    agent: SACAgent, replay: ReplayMemory, steps: int, cfg: SACConfig, seed: int, keep: bool = False
) -> TrainStats:
    """One SEARL training phase of ``steps`` SAC updates (the reference): ``seed`` fixes the batches and the
    Gaussian draws, so no backend changes the result."""
    learner = phase_learner(agent, keep)
    critic_sum = torch.zeros((), device=agent.device)
    actor_sum = torch.zeros((), device=agent.device)
    for _, indices, noises in phase_draws(replay, seed, steps, cfg.batch_size, 2 * agent.act_dim, agent.device):
        for k in range(len(indices)):
            batch = batch_to_torch(replay.gather(indices[k]), agent.device)
            critic_loss, actor_loss = sac_update(learner, batch, cfg, noises[k])
            critic_sum += critic_loss
            actor_sum += actor_loss
    if not keep:  # a kept learner's optimiser holds the leaf it trains
        agent.log_alpha = agent.log_alpha.detach()
    return phase_stats([agent], steps, critic_sum[None], actor_sum[None], steps)[0]


class SequentialSACTrainer:
    """The reference backend (``trainer="sequential"``): one member's :func:`train_sac` after another."""

    name = "sequential"

    def __init__(self, cfg: SACConfig, keep_learner: bool = False) -> None:
        self.cfg, self.keep_learner = cfg, keep_learner

    def train(self, agents: Sequence[SACAgent], replay: Replays, steps: int, seeds: Sequence[int]):
        replays = member_replays(replay, len(agents))
        return [train_sac(a, r, steps, self.cfg, s, self.keep_learner) for a, r, s in zip(agents, replays, seeds)]


def _stacked_losses(actor, critic, critic_target, log_alpha, batch, noise, scale, bias, cfg, target_entropy):
    """Every member's three SAC losses ``(M,)`` at once, as :func:`sac_update` computes them for one."""
    m = log_alpha.shape[0]
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    next_obs, terminated = batch["next_obs"], batch["terminated"]
    eps_pi, eps_next = noise.chunk(2, dim=-1)
    squashed_pi, log_prob = squashed_sample(actor.forward(actor.params, obs), eps_pi)
    alpha_loss = -(log_alpha[:, None] * (log_prob + target_entropy).detach()).mean(-1)
    alpha = log_alpha.detach().exp()[:, None]
    with torch.no_grad():
        next_squashed, next_log_prob = squashed_sample(actor.forward(actor.params, next_obs), eps_next)
        next_in = critic_input(next_obs, next_squashed * scale + bias).repeat(2, 1, 1)
        next_q = critic.forward(critic_target, next_in).squeeze(-1)
        next_q = torch.min(next_q[:m], next_q[m:])
        target_q = rewards + cfg.sac_gamma * (1.0 - terminated) * (next_q - alpha * next_log_prob)
    q = critic.forward(critic.params, critic_input(obs, actions).repeat(2, 1, 1)).squeeze(-1)
    critic_losses = 0.5 * ((q[:m] - target_q).square().mean(-1) + (q[m:] - target_q).square().mean(-1))
    return alpha_loss, critic_losses, (squashed_pi, log_prob, alpha)


def train_sac_stacked(agents: Sequence[SACAgent], replay: Replays, steps: int, cfg: SACConfig, seeds) -> list:
    """One training phase for same-depth ``agents`` at once; the numbers of :func:`train_sac` per member, up to
    float rounding."""
    m, first = len(agents), agents[0]
    device = first.device
    scale, bias = first.action_scale, first.action_bias
    target_entropy = -first.act_dim if cfg.target_entropy is None else cfg.target_entropy
    actor = StackedMLP([a.actor for a in agents], device)
    critics = [a.critic_1 for a in agents] + [a.critic_2 for a in agents]
    critic = StackedMLP(critics, device, blocks=[(0, m), (m, 2 * m)])
    critic_target = [p.detach().clone() for p in critic.params]
    log_alpha = torch.stack([a.log_alpha.detach() for a in agents]).requires_grad_(True)
    lrs = {name: torch.tensor([getattr(a, name) for a in agents], device=device) for name in SACAgent.LEARNING_RATES}
    actor_opt = BatchedAdam(actor.params, actor.permute(lrs["actor_lr"]))
    critic_opt = BatchedAdam(critic.params, critic.permute(torch.cat([lrs["critic_lr"], lrs["critic_lr"]])))
    alpha_opt = BatchedAdam([log_alpha], lrs["alpha_lr"])
    losses = functools.partial(_stacked_losses, actor, critic, critic_target)
    critic_sum, actor_sum = torch.zeros(m, device=device), torch.zeros(m, device=device)
    for _, batch, noise in stacked_draws(replay, seeds, steps, cfg.batch_size, 2 * first.act_dim, device):
        alpha_loss, critic_losses, (squashed_pi, log_prob, alpha) = losses(
            log_alpha, batch, noise, scale, bias, cfg, target_entropy
        )
        alpha_opt.step(torch.autograd.grad(alpha_loss.sum(), [log_alpha]))
        critic_opt.step(torch.autograd.grad(critic_losses.sum(), critic.params))
        critic_sum.add_(critic_losses.detach())
        pi_in = critic_input(batch["obs"], squashed_pi * scale + bias).repeat(2, 1, 1)
        q_pi = critic.forward(critic.params, pi_in).squeeze(-1)
        actor_losses = (alpha * log_prob - torch.min(q_pi[:m], q_pi[m:])).mean(-1)
        actor_opt.step(torch.autograd.grad(actor_losses.sum(), actor.params))
        actor_sum.add_(actor_losses.detach())
        with torch.no_grad():
            torch._foreach_lerp_(critic_target, [p.detach() for p in critic.params], cfg.sac_tau)
    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    for agent, value in zip(agents, log_alpha.detach()):
        agent.log_alpha = value.clone()
        agent.learner = None
    return phase_stats(agents, steps, critic_sum, actor_sum, steps)


class StackedSACTrainer(GroupedTrainer):
    """``trainer="stacked"``: members of one depth in one stacked SAC update, differentiated by autograd."""

    name = "stacked"
    reference = staticmethod(train_sac)
    AUTO_CHUNK_FLOATS = 2**19
    AUTO_MAX_WIDTH = 256

    def train_chunk(self, agents: Sequence[SACAgent], replay: Replays, steps: int, seeds: Sequence[int]):
        return train_sac_stacked(agents, replay, steps, self.cfg, seeds)


def _squashed_sample_grad(out, eps, squashed, d_squashed, d_log_prob):
    """The gradient at the actor's output ``out`` of a loss that reads :func:`squashed_sample`'s ``squashed``
    (gradient ``d_squashed``, ``(M, B, A)``) and its log-probability (gradient ``d_log_prob``, ``(M, B, 1)``), as
    autograd takes it (the clamp passes the gradient on its closed range)."""
    mean, log_std = out.chunk(2, dim=-1)
    # d/ds of -log(1 - s^2 + eps) is 2 s / (1 - s^2 + eps); then through the tanh.
    d_u = (d_squashed + d_log_prob * (2.0 * squashed) / (1.0 - squashed.square() + SQUASH_EPS)) * (
        1.0 - squashed.square()
    )
    inside = (log_std >= LOG_STD_MIN) & (log_std <= LOG_STD_MAX)
    d_log_std = (d_u * eps * log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() - d_log_prob) * inside
    return torch.cat([d_u, d_log_std], dim=-1)


@torch.no_grad()
def train_sac_fused(agents: Sequence[SACAgent], replay: Replays, steps: int, cfg: SACConfig, seeds) -> list:
    """One training phase for same-depth CPU ``agents`` at once, with hand-written gradients and the C kernels of
    :mod:`autorl_gym.trainers.fused` (TD3's); the numbers of :func:`train_sac` per member, up to float rounding.

    The step of :func:`sac_update` for every member: the entropy coefficient, the twin critics (their loss's gradient
    through the saved forward), then the actor through both updated critics' input gradients (the smaller Q takes the
    gradient, half each on a tie, as ``torch.min``), the targets last.
    """
    m, first = len(agents), agents[0]
    if any(a.device.type != "cpu" for a in agents):
        raise ValueError("train_sac_fused runs on the CPU only; use trainer='stacked' for other devices")
    scale, bias = first.action_scale, first.action_bias
    obs_dim, act_dim, batch_size = first.actor.in_dim, first.act_dim, cfg.batch_size
    target_entropy = -act_dim if cfg.target_entropy is None else cfg.target_entropy
    actor = FlatStack([a.actor for a in agents])
    critic = FlatStack([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    critic_target = critic.flat.clone()
    critic_target_params = critic.views(critic_target)
    actor_opt = FlatAdam(actor, actor.flat, torch.tensor([a.actor_lr for a in agents]))
    critic_lr = torch.tensor([a.critic_lr for a in agents])
    critic_opt = FlatAdam(critic, critic.flat, torch.cat([critic_lr, critic_lr]))
    actor_grads, critic_grads = actor.views(actor_opt.grad), critic.views(critic_opt.grad)
    log_alpha = torch.stack([a.log_alpha.detach() for a in agents]).clone()
    alpha_opt = BatchedAdam([log_alpha], torch.tensor([a.alpha_lr for a in agents]))
    critic_sum, actor_sum = torch.zeros(m), torch.zeros(m)
    for _, batch, noise in stacked_draws(replay, seeds, steps, batch_size, 2 * act_dim, first.device):
        obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
        next_obs, terminated = batch["next_obs"], batch["terminated"]
        eps_pi, eps_next = noise.chunk(2, dim=-1)

        # The entropy coefficient: d/d log_alpha of -mean(log_alpha (log_prob + target)).
        out, actor_cache = actor.forward(actor.params, obs, save=True)
        squashed_pi, log_prob = squashed_sample(out, eps_pi)
        alpha = log_alpha.exp()[:, None]
        alpha_opt.step([-(log_prob + target_entropy).mean(-1)])

        # The soft double-Q target.
        next_squashed, next_log_prob = squashed_sample(actor.forward(actor.params, next_obs), eps_next)
        next_in = critic_input(next_obs, next_squashed * scale + bias)
        next_q = critic.forward(critic_target_params, torch.cat([next_in, next_in])).squeeze(-1)
        target_q = rewards + cfg.sac_gamma * (1.0 - terminated) * (
            torch.minimum(next_q[:m], next_q[m:]) - alpha * next_log_prob
        )

        # Twin-Q regression: half the sum of the two mean squared errors.
        q_in = critic_input(obs, actions)
        q, cache = critic.forward(critic.params, torch.cat([q_in, q_in]), save=True)
        diff = q.squeeze(-1) - torch.cat([target_q, target_q])
        losses = diff.square().mean(1)
        critic.backward(critic.params, cache, (diff / batch_size).unsqueeze(-1), critic_grads)
        critic_opt.step()
        critic_sum += 0.5 * (losses[:m] + losses[m:])

        # The actor: mean(alpha log_prob - min(Q1, Q2)) through the updated critics (their weights fixed).
        pi_in = critic_input(obs, squashed_pi * scale + bias)
        q_pi, pi_cache = critic.forward(critic.params, torch.cat([pi_in, pi_in]), save=True)
        q1, q2 = q_pi[:m], q_pi[m:]
        share = torch.where(q1 == q2, 0.5, 1.0) * (-1.0 / batch_size)
        d_q = torch.cat([share * (q1 <= q2), share * (q2 <= q1)])
        actor_sum += (alpha * log_prob - torch.minimum(q1, q2).squeeze(-1)).mean(-1)
        d_in = critic.backward(critic.params, pi_cache, d_q, None, input_grad=True)[..., obs_dim:]
        d_squashed = (d_in[:m] + d_in[m:]) * scale
        d_out = _squashed_sample_grad(out, eps_pi, squashed_pi, d_squashed, (alpha / batch_size)[..., None])
        actor.backward(actor.params, actor_cache, d_out, actor_grads)
        actor_opt.step()
        critic_target.lerp_(critic.flat, cfg.sac_tau)

    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    for agent, value in zip(agents, log_alpha):
        agent.log_alpha = value.clone()
        agent.learner = None
    return phase_stats(agents, steps, critic_sum, actor_sum, steps)


class FusedSACTrainer(FusedTrainer):
    """``trainer="fused"``: :func:`train_sac_fused`, the members of one depth in one update with hand-written
    gradients and TD3's C kernels (CPU only; what ``"auto"`` picks there). Laid out as TD3's fused trainer (its
    class): one stack per depth, split by width where padding would waste much, and a member alone at its depth
    trains as a stack of one (faster than the reference's autograd: docs/speed.md, SAC training).
    """

    reference = staticmethod(train_sac)

    def train_chunk(self, agents: Sequence[SACAgent], replay: Replays, steps: int, seeds: Sequence[int]):
        return train_sac_fused(agents, replay, steps, self.cfg, seeds)


class SAC(ActorCritic):
    """SAC members for continuous actions (``algorithm="sac"``; ``"auto"`` keeps TD3, the paper's choice)."""

    name = "sac"
    auto = False
    backends = ("sequential", "stacked", "fused")
    learning_rates = SACAgent.LEARNING_RATES
    actor_outputs = 2  # a mean and a log-std per action dimension

    @classmethod
    def auto_trainer(cls, device, population_size: int, pixels: bool) -> str:
        """``"fused"`` on a CPU where the kernels build (for one agent alone too: docs/speed.md, SAC training); else
        the stacked update from 2 members on, the reference for one agent alone."""
        if check_device(device).type == "cpu" and fused_available():
            return "fused"
        return "stacked" if population_size >= 2 else "sequential"

    @classmethod
    def check_backend(cls, name: str, device) -> str:
        """``"fused"`` needs a CPU and its kernels: TD3's check (one clear error otherwise)."""
        return resolve_trainer(name, device)

    @classmethod
    def default_exploration(cls) -> float:
        return 1.0  # sample the policy

    @classmethod
    def agent_from_state(cls, state: dict[str, Any], device="cpu") -> SACAgent:
        return SACAgent.from_state(state, device)

    @classmethod
    def check_saved_agent(cls, agent: dict[str, Any]) -> None:
        log_alpha = agent.get("log_alpha")
        if isinstance(log_alpha, bool) or not isinstance(log_alpha, (int, float)) or not math.isfinite(log_alpha):
            raise ValueError(f"the SAC agent's log_alpha {log_alpha!r} is not a finite number")
        actor, critic = agent["arch"]["actor"], agent["arch"]["critic_1"]
        if actor["out_dim"] % 2 or critic["in_dim"] - actor["out_dim"] // 2 != actor["in_dim"]:
            raise ValueError("the SAC actor's outputs do not match its critics' action inputs")

    @property
    def exploration(self) -> float:
        return 1.0  # evaluation samples the policy (exploration_noise is TD3's)

    @property
    def batch_size(self) -> int:
        return self.cfg.sac.batch_size

    def new_agent(self, start: dict[str, Any], generator: torch.Generator) -> SACAgent:
        p, s = self.cfg.population, self.cfg.sac
        return SACAgent(
            self.spec.obs_dim,
            self.action_low,
            self.action_high,
            start["hidden_sizes"],
            activation=start["activation"],
            layer_norm=p.layer_norm,
            actor_lr=start["actor_lr"],
            critic_lr=start["critic_lr"],
            alpha_lr=start.get("alpha_lr", s.alpha_lr),
            log_alpha=math.log(s.init_alpha),
            max_layers=p.max_layers,
            max_units=p.max_units,
            generator=generator,
            device=self.cfg.run.device,
        )

    def make_trainer(self) -> Trainer:
        run = self.cfg.run
        if run.trainer == "stacked":
            trainer = StackedSACTrainer(self.cfg.sac)
        elif run.trainer == "fused":
            trainer = FusedSACTrainer(self.cfg.sac)
        else:
            trainer = SequentialSACTrainer(self.cfg.sac, keep_learner=not run.reset_learner)
        return with_precision(trainer, run.device, run.tf32)


ALGORITHM = SAC

__all__ = [
    "SAC",
    "FusedSACTrainer",
    "SACAgent",
    "SACLearner",
    "SequentialSACTrainer",
    "StackedSACTrainer",
    "sac_update",
    "train_sac",
    "train_sac_fused",
]
