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

The TD3 losses and the Adam step are pure functions of tensors
(:func:`critic_losses`, :func:`actor_losses`, :func:`adam_update`), differentiated
by autograd. This is the readable stacked implementation and the one for GPUs;
on the CPU, :class:`BatchedTrainer` runs the same update through
:mod:`autorl_gym.fused` (hand-written gradients, C kernels) when it can, which is
several times faster (benchmarks/README.md).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import math
import os
import shutil
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence

import torch

from autorl_gym.algorithms.td3 import TD3Agent, TrainStats, phase_stats, stacked_draws, train_td3
from autorl_gym.config import TD3Config
from autorl_gym.networks import ACTIVATION_FNS, ACTIVATION_IDS, EvolvableMLP
from autorl_gym.replay import SharedReplay

logger = logging.getLogger(__name__)

LN_EPS = 1e-5  # nn.LayerNorm's default


def stacked_forward(
    params: Sequence[torch.Tensor],
    x: torch.Tensor,
    masks: Sequence[torch.Tensor],
    counts: Sequence[torch.Tensor],
    activate: Callable[[torch.Tensor], torch.Tensor],
    layer_norm: bool,
    output_tanh: bool,
    padded: Sequence[bool],
) -> torch.Tensor:
    """The forward pass of a stack of MLPs, as a pure function of its tensors.

    ``params``: per hidden layer ``W (M, out, in), b (M, out)`` (+ ``gain, shift (M, out)``
    with LayerNorm), then the output layer's ``W, b``; ``x``: ``(M, B, in)``;
    ``masks[l]`` ``(M, 1, out)`` / ``counts[l]`` ``(M, 1, 1)``: each member's real units
    of hidden layer ``l``; ``activate``: the hidden activation, applied to ``(M, B, out)``;
    ``padded[l]``: whether any member of layer ``l`` is padded (else plain LayerNorm).
    """
    i = 0
    for l in range(len(masks)):
        h = _linear(params[i], params[i + 1], x)
        i += 2
        if layer_norm:
            h = _layer_norm(h, masks[l], counts[l], params[i], params[i + 1], padded[l])
            i += 2
        x = activate(h)
    y = _linear(params[i], params[i + 1], x)
    return torch.tanh(y) if output_tanh else y


def _linear(weight: torch.Tensor, bias: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.bmm(x, weight.transpose(1, 2)) + bias.unsqueeze(1)


def _layer_norm(h, mask, count, gain, shift, padded: bool) -> torch.Tensor:
    if not padded:
        h = torch.nn.functional.layer_norm(h, h.shape[-1:], eps=LN_EPS)
        return torch.addcmul(shift.unsqueeze(1), h, gain.unsqueeze(1))
    # Statistics over the real units only, in two passes (mean, then the squared deviations of the
    # real units), so the variance is never the difference of two large numbers. A padded unit's
    # pre-activation is exactly 0 and masked out of both sums; its normalised value is 0, and its
    # gain and shift are 0 too.
    mean = (h * mask).sum(-1, keepdim=True) / count
    centered = (h - mean) * mask
    var = (centered * centered).sum(-1, keepdim=True) / count
    normed = centered * torch.rsqrt(var + LN_EPS)
    return torch.addcmul(shift.unsqueeze(1), normed, gain.unsqueeze(1))


def segments_forward(
    params: Sequence[torch.Tensor],
    x: torch.Tensor,
    masks: Sequence[torch.Tensor],
    counts: Sequence[torch.Tensor],
    segments: Sequence[tuple[int, str]],
    layer_norm: bool,
    output_tanh: bool,
    padded: Sequence[bool],
) -> torch.Tensor:
    """:func:`stacked_forward` of a stack sorted by activation: ``segments`` = ``[(size, activation name)]`` in order.

    Each segment runs the whole network on its own slice, so every hidden layer
    applies one activation to a contiguous tensor (no per-layer split and
    concatenation of activations); only the outputs are concatenated.
    """
    if len(segments) == 1:
        activate = ACTIVATION_FNS[segments[0][1]]
        return stacked_forward(params, x, masks, counts, activate, layer_norm, output_tanh, padded)
    sizes = [size for size, _ in segments]
    # split rather than slicing: the backward of split is one cat, no zero-filled gradient buffers.
    parts = [torch.split(t, sizes) for t in [*params, x, *masks, *counts]]
    n, depth = len(params), len(masks)
    outputs = []
    for k, (_, name) in enumerate(segments):
        seg = [part[k] for part in parts]
        outputs.append(
            stacked_forward(
                seg[:n],
                seg[n],
                seg[n + 1 : n + 1 + depth],
                seg[n + 1 + depth :],
                ACTIVATION_FNS[name],
                layer_norm,
                output_tanh,
                padded,
            )
        )
    return torch.cat(outputs)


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
        self,
        nets: Sequence[EvolvableMLP],
        device: torch.device,
        blocks: Sequence[tuple[int, int]] | None = None,
    ) -> None:
        first = nets[0]
        self.depth = len(first.hidden)
        if any(len(net.hidden) != self.depth for net in nets):
            raise ValueError("StackedMLP needs networks of one depth")
        m = len(nets)
        self.blocks = list(blocks) if blocks is not None else [(0, m)]
        order = []
        for lo, hi in self.blocks:
            order += sorted(range(lo, hi), key=lambda i: ACTIVATION_IDS[nets[i].activation])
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
        y = segments_forward(
            [p[members] for p in params],
            x,
            [mask[members] for mask in self.masks],
            [count[members] for count in self.counts],
            [(stop - start, name) for start, stop, name in segments],
            self.layer_norm,
            self.output_tanh,
            self.padded,
        )
        return y if identity else y.index_select(0, inverse)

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


