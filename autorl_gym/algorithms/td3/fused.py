"""Fused population training: the batched TD3 update with hand-written gradients and C kernels.

:mod:`autorl_gym.algorithms.td3.stacked` stacks the members and lets autograd differentiate the
stacked losses. That is exact, but on a CPU most of a step then goes to the many
passes over the activations (the masked LayerNorm alone is a dozen tensor ops
forward and backward) and to per-op overhead. Here the same update is written
out by hand:

- each hidden layer is one ``bmm`` (every member's matmul) and one call of a C
  kernel (``kernels.c``) that adds the bias, takes the LayerNorm statistics over
  each member's real units, applies gain, shift and the member's own activation,
  and for the last hidden layer also the small output layer, tile by tile of
  rows in L1; its backward is one call per layer as well;
- the weight gradients are ``bmm`` s written straight into one flat gradient
  buffer per stack, and Adam is one C loop over that buffer with a learning
  rate per element (so per member);
- no autograd graph is built.

The numbers are those of the reference :func:`~autorl_gym.algorithms.td3.sequential.train_td3`
up to float rounding (tested within 1e-5, like the autograd update). Every kernel call goes
through the checks of :mod:`autorl_gym.algorithms.td3.kernels`, which also builds and caches the
library (once per machine). Their loops run on torch's OpenMP threads
(``torch.set_num_threads``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

import autorl_gym.algorithms.td3.kernels as kernels
from autorl_gym.algorithms.td3.agent import TD3Agent
from autorl_gym.algorithms.td3.sequential import train_td3
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.networks import ACTIVATION_IDS, EvolvableMLP
from autorl_gym.stacking import LN_EPS
from autorl_gym.trainers.base import GroupedTrainer
from autorl_gym.trainers.phase import Replays, TrainStats, phase_stats, stacked_draws


class _Layer(NamedTuple):
    """One hidden layer of a forward plan: its parameters, its buffers and its bound kernel call."""

    weight: torch.Tensor
    bias: torch.Tensor
    gain: torch.Tensor
    shift: torch.Tensor
    h: torch.Tensor
    y: torch.Tensor | None
    mean: torch.Tensor | None
    rstd: torch.Tensor | None
    call: kernels.BoundKernel


class _ForwardPlan(NamedTuple):
    params: Sequence[torch.Tensor]
    layers: list[_Layer]
    out: torch.Tensor


class _BackwardLayer(NamedTuple):
    """One hidden layer of a backward plan: the weight, where its gradient goes, the buffers and the kernel call."""

    weight: torch.Tensor
    g_weight: torch.Tensor | None  # None: no parameter gradients wanted
    dh: torch.Tensor
    d: torch.Tensor | None  # the input gradient (None at the first layer unless the caller wants it)
    call: kernels.BoundKernel


class _BackwardPlan(NamedTuple):
    layers: list[_BackwardLayer]
    d_head: torch.Tensor


class _Cache(list):
    """What :meth:`FlatStack.forward` saves for the backward, and the plan whose buffers hold it."""

    plan: _ForwardPlan


class FlatStack:
    """``M`` same-depth :class:`EvolvableMLP` s as padded tensors that are views of one flat buffer.

    Per hidden layer ``W^T (M, in, out), b (M, out)`` (+ ``gain, shift (M, out)`` with
    LayerNorm), then the output layer's ``W (M, out, in), b``. Hidden weights are kept
    transposed because the ``bmm`` s of the forward and of the weight gradient are
    faster that way (docs/speed.md, "Training backends"); :meth:`block` hides the layout. Members
    stay in the caller's order; each has its own width (``counts``) and activation (``acts``). A padded
    unit's weights, bias, gain and shift are zero, its output is written as zero,
    and its gradients are exactly zero, so Adam leaves it at zero.
    """

    def __init__(self, nets: Sequence[EvolvableMLP]) -> None:
        first = nets[0]
        self.depth = len(first.hidden)
        if any(len(net.hidden) != self.depth for net in nets):
            raise ValueError("FlatStack needs networks of one depth")
        self.m = m = len(nets)
        self.layer_norm = first.layer_norm
        self.output_tanh = first.output_activation == "tanh"
        self.widths = [max(net.hidden[l].out_features for net in nets) for l in range(self.depth)]
        dims_in = [first.in_dim, *self.widths]
        dims_out = [*self.widths, first.out_dim]
        shapes = []
        self._transposed = set()
        for l in range(self.depth + 1):
            if l < self.depth:
                self._transposed.add(len(shapes))
                shapes += [(m, dims_in[l], dims_out[l]), (m, dims_out[l])]
            else:
                shapes += [(m, dims_out[l], dims_in[l]), (m, dims_out[l])]
            if l < self.depth and self.layer_norm:
                shapes += [(m, dims_out[l]), (m, dims_out[l])]
        self.shapes = shapes
        self.numel = sum(int(np.prod(s)) for s in shapes)
        self.flat = torch.zeros(self.numel)
        self.params = self.views(self.flat)
        with torch.no_grad():
            for i, net in enumerate(nets):
                for k, value in enumerate(self._member_tensors(net)):
                    self.block(self.params, k, i, value).copy_(value)
        self.counts = [
            torch.tensor([net.hidden[l].out_features for net in nets], dtype=torch.int32) for l in range(self.depth)
        ]
        self.acts = torch.tensor([ACTIVATION_IDS[net.activation] for net in nets], dtype=torch.int32)
        empty = torch.zeros(m, 1)
        self._no_norm = [empty.expand(m, w).contiguous() for w in self.widths]  # gain/shift stand-ins without LayerNorm
        self._forward_plans: dict[tuple, _ForwardPlan] = {}
        self._backward_plans: dict[tuple, _BackwardPlan] = {}

    def _member_tensors(self, net: EvolvableMLP) -> list[torch.Tensor]:
        out = []
        for l in range(self.depth):
            out += [net.hidden[l].weight, net.hidden[l].bias]
            if self.layer_norm:
                out += [net.norms[l].weight, net.norms[l].bias]
        return out + [net.out.weight, net.out.bias]

    def block(self, tensors: Sequence[torch.Tensor], k: int, i: int, like: torch.Tensor) -> torch.Tensor:
        """Member ``i``'s real part of stack tensor ``k`` of ``tensors`` (this stack's layout), as a view
        shaped like the member's own tensor ``like``."""
        if k in self._transposed:
            return tensors[k][i][: like.shape[1], : like.shape[0]].t()
        return tensors[k][i][tuple(slice(0, n) for n in like.shape)]

    def views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """``flat`` (``numel``,) cut into this stack's parameter layout."""
        out, offset = [], 0
        for shape in self.shapes:
            size = int(np.prod(shape))
            out.append(flat[offset : offset + size].view(shape))
            offset += size
        return out

    def per_member(self, values: torch.Tensor) -> torch.Tensor:
        """A flat buffer holding ``values[i]`` (one per member) at every element of member ``i``."""
        flat = torch.empty(self.numel)
        for view in self.views(flat):
            view.copy_(values.reshape(-1, *([1] * (view.dim() - 1))).expand_as(view))
        return flat

    def _layer(self, params: Sequence[torch.Tensor], l: int):
        k = l * (4 if self.layer_norm else 2)
        weight, bias = params[k], params[k + 1]
        if self.layer_norm and l < self.depth:
            return weight, bias, params[k + 2], params[k + 3]
        return weight, bias, None, None

    def _forward_plan(self, params: Sequence[torch.Tensor], m: int, batch: int, save: bool) -> _ForwardPlan:
        """The buffers and checked kernel calls of a forward of ``params`` on ``(m, batch, in)``, made at the first
        such call of the phase and reused by every later one."""
        key = (params[0].data_ptr(), m, batch, save)
        plan = self._forward_plans.get(key)
        if plan is not None:
            return plan
        head_w, head_b, _, _ = self._layer(params, self.depth)
        out = torch.empty(m, batch, head_w.shape[1])
        layers = []
        for l in range(self.depth):
            weight, bias, gain, shift = self._layer(params, l)
            h = torch.empty(m, batch, self.widths[l])  # the bmm's output, without the bias (the kernel adds it)
            last = l == self.depth - 1
            y = None if last else torch.empty_like(h)  # the last hidden output is not kept: the backward recomputes it
            mean = torch.empty(m, batch) if save and self.layer_norm else None
            rstd = torch.empty(m, batch) if save and self.layer_norm else None
            if gain is None:
                gain = shift = self._no_norm[l][:m]
            call = kernels.ln_act_forward(
                h, bias, gain, shift, self.counts[l][:m], self.acts[:m], self.layer_norm, LN_EPS, y, mean, rstd,
                head_w if last else None, head_b if last else None, out if last else None, bind=True,
            )  # fmt: skip
            layers.append(_Layer(weight, bias, gain, shift, h, y, mean, rstd, call))
        plan = self._forward_plans[key] = _ForwardPlan(params, layers, out)
        return plan

    def forward(self, params: Sequence[torch.Tensor], x: torch.Tensor, save: bool = False):
        """``x`` ``(m', B, in)`` -> ``(m', B, out)`` for the first ``m'`` members (``params`` sliced to them by
        the caller).

        Each hidden layer is one ``bmm`` and one kernel call; the last kernel
        call also applies the (small) output layer. With ``save``, also returns
        what :meth:`backward` needs. The output is a new tensor; the saved
        tensors are this stack's buffers for a forward of ``params`` on ``m'`` x ``B`` rows (with or without
        ``save``), which the next such forward overwrites: back-propagate before calling it again.
        """
        plan = self._forward_plan(params, x.shape[0], x.shape[1], save)
        cache = _Cache()
        cache.plan = plan
        for layer in plan.layers:
            torch.bmm(x, layer.weight, out=layer.h)
            layer.call()
            cache.append((x, layer.h, layer.y, layer.mean, layer.rstd))  # h without the bias
            x = layer.y
        cache.append(plan.out)  # before the output tanh: the pre-activation penalty needs it
        out = torch.tanh(plan.out) if self.output_tanh else plan.out.clone()
        cache.append(out)
        return (out, cache) if save else out

    def _backward_plan(
        self, forward: _ForwardPlan, grads: Sequence[torch.Tensor] | None, input_grad: bool
    ) -> _BackwardPlan:
        """The buffers and checked kernel calls of a backward through ``forward``'s buffers into ``grads``."""
        key = (id(forward), None if grads is None else grads[0].data_ptr(), input_grad)
        plan = self._backward_plans.get(key)
        if plan is not None:
            return plan
        params, m, batch = forward.params, forward.out.shape[0], forward.out.shape[1]
        head_w = self._layer(params, self.depth)[0]
        g_head_w = g_head_b = None
        if grads is not None:
            g_head_w, g_head_b, _, _ = self._layer(grads, self.depth)
        d_head = torch.empty_like(forward.out)
        layers: list = [None] * self.depth  # filled from the top layer down
        d = None  # the gradient at the layer's output: the input gradient of the layer above
        for l in reversed(range(self.depth)):
            layer = forward.layers[l]
            g_weight = g_bias = g_gain = g_shift = None
            if grads is not None:
                g_weight, g_bias, g_gain, g_shift = self._layer(grads, l)
            last = l == self.depth - 1
            dh = torch.empty_like(layer.h)
            call = kernels.ln_act_backward(
                d, layer.y, layer.h, layer.bias, layer.mean, layer.rstd, layer.gain, layer.shift,
                self.counts[l][:m], self.acts[:m], self.layer_norm, dh, g_gain, g_shift, g_bias,
                d_head if last else None, head_w if last else None, g_head_w if last else None,
                g_head_b if last else None, bind=True,
            )  # fmt: skip
            d = torch.empty(m, batch, layer.weight.shape[1]) if l > 0 or input_grad else None
            layers[l] = _BackwardLayer(layer.weight, g_weight, dh, d, call)
        plan = self._backward_plans[key] = _BackwardPlan(layers, d_head)
        return plan

    def backward(
        self,
        params: Sequence[torch.Tensor],
        cache: list,
        d_out: torch.Tensor,
        grads: Sequence[torch.Tensor] | None,
        input_grad: bool = False,
        d_pre: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """Back-propagate ``d_out`` (the loss gradient at the output) through a saved :meth:`forward`.

        Writes the parameter gradients into ``grads`` (views in the layout of
        ``params``; ``None``: not needed) and returns the input gradient if
        ``input_grad`` (one of this stack's buffers, overwritten by the next such backward). ``d_pre``: a
        gradient added before the output tanh (the pre-activation penalty's).
        """
        if cache.plan.params is not params:
            raise ValueError("backward got other parameters than the forward that saved its cache")
        plan = self._backward_plan(cache.plan, grads, input_grad)
        out = cache[-1]
        if self.output_tanh:
            d_out = d_out * (1 - out * out)
        if d_pre is not None:
            d_out = d_out + d_pre
        plan.d_head.copy_(d_out)
        for l in reversed(range(self.depth)):
            layer = plan.layers[l]
            layer.call()
            if layer.g_weight is not None:
                torch.bmm(cache[l][0].transpose(1, 2), layer.dh, out=layer.g_weight)
            if layer.d is not None:
                torch.bmm(layer.dh, layer.weight.transpose(1, 2), out=layer.d)
        return plan.layers[0].d if input_grad else None

    @torch.no_grad()
    def write_back(self, nets: Sequence[EvolvableMLP]) -> None:
        """Copy each member's (unpadded) weights into its own module."""
        for i, net in enumerate(nets):
            for k, value in enumerate(self._member_tensors(net)):
                value.copy_(self.block(self.params, k, i, value))


class FlatAdam:
    """Adam (as ``torch.optim.Adam``, default betas/eps) over a stack's flat buffer, a learning rate per member."""

    def __init__(
        self, stack: FlatStack, params: torch.Tensor, lr: torch.Tensor, clip: float = 0.0, betas=(0.9, 0.999), eps=1e-8
    ) -> None:
        self.params = params
        self.grad = torch.zeros_like(params)
        self.lr = stack.per_member(lr)
        self.exp_avg = torch.zeros_like(params)
        self.exp_avg_sq = torch.zeros_like(params)
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.clip = clip
        self.step_count = 0
        self._step = kernels.adam_step(
            self.params, self.grad, self.exp_avg, self.exp_avg_sq, self.lr,
            self.beta1, self.beta2, None, None, self.eps, self.clip, bind=True,
        )  # fmt: skip

    def step(self) -> None:
        """One step from ``self.grad``."""
        self.step_count += 1
        bc1 = 1 - self.beta1**self.step_count
        bc2_sqrt = (1 - self.beta2**self.step_count) ** 0.5
        self._step(bc1, bc2_sqrt)


@torch.no_grad()
def train_td3_fused(
    agents: Sequence[TD3Agent], replay: Replays, steps: int, cfg: TD3Config, seeds: Sequence[int]
) -> list[TrainStats]:
    """One training phase for same-depth CPU ``agents`` at once; same numbers as ``train_td3`` per member."""
    m = len(agents)
    first = agents[0]
    if any(a.device.type != "cpu" for a in agents):
        raise ValueError("train_td3_fused runs on the CPU only; use trainer='stacked' for other devices")
    scale, bias, low, high = first.action_scale, first.action_bias, first.action_low, first.action_high
    obs_dim = first.actor.in_dim
    actor = FlatStack([a.actor for a in agents])
    critic = FlatStack([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    actor_target = actor.flat.clone()
    critic_target = critic.flat.clone()
    actor_target_params = actor.views(actor_target)
    critic_target_params = critic.views(critic_target)
    actor_opt = FlatAdam(actor, actor.flat, torch.tensor([a.actor_lr for a in agents]), cfg.grad_clip)
    critic_lr = torch.tensor([a.critic_lr for a in agents])
    critic_opt = FlatAdam(critic, critic.flat, torch.cat([critic_lr, critic_lr]), cfg.grad_clip)
    actor_grads = actor.views(actor_opt.grad)
    critic_grads = critic.views(critic_opt.grad)
    critic_1 = [p[:m] for p in critic.params]
    critic_sum = torch.zeros(m)
    actor_sum = torch.zeros(m)
    actor_updates = 0
    batch_size = cfg.batch_size
    penalty = cfg.preactivation_penalty
    d_q1 = torch.full((m, batch_size, 1), -1.0 / batch_size)  # d(-mean Q1) / dQ1
    for step, batch, noise in stacked_draws(replay, seeds, steps, batch_size, scale.numel(), first.device):
        noise = (noise * cfg.policy_noise).clamp_(-cfg.noise_clip, cfg.noise_clip).mul_(scale)
        obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
        next_obs, terminated = batch["next_obs"], batch["terminated"]

        # Clipped double-Q target with target-policy smoothing.
        next_actions = actor.forward(actor_target_params, next_obs) * scale + bias
        next_actions = (next_actions + noise).clamp_(low, high)
        next_in = torch.cat([next_obs, next_actions], dim=-1)
        next_q = critic.forward(critic_target_params, torch.cat([next_in, next_in])).squeeze(-1)
        target_q = rewards + cfg.gamma * (1.0 - terminated) * torch.minimum(next_q[:m], next_q[m:])

        # Twin-Q regression: loss = mean_b (q - target)^2 per critic.
        q_in = torch.cat([obs, actions], dim=-1)
        q, cache = critic.forward(critic.params, torch.cat([q_in, q_in]), save=True)
        diff = q.squeeze(-1) - torch.cat([target_q, target_q])
        losses = diff.square().mean(1)
        critic.backward(critic.params, cache, (diff * (2.0 / batch_size)).unsqueeze(-1), critic_grads)
        critic_opt.step()
        critic_sum += losses[:m] + losses[m:]

        if (step + 1) % cfg.policy_delay == 0:
            # Deterministic policy gradient through critic 1 (its weights fixed).
            pi, actor_cache = actor.forward(actor.params, obs, save=True)
            q1, critic_cache = critic.forward(critic_1, torch.cat([obs, pi * scale + bias], dim=-1), save=True)
            actor_sum += -q1.mean(dim=(1, 2))
            d_pre = None
            if penalty > 0:  # + penalty x mean(pre^2) per member, as td3_update
                pre = actor_cache[-2]
                actor_sum += penalty * pre.square().mean(dim=(1, 2))
                d_pre = pre * (2.0 * penalty / pre[0].numel())
            d_in = critic.backward(critic_1, critic_cache, d_q1, None, input_grad=True)
            actor.backward(actor.params, actor_cache, d_in[..., obs_dim:] * scale, actor_grads, d_pre=d_pre)
            actor_opt.step()
            actor_updates += 1
            actor_target.lerp_(actor.flat, cfg.tau)
            critic_target.lerp_(critic.flat, cfg.tau)

    actor.write_back([a.actor for a in agents])
    critic.write_back([a.critic_1 for a in agents] + [a.critic_2 for a in agents])
    return phase_stats(agents, steps, critic_sum, actor_sum, actor_updates)


class FusedTrainer(GroupedTrainer):
    """``trainer="fused"``: the stacked update with hand-written gradients and C kernels (CPU only).

    Building it builds (or loads) the kernels, so a missing compiler or a failed build is one
    clear RuntimeError now instead of mid-run. ``"auto"``: one stack per depth and wide members
    stacked too (the faster layout: docs/speed.md, "Training backends"). A member alone at its depth trains as a
    stack of one too: the fused update of one member is faster than the reference's autograd (docs/speed.md, "A
    member alone at its depth").
    """

    reference = staticmethod(train_td3)
    name = "fused"
    AUTO_CHUNK_FLOATS = None
    AUTO_MAX_WIDTH = None
    AUTO_MAX_PADDING = 1.25
    STACK_LONE_MEMBERS = True

    def __init__(self, cfg: TD3Config, **options) -> None:
        """``options``: :class:`GroupedTrainer`'s ``chunk_floats``, ``max_width``, ``max_padding``."""
        kernels.load_kernels()
        super().__init__(cfg, **options)

    def train_chunk(
        self, agents: Sequence[TD3Agent], replay: Replays, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]:
        return train_td3_fused(agents, replay, steps, self.cfg, seeds)
