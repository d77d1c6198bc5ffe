"""SAC's three trainer backends: the reference (:func:`train_sac`, one member after another), the stacked update
(autograd over members of one depth) and the fused one (hand-written gradients on TD3's C kernels)."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch

from autorl_gym.algorithms.learner import phase_learner
from autorl_gym.algorithms.sac.agent import LOG_STD_MAX, LOG_STD_MIN, SQUASH_EPS, SACAgent, sac_update, squashed_sample
from autorl_gym.algorithms.sac.settings import SACConfig
from autorl_gym.algorithms.td3 import FlatAdam, FlatStack, FusedTrainer, critic_input
from autorl_gym.replay import ReplayMemory
from autorl_gym.stacking import StackedMLP
from autorl_gym.trainers.base import GroupedTrainer, SequentialTrainer
from autorl_gym.trainers.optim import BatchedAdam
from autorl_gym.trainers.phase import (
    Replays,
    TrainStats,
    batch_to_torch,
    phase_draws,
    phase_stats,
    stacked_draws,
)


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


class SequentialSACTrainer(SequentialTrainer):
    """SAC's reference backend (``trainer="sequential"``): :func:`train_sac` for each member in turn."""

    phase = staticmethod(train_sac)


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
    :mod:`autorl_gym.algorithms.td3.fused` (TD3's); the numbers of :func:`train_sac` per member, up to float rounding.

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