def adam_update(
    params: list[torch.Tensor],
    grads: list[torch.Tensor],
    exp_avg: list[torch.Tensor],
    exp_avg_sq: list[torch.Tensor],
    step_sizes: list[torch.Tensor],
    bias_correction2_sqrt: torch.Tensor,
    beta1: float,
    beta2: float,
    eps: float,
) -> None:
    """In place: ``p -= step_size * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)``, as ``torch.optim.Adam``.

    ``step_sizes[k]`` is ``lr / (1 - beta1^t)`` per member, shaped to broadcast
    over ``params[k]``; the bias correction is a tensor.
    """
    torch._foreach_lerp_(exp_avg, grads, 1 - beta1)
    torch._foreach_mul_(exp_avg_sq, beta2)
    torch._foreach_addcmul_(exp_avg_sq, grads, grads, value=1 - beta2)
    denom = torch._foreach_sqrt(exp_avg_sq)
    torch._foreach_div_(denom, bias_correction2_sqrt)
    torch._foreach_add_(denom, eps)
    update = torch._foreach_div(exp_avg, denom)
    torch._foreach_mul_(update, step_sizes)
    torch._foreach_sub_(params, update)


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
        """One Adam step for every member, in a few foreach calls."""
        self.step_count += 1
        bias_correction1 = 1 - self.beta1**self.step_count
        bias_correction2_sqrt = torch.tensor(math.sqrt(1 - self.beta2**self.step_count), device=self.lr.device)
        step_size = self.lr / bias_correction1
        step_sizes = [step_size.reshape(-1, *([1] * (p.dim() - 1))) for p in self.params]
        adam_update(
            self.params,
            list(grads),
            self.exp_avg,
            self.exp_avg_sq,
            step_sizes,
            bias_correction2_sqrt,
            self.beta1,
            self.beta2,
            self.eps,
        )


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
) -> torch.Tensor:
    """Per-member deterministic policy-gradient losses ``(M,)`` through critic 1 (block 0), its weights held fixed."""
    critic_1 = [p.detach() for p in critic_params]
    pi = actor_forward(actor_params, obs) * scale + bias
    return -critic_forward(critic_1, torch.cat([obs, pi], dim=-1), 0).mean(dim=(1, 2))


def clamp_grads(grads: Sequence[torch.Tensor], clip: float) -> list[torch.Tensor]:
    """Each element clamped to ``+-clip`` (``clip`` 0: unchanged), as ``nn.utils.clip_grad_value_``; NaN stays NaN."""
    grads = list(grads)
    if clip > 0:
        torch._foreach_clamp_min_(grads, -clip)
        torch._foreach_clamp_max_(grads, clip)
    return grads


