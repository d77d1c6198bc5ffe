"""The stacked backend (``trainer="stacked"``): every member's TD3 update in one stacked computation, by autograd.

Members of one depth form one :class:`~autorl_gym.stacking.StackedMLP` (weights
stacked along a member axis, widths zero-padded with masks). Each member keeps
its own learning rates, activations, batches and noise (from the same
per-member seed the reference :func:`~autorl_gym.algorithms.td3.sequential.train_td3`
uses), so it computes the same numbers as the sequential backend, up to float
rounding. After the phase the trained weights are written back into each
member's own modules.

The TD3 losses and the Adam step are pure functions of tensors
(:func:`critic_losses`, :func:`actor_losses`, :func:`adam_update`),
differentiated by autograd. This is the readable stacked implementation and
the one for GPUs; on the CPU the fused backend
(:mod:`autorl_gym.algorithms.td3.fused`) runs the same update with hand-written
gradients and C kernels, several times faster (docs/speed.md, "Training backends").
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import torch

from autorl_gym.algorithms.td3.agent import TD3Agent
from autorl_gym.algorithms.td3.sequential import train_td3
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.stacking import StackedMLP
from autorl_gym.trainers.base import GroupedTrainer
from autorl_gym.trainers.graphs import GraphedSteps
from autorl_gym.trainers.optim import BatchedAdam
from autorl_gym.trainers.phase import Replays, TrainStats, phase_stats, stacked_draws

Forward = Callable[..., torch.Tensor]  # (params, x) -> output, or (params, x, block) for a critic stack


def critic_losses(
    actor_forward: Forward,
    critic_forward: Forward,
    critic_params: list[torch.Tensor],
    critic_target: list[torch.Tensor],
    actor_target: list[torch.Tensor],
    batch: dict[str, torch.Tensor],
    noise: torch.Tensor,
    bounds: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    noise_and_gamma: tuple[float, float, float],
) -> torch.Tensor:
    """Per-critic TD3 regression losses ``(2M,)`` (critics 1, then critics 2) for ``M`` members.

    The same computation as :func:`~autorl_gym.algorithms.td3.td3_update`'s critic
    step: clipped double-Q targets with target-policy smoothing. ``noise`` is the
    members' raw ``N(0, 1)`` draws ``(M, B, act)``; ``bounds`` = (scale, bias, low, high);
    ``noise_and_gamma`` = (policy_noise, noise_clip, gamma) of the :class:`TD3Config`.
    """
    scale, bias, low, high = bounds
    policy_noise, noise_clip, gamma = noise_and_gamma
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    next_obs, terminated = batch["next_obs"], batch["terminated"]
    m = obs.shape[0]
    with torch.no_grad():
        noise = (noise * policy_noise).clamp(-noise_clip, noise_clip) * scale
        next_actions = actor_forward(actor_target, next_obs) * scale + bias
        next_actions = (next_actions + noise).clamp(low, high)
        next_in = torch.cat([next_obs, next_actions], dim=-1)
        next_q = critic_forward(critic_target, torch.cat([next_in, next_in])).squeeze(-1)
        target_q = rewards + gamma * (1.0 - terminated) * torch.min(next_q[:m], next_q[m:])
    q_in = torch.cat([obs, actions], dim=-1)
    q = critic_forward(critic_params, torch.cat([q_in, q_in])).squeeze(-1)
    return ((q - torch.cat([target_q, target_q])) ** 2).mean(dim=1)


def actor_losses(
    actor_forward: Forward,
    critic_forward: Forward,
    actor_params: list[torch.Tensor],
    critic_params: list[torch.Tensor],
    obs: torch.Tensor,
    scale: torch.Tensor,
    bias: torch.Tensor,
    preactivation_penalty: float = 0.0,
) -> torch.Tensor:
    """Per-member deterministic policy-gradient losses ``(M,)`` through critic 1 (block 0), its weights held fixed,
    plus ``preactivation_penalty`` x the mean squared pre-tanh output (as
    :func:`~autorl_gym.algorithms.td3.td3_update`)."""
    critic_1 = [p.detach() for p in critic_params]
    pre = actor_forward(actor_params, obs, pre_output=True)
    pi = torch.tanh(pre) * scale + bias
    losses = -critic_forward(critic_1, torch.cat([obs, pi], dim=-1), 0).mean(dim=(1, 2))
    if preactivation_penalty > 0:
        losses = losses + preactivation_penalty * pre.square().mean(dim=(1, 2))
    return losses


def clamp_grads(grads: Sequence[torch.Tensor], clip: float) -> list[torch.Tensor]:
    """Each element clamped to ``+-clip`` (``clip`` 0: unchanged), as ``nn.utils.clip_grad_value_``; NaN stays NaN."""
    grads = list(grads)
    if clip > 0:
        torch._foreach_clamp_min_(grads, -clip)
        torch._foreach_clamp_max_(grads, clip)
    return grads


def train_td3_stacked(
    agents: Sequence[TD3Agent],
    replay: Replays,
    steps: int,
    cfg: TD3Config,
    seeds: Sequence[int],
    cuda_graphs: bool = False,
) -> list[TrainStats]:
    """One training phase for same-depth ``agents`` at once; same numbers as ``train_td3`` per member.

    On a CUDA device, ``cuda_graphs`` replays each update as a captured graph (:mod:`~autorl_gym.trainers.graphs`;
    the same numbers, eager where it cannot run).
    """
    m = len(agents)
    device = agents[0].device
    first = agents[0]
    bounds = (first.action_scale, first.action_bias, first.action_low, first.action_high)
    scale, bias = bounds[0], bounds[1]
    actor = StackedMLP([a.actor for a in agents], device)
    critic = StackedMLP(
        [a.critic_1 for a in agents] + [a.critic_2 for a in agents], device, blocks=[(0, m), (m, 2 * m)]
    )
    actor_target = [p.detach().clone() for p in actor.params]
    critic_target = [p.detach().clone() for p in critic.params]
    actor_lr = torch.tensor([a.actor_lr for a in agents], device=device)
    critic_lr = torch.tensor([a.critic_lr for a in agents], device=device)
    critic_loss_fn = functools.partial(critic_losses, actor.forward, critic.forward)
    actor_loss_fn = functools.partial(actor_losses, actor.forward, critic.forward)
    action_dim = scale.numel()
    noise_and_gamma = (cfg.policy_noise, cfg.noise_clip, cfg.gamma)
    critic_sum = torch.zeros(m, device=device)
    actor_sum = torch.zeros(m, device=device)

    def update(batch: dict[str, torch.Tensor], noise: torch.Tensor, actor_step: bool) -> None:
        """One TD3 update of every member, in place (graph-safe: no per-step Python values)."""
        losses = critic_loss_fn(critic.params, critic_target, actor_target, batch, noise, bounds, noise_and_gamma)
        critic_opt.step(clamp_grads(torch.autograd.grad(losses.sum(), critic.params), cfg.grad_clip))
        critic_sum.add_((losses[:m] + losses[m:]).detach())
        if not actor_step:
            return
        losses = actor_loss_fn(actor.params, critic.params, batch["obs"], scale, bias, cfg.preactivation_penalty)
        actor_opt.step(clamp_grads(torch.autograd.grad(losses.sum(), actor.params), cfg.grad_clip))
        actor_sum.add_(losses.detach())
        with torch.no_grad():
            torch._foreach_lerp_(actor_target, [p.detach() for p in actor.params], cfg.tau)
            torch._foreach_lerp_(critic_target, [p.detach() for p in critic.params], cfg.tau)

    run_update = GraphedSteps(update, device, cuda_graphs)  # `update` binds the optimisers below when called
    graphed = run_update.enabled
    actor_opt = BatchedAdam(actor.params, actor.permute(actor_lr), device_step=graphed)
    critic_opt = BatchedAdam(critic.params, critic.permute(torch.cat([critic_lr, critic_lr])), device_step=graphed)
    actor_updates = 0
    for step, batch, noise in stacked_draws(replay, seeds, steps, cfg.batch_size, action_dim, device):
        actor_step = (step + 1) % cfg.policy_delay == 0
        run_update(batch, noise, actor_step)
        actor_updates += actor_step

    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    return phase_stats(agents, steps, critic_sum, actor_sum, actor_updates)


class StackedTrainer(GroupedTrainer):
    """``trainer="stacked"``: members of one depth in one stacked update, differentiated by autograd (the GPU path).

    ``"auto"`` chunk cap: ``2**19`` floats on the CPU (``benchmarks/speed/trainer_speed.py --chunks``,
    docs/speed.md); none on a GPU. ``"auto"`` max width: 256 on the CPU, where wider members are compute-bound and
    train alone.

    :param cuda_graphs: on a CUDA device, replay each update as a captured CUDA graph (same numbers; eager, with
        one log line, where it cannot run).
    """

    reference = staticmethod(train_td3)
    name = "stacked"
    AUTO_CHUNK_FLOATS = 2**19
    AUTO_MAX_WIDTH = 256

    def __init__(
        self,
        cfg: TD3Config,
        chunk_floats: int | None | str = "auto",
        max_width: int | None | str = "auto",
        cuda_graphs: bool = True,
        max_padding: float | None | str = "auto",
    ) -> None:
        super().__init__(cfg, chunk_floats, max_width, max_padding)
        self.cuda_graphs = cuda_graphs

    def train_chunk(
        self, agents: Sequence[TD3Agent], replay: Replays, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]:
        return train_td3_stacked(agents, replay, steps, self.cfg, seeds, self.cuda_graphs)
