"""Batched population training: every member's TD3 update in one stacked computation.

Small networks are dispatch-bound: twenty [128]-unit MLPs cost twenty times
the kernel launches of one. Here the members' weights are stacked along a
leading member axis (``torch.bmm``), members of the same depth form one
group, and each layer is zero-padded to the group's widest member. Masks keep
padding inert: a padded unit's pre-activation is exactly zero, LayerNorm
statistics are taken over real units only, and a padded weight receives a
zero gradient, so Adam leaves it at exactly zero.

Each member keeps its own learning rates, activations, batches and noise
(from the same per-member seed the reference :func:`~autorl_gym.algorithms.td3.train_td3`
uses), so the batched backend computes the same numbers as the sequential one,
up to float rounding. After the phase the trained weights are written back
into each member's own modules.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
import torch

from autorl_gym.algorithms.td3 import TD3Agent, TrainStats, train_td3
from autorl_gym.config import TD3Config
from autorl_gym.networks import ACTIVATION_FNS, EvolvableMLP
from autorl_gym.replay import SharedReplay

LN_EPS = 1e-5  # nn.LayerNorm's default
ACTIVATION_ORDER = {name: i for i, name in enumerate(ACTIVATION_FNS)}


class StackedMLP:
    """``M`` same-depth :class:`EvolvableMLP` s as stacked, padded tensors.

    ``params`` is a flat list of leaf tensors, per hidden layer
    ``[W (M, out, in), b (M, out)]`` (+ ``[gain, shift] (M, out)`` with
    LayerNorm), then ``[W_out, b_out]``. :meth:`forward` accepts any list
    of that layout (targets, detached copies).

    Inside the stack the members are sorted by activation, so each
    activation runs once on a contiguous slice instead of masking three
    full passes; ``order[i]`` is the position in ``nets`` of stack member
    ``i``. ``blocks`` (``(start, stop)`` ranges of ``nets``) stay contiguous,
    so :meth:`forward` can run one block alone (e.g. critic 1 of a twin stack).
    Inputs and outputs of :meth:`forward` are in the caller's (``nets``) order.
    """

    def __init__(
        self, nets: Sequence[EvolvableMLP], device: torch.device, blocks: Sequence[tuple[int, int]] | None = None
    ) -> None:
        first = nets[0]
        self.depth = len(first.hidden)
        if any(len(net.hidden) != self.depth for net in nets):
            raise ValueError("StackedMLP needs networks of one depth")
        m = len(nets)
        self.blocks = list(blocks) if blocks is not None else [(0, m)]
        order = []
        for lo, hi in self.blocks:
            order += sorted(range(lo, hi), key=lambda i: ACTIVATION_ORDER[nets[i].activation])
        self.order = order
        nets = [nets[i] for i in order]  # from here on, stack order
        self.layer_norm = first.layer_norm
        self.output_tanh = first.output_activation == "tanh"
        self.widths = [max(net.hidden[l].out_features for net in nets) for l in range(self.depth)]
        dims_in = [first.in_dim, *self.widths]
        dims_out = [*self.widths, first.out_dim]
        self.params: list[torch.Tensor] = []
        self.masks: list[torch.Tensor] = []
        self.counts: list[torch.Tensor] = []
        self.padded: list[bool] = []
        with torch.no_grad():
            for l in range(self.depth + 1):
                weight = torch.zeros(m, dims_out[l], dims_in[l], device=device)
                bias = torch.zeros(m, dims_out[l], device=device)
                for i, net in enumerate(nets):
                    layer = net.hidden[l] if l < self.depth else net.out
                    weight[i, : layer.out_features, : layer.in_features] = layer.weight
                    bias[i, : layer.out_features] = layer.bias
                self.params += [weight, bias]
                if l == self.depth:
                    break
                sizes = torch.tensor([net.hidden[l].out_features for net in nets], device=device)
                mask = (torch.arange(dims_out[l], device=device)[None, :] < sizes[:, None]).float()
                self.masks.append(mask[:, None, :])
                self.counts.append(sizes.float()[:, None, None])
                self.padded.append(bool((sizes < dims_out[l]).any()))
                if self.layer_norm:
                    gain = torch.zeros(m, dims_out[l], device=device)
                    shift = torch.zeros(m, dims_out[l], device=device)
                    for i, net in enumerate(nets):
                        size = net.hidden[l].out_features
                        gain[i, :size] = net.norms[l].weight
                        shift[i, :size] = net.norms[l].bias
                    self.params += [gain, shift]
        for p in self.params:
            p.requires_grad_(True)
        # Per block (and for the whole stack): the permutation into stack order, its inverse,
        # and the activation segments [(start, stop, name)] relative to the block's start.
        self._views = {}
        for lo, hi in [(0, m), *self.blocks]:
            local = [order[i] - lo for i in range(lo, hi)]
            segments: list[tuple[int, int, str]] = []
            for i in range(lo, hi):
                name = nets[i].activation
                if segments and segments[-1][2] == name:
                    segments[-1] = (segments[-1][0], i - lo + 1, name)
                else:
                    segments.append((i - lo, i - lo + 1, name))
            identity = local == list(range(hi - lo))
            perm = torch.tensor(local, device=device)
            self._views[(lo, hi)] = (identity, perm, torch.argsort(perm), segments)

    def permute(self, values: torch.Tensor) -> torch.Tensor:
        """Per-member values (first axis in ``nets`` order) in stack order, e.g. learning rates."""
        return values[torch.tensor(self.order, device=values.device)]

    def forward(self, params: Sequence[torch.Tensor], x: torch.Tensor, block: int | None = None) -> torch.Tensor:
        """``x``: ``(M', B, in)`` for all members, or for block ``block`` only -> ``(M', B, out)``."""
        lo, hi = (0, len(self.order)) if block is None else self.blocks[block]
        identity, perm, inverse, segments = self._views[(lo, hi)]
        members = slice(lo, hi)
        if not identity:
            x = x.index_select(0, perm)
        i = 0
        for l in range(self.depth):
            weight, bias = params[i][members], params[i + 1][members]
            i += 2
            h = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
            if self.layer_norm:
                h = self._layer_norm(h, l, params[i][members], params[i + 1][members], members)
                i += 2
            x = self._activate(h, segments)
        weight, bias = params[i][members], params[i + 1][members]
        y = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
        if self.output_tanh:
            y = torch.tanh(y)
        return y if identity else y.index_select(0, inverse)

    def _layer_norm(self, h, l, gain, shift, members) -> torch.Tensor:
        if not self.padded[l]:
            h = torch.nn.functional.layer_norm(h, h.shape[-1:], eps=LN_EPS)
            return torch.addcmul(shift.unsqueeze(1), h, gain.unsqueeze(1))
        # Statistics over the real units only. A padded unit's pre-activation is
        # exactly 0 (the mask only cuts its gradient path into the statistics),
        # so it adds 0 to the sum and mean^2 to the centred sum of squares,
        # which is subtracted again. Its gain and shift are 0, so its output is
        # 0 without another mask pass.
        count = self.counts[l][members]
        pad = h.shape[-1] - count
        h = h * self.masks[l][members]
        mean = h.sum(-1, keepdim=True) / count
        centered = h - mean
        var = ((centered * centered).sum(-1, keepdim=True) - pad * mean * mean) / count
        normed = centered * torch.rsqrt(var + LN_EPS)
        return torch.addcmul(shift.unsqueeze(1), normed, gain.unsqueeze(1))

    @staticmethod
    def _activate(h: torch.Tensor, segments: list[tuple[int, int, str]]) -> torch.Tensor:
        if len(segments) == 1:
            return ACTIVATION_FNS[segments[0][2]](h)
        # split/cat rather than slicing: their backward passes are cat/split, no zero-filled buffers.
        parts = torch.split(h, [hi - lo for lo, hi, _ in segments])
        return torch.cat([ACTIVATION_FNS[name](part) for part, (_, _, name) in zip(parts, segments)])

    @torch.no_grad()
    def write_back(self, nets: Sequence[EvolvableMLP]) -> None:
        """Copy each member's (unpadded) trained weights into its own module (``nets`` in the caller's order)."""
        for i, position in enumerate(self.order):
            net = nets[position]
            k = 0
            for l in range(self.depth + 1):
                layer = net.hidden[l] if l < self.depth else net.out
                layer.weight.copy_(self.params[k][i, : layer.out_features, : layer.in_features])
                layer.bias.copy_(self.params[k + 1][i, : layer.out_features])
                k += 2
                if l < self.depth and self.layer_norm:
                    size = layer.out_features
                    net.norms[l].weight.copy_(self.params[k][i, :size])
                    net.norms[l].bias.copy_(self.params[k + 1][i, :size])
                    k += 2


class BatchedAdam:
    """Adam (as ``torch.optim.Adam``, default betas/eps) over stacked tensors with a learning rate per member."""

    def __init__(self, params: Sequence[torch.Tensor], lr: torch.Tensor, betas=(0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = list(params)
        self.lr = lr
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.step_count = 0
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    @torch.no_grad()
    def step(self, grads: Sequence[torch.Tensor]) -> None:
        """``p -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)``, for all tensors in a few foreach calls."""
        self.step_count += 1
        bias_correction1 = 1 - self.beta1**self.step_count
        bias_correction2_sqrt = math.sqrt(1 - self.beta2**self.step_count)
        grads = list(grads)
        torch._foreach_lerp_(self.exp_avg, grads, 1 - self.beta1)
        torch._foreach_mul_(self.exp_avg_sq, self.beta2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, value=1 - self.beta2)
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, bias_correction2_sqrt)
        torch._foreach_add_(denom, self.eps)
        update = torch._foreach_div(self.exp_avg, denom)
        step_size = self.lr / bias_correction1
        torch._foreach_mul_(update, [step_size.reshape(-1, *([1] * (p.dim() - 1))) for p in self.params])
        torch._foreach_sub_(self.params, update)


def train_td3_batched(
    agents: Sequence[TD3Agent], replay: SharedReplay, steps: int, cfg: TD3Config, seeds: Sequence[int]
) -> list[TrainStats]:
    """One training phase for same-depth ``agents`` at once; same numbers as ``train_td3`` per member."""
    m = len(agents)
    device = agents[0].device
    first = agents[0]
    scale, bias, low, high = first.action_scale, first.action_bias, first.action_low, first.action_high
    actor = StackedMLP([a.actor for a in agents], device)
    critic = StackedMLP([a.critic_1 for a in agents] + [a.critic_2 for a in agents], device, blocks=[(0, m), (m, 2 * m)])
    actor_target = [p.detach().clone() for p in actor.params]
    critic_target = [p.detach().clone() for p in critic.params]
    actor_lr = torch.tensor([a.actor_lr for a in agents], device=device)
    critic_lr = torch.tensor([a.critic_lr for a in agents], device=device)
    actor_opt = BatchedAdam(actor.params, actor.permute(actor_lr))
    critic_opt = BatchedAdam(critic.params, critic.permute(torch.cat([critic_lr, critic_lr])))
    rngs = [np.random.default_rng(s) for s in seeds]
    generators = [torch.Generator(device=device).manual_seed(int(s)) for s in seeds]
    action_dim = scale.numel()
    critic_sum = torch.zeros(m, device=device)
    actor_sum = torch.zeros(m, device=device)
    actor_updates = 0
    for step in range(steps):
        idx = np.stack([replay.sample_indices(cfg.batch_size, rng) for rng in rngs])
        batch = {k: torch.from_numpy(v).to(device) for k, v in replay.gather(idx).items()}
        obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
        next_obs, terminated = batch["next_obs"], batch["terminated"]
        noise = torch.stack([torch.randn((cfg.batch_size, action_dim), generator=g, device=device) for g in generators])

        with torch.no_grad():
            noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip) * scale
            next_actions = actor.forward(actor_target, next_obs) * scale + bias
            next_actions = (next_actions + noise).clamp(low, high)
            next_in = torch.cat([next_obs, next_actions], dim=-1)
            next_q = critic.forward(critic_target, torch.cat([next_in, next_in])).squeeze(-1)
            target_q = rewards + cfg.gamma * (1.0 - terminated) * torch.min(next_q[:m], next_q[m:])

        q_in = torch.cat([obs, actions], dim=-1)
        q = critic.forward(critic.params, torch.cat([q_in, q_in])).squeeze(-1)
        critic_losses = ((q - torch.cat([target_q, target_q])) ** 2).mean(dim=1)
        critic_opt.step(torch.autograd.grad(critic_losses.sum(), critic.params))
        critic_sum += (critic_losses[:m] + critic_losses[m:]).detach()

        if (step + 1) % cfg.policy_delay == 0:
            critic_1 = [p.detach() for p in critic.params]
            pi = actor.forward(actor.params, obs) * scale + bias
            actor_losses = -critic.forward(critic_1, torch.cat([obs, pi], dim=-1), block=0).mean(dim=(1, 2))
            actor_opt.step(torch.autograd.grad(actor_losses.sum(), actor.params))
            actor_sum += actor_losses.detach()
            actor_updates += 1
            with torch.no_grad():
                torch._foreach_lerp_(actor_target, [p.detach() for p in actor.params], cfg.tau)
                torch._foreach_lerp_(critic_target, [p.detach() for p in critic.params], cfg.tau)

    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    critic_mean = (critic_sum / max(steps, 1)).cpu().numpy()
    actor_mean = (actor_sum / max(actor_updates, 1)).cpu().numpy()
    stats = []
    for i, agent in enumerate(agents):
        finite = bool(np.isfinite(critic_mean[i]) and np.isfinite(actor_mean[i]))
        stats.append(
            TrainStats(
                steps=steps,
                critic_loss=float(critic_mean[i]),
                actor_loss=float(actor_mean[i]),
                diverged=not (finite and agent.parameters_finite()),
            )
        )
    return stats


class BatchedTrainer:
    """Trains members of equal depth together, in chunks whose activations fit in the CPU cache.

    :param cfg: TD3 settings.
    :param chunk_floats: cap on ``2 x members x batch x widest layer`` (the twin-critic stack's
        activation size) per chunk. Element-wise kernels slow down several-fold once their tensors
        leave the cache, so more, smaller stacks beat one huge stack; ``None``: no cap.
    :param max_width: on the CPU, members with a hidden layer wider than this train alone
        (compute-bound, so stacking does not pay there); ``None``: always stack.
    """

    def __init__(self, cfg: TD3Config, chunk_floats: int | None = 2**19, max_width: int | None = 256) -> None:
        self.cfg = cfg
        self.chunk_floats = chunk_floats
        self.max_width = max_width

    def chunks(self, agents: Sequence[TD3Agent]) -> list[list[int]]:
        """Member indices trained together: same depth, at most ``chunk_floats`` of critic activations.

        Members wider than ``max_width`` train alone (with the reference
        update): their matmuls are large enough that stacking no longer pays
        on a CPU (see benchmarks/README.md).
        """
        groups: dict[int, list[int]] = defaultdict(list)
        chunks = []
        for i, agent in enumerate(agents):
            wide = self.max_width is not None and max(agent.hidden_sizes) > self.max_width
            if wide and agent.device.type == "cpu":
                chunks.append([i])
            else:
                groups[len(agent.hidden_sizes)].append(i)
        for members in groups.values():
            if self.chunk_floats is None:
                chunks.append(members)
                continue
            width = max(max(agents[i].hidden_sizes) for i in members)
            size = max(1, self.chunk_floats // (2 * self.cfg.batch_size * width))
            n_chunks = math.ceil(len(members) / size)
            per = math.ceil(len(members) / n_chunks)  # balanced chunks
            chunks += [members[k : k + per] for k in range(0, len(members), per)]
        return chunks

    def train(
        self, agents: Sequence[TD3Agent], replay: SharedReplay, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]:
        stats: list[TrainStats | None] = [None] * len(agents)
        for members in self.chunks(agents):
            if len(members) == 1:  # nothing to stack: the reference update is the fastest
                stats[members[0]] = train_td3(agents[members[0]], replay, steps, self.cfg, seeds[members[0]])
                continue
            chunk_stats = train_td3_batched([agents[i] for i in members], replay, steps, self.cfg, [seeds[i] for i in members])
            for i, s in zip(members, chunk_stats):
                stats[i] = s
        return stats  # type: ignore[return-value]