def train_td3_batched(
    agents: Sequence[TD3Agent],
    replay: SharedReplay,
    steps: int,
    cfg: TD3Config,
    seeds: Sequence[int],
) -> list[TrainStats]:
    """One training phase for same-depth ``agents`` at once; same numbers as ``train_td3`` per member."""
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
    actor_opt = BatchedAdam(actor.params, actor.permute(actor_lr))
    critic_opt = BatchedAdam(critic.params, critic.permute(torch.cat([critic_lr, critic_lr])))
    action_dim = scale.numel()
    noise_and_gamma = (cfg.policy_noise, cfg.noise_clip, cfg.gamma)
    critic_sum = torch.zeros(m, device=device)
    actor_sum = torch.zeros(m, device=device)
    actor_updates = 0
    for step, batch, noise in stacked_draws(replay, seeds, steps, cfg.batch_size, action_dim, device):
        losses = critic_loss_fn(critic.params, critic_target, actor_target, batch, noise, bounds, noise_and_gamma)
        critic_opt.step(clamp_grads(torch.autograd.grad(losses.sum(), critic.params), cfg.grad_clip))
        critic_sum += (losses[:m] + losses[m:]).detach()

        if (step + 1) % cfg.policy_delay == 0:
            losses = actor_loss_fn(actor.params, critic.params, batch["obs"], scale, bias)
            actor_opt.step(clamp_grads(torch.autograd.grad(losses.sum(), actor.params), cfg.grad_clip))
            actor_sum += losses.detach()
            actor_updates += 1
            with torch.no_grad():
                torch._foreach_lerp_(actor_target, [p.detach() for p in actor.params], cfg.tau)
                torch._foreach_lerp_(critic_target, [p.detach() for p in critic.params], cfg.tau)

    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    return phase_stats(agents, steps, critic_sum, actor_sum, actor_updates)


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed blocks of up to 32 MB in the heap instead of returning them.

    The batched update allocates many tensors of 0.1-10 MB per step. By default
    glibc serves each from fresh pages (``mmap``) and gives them back on free, so
    every step pays hundreds of thousands of page faults: measured, 830k minor
    faults and 1.7 s of kernel time in a 3,000 member-update phase, about a
    quarter of its time (benchmarks/README.md). Process-wide and only on glibc
    Linux; set ``AUTORL_GYM_MALLOPT=0`` to leave the allocator alone. Returns
    whether the settings were applied.
    """
    if os.environ.get("AUTORL_GYM_MALLOPT", "1") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    # Both, or neither: setting one turns off glibc's adaptive threshold.
    ok = (
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024) == 1 and libc.mallopt(m_trim_threshold, 512 * 1024 * 1024) == 1
    )
    logger.debug("mallopt(M_MMAP_THRESHOLD=32 MB, M_TRIM_THRESHOLD=512 MB): %s", ok)
    return ok


def find_cxx_compiler() -> str | None:
    """The C++ compiler for the fused kernels (``$CXX``, g++, c++, clang++), or None."""
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@functools.cache
def _fused_kernels_available() -> bool:
    """Whether :mod:`autorl_gym.fused` 's kernels build here (logged once when they do not)."""
    from autorl_gym.fused import load_kernels

    try:
        load_kernels()
    except RuntimeError as error:
        logger.warning("fused CPU kernels unavailable, using the slower autograd update: %s", error)
        return False
    return True


def _limit(name: str, value, auto: int | None) -> int | None:
    """A positive int or None; ``"auto"`` means ``auto``. Anything else: one ValueError naming ``name``."""
    if value == "auto":
        return auto
    if value is not None and not (isinstance(value, int) and value > 0):
        raise ValueError(f"invalid {name}={value!r}: must be a positive int, None or 'auto'")
    return value


class BatchedTrainer:
    """Trains members of equal depth together: in chunks of a capped size, or one stack per depth.

    :param cfg: TD3 settings.
    :param fused: on the CPU, run the update with hand-written gradients and C kernels
        (:mod:`autorl_gym.fused`; needs a C++ compiler, builds in about a second); ``None``
        (default): whenever a C++ compiler is found, else the stacked autograd update of this module.
    :param chunk_floats: cap on ``2 x members x batch x widest layer`` (the twin-critic stack's
        activation size) per chunk; ``None``: one stack per depth; ``"auto"`` (default):
        ``EAGER_CHUNK_FLOATS`` for the autograd update (measured at N=20, [128] mixed widths,
        interleaved, median of 5 rounds: 599 member-updates/s with the cap vs 520 without;
        ``trainer_speed.py --chunks``, benchmarks/README.md), one stack per depth fused.
    :param max_width: on the CPU, members with a hidden layer wider than this train alone
        (compute-bound, so stacking does not pay there); ``None``: always stack; ``"auto"``
        (default): 256 for the autograd update, ``None`` fused (measured at N=20, [400,300], one
        thread, interleaved: fused 1.65x sequential when stacked, 1.16x with wide members alone).
    """

    EAGER_CHUNK_FLOATS = 2**19
    EAGER_MAX_WIDTH = 256

    def __init__(
        self,
        cfg: TD3Config,
        chunk_floats: int | None | str = "auto",
        max_width: int | None | str = "auto",
        fused: bool | None = None,
    ) -> None:
        if fused is None:
            fused = _fused_kernels_available()
        elif fused:
            from autorl_gym.fused import load_kernels

            load_kernels()  # one clear error now (no compiler, failed build) instead of mid-run
        self.fused = bool(fused)
        self.cfg = cfg
        self.chunk_floats = _limit("chunk_floats", chunk_floats, None if self.fused else self.EAGER_CHUNK_FLOATS)
        self.max_width = _limit("max_width", max_width, None if self.fused else self.EAGER_MAX_WIDTH)
        keep_freed_memory()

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
            chunk = [agents[i] for i in members]
            chunk_seeds = [seeds[i] for i in members]
            if self.fused and all(agents[i].device.type == "cpu" for i in members):
                from autorl_gym.fused import train_td3_fused

                chunk_stats = train_td3_fused(chunk, replay, steps, self.cfg, chunk_seeds)
            else:
                chunk_stats = train_td3_batched(chunk, replay, steps, self.cfg, chunk_seeds)
            for i, s in zip(members, chunk_stats):
                stats[i] = s
        return stats  # type: ignore[return-value]
