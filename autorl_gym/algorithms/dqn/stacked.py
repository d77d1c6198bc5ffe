"""The stacked DQN backend (``trainer="stacked"`` for DQN): same-depth members' updates in one stacked computation.

Each Q-network of the members (``value`` and ``advantage``, or ``q``) is one
:class:`~autorl_gym.stacking.StackedMLP` (weights stacked along a member axis,
widths zero-padded with masks, activations in contiguous segments); the noisy
layers' scales ``sigma`` are stacked and padded alike. Every member keeps its
own batches (the indices :func:`~autorl_gym.algorithms.dqn.sequential.train_dqn` draws from
its seed), its own NoisyNet noise (drawn from its own ``torch.Generator`` in the
reference's order: online networks, then target networks, one ``randn`` call per
network), its learning rate and its gradient-norm clip, so a member computes
what the reference computes, up to float rounding (tested). The loss, the
double-Q target and the C51 projection are those of
:func:`~autorl_gym.algorithms.dqn.dqn_update`, on a leading member axis,
differentiated by autograd; Adam is :class:`~autorl_gym.algorithms.td3.stacked.BatchedAdam`.

Pixel members (a convolutional torso) are not stacked: they train with the reference.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from autorl_gym.algorithms.dqn.agent import DQNAgent, categorical_projection
from autorl_gym.algorithms.dqn.sequential import train_dqn
from autorl_gym.algorithms.dqn.settings import DQNConfig
from autorl_gym.networks import _draw_device, _scale_noise
from autorl_gym.stacking import StackedMLP
from autorl_gym.trainers.base import GroupedTrainer
from autorl_gym.trainers.optim import BatchedAdam
from autorl_gym.trainers.phase import Replays, TrainStats, phase_stats, stacked_draws


class NoisyStack:
    """One Q-network of every member as a :class:`StackedMLP` plus, for noisy networks, its stacked sigmas.

    ``params`` (what is trained): the stack's means and LayerNorm tensors, then per linear layer
    ``weight_sigma (M, out, in)`` and ``bias_sigma (M, out)`` (in stack order, zero-padded).
    """

    def __init__(self, nets: Sequence[nn.Module], device: torch.device, noisy: bool) -> None:
        self.nets = list(nets)
        self.stack = StackedMLP(nets, device)
        self.order = torch.tensor(self.stack.order, device=device)  # stack position -> caller index
        self.noisy = noisy
        depth = self.stack.depth
        per_layer = 4 if self.stack.layer_norm else 2
        self.linear_slots = [(per_layer * l, per_layer * l + 1) for l in range(depth + 1)]  # (W, b) in params
        self.sizes = [(p.shape[2], p.shape[1]) for p in self.stack.params[::per_layer][: depth + 1]]  # padded in/out
        self.sigmas: list[torch.Tensor] = []
        if noisy:
            with torch.no_grad():
                for l, (fan_in, fan_out) in enumerate(self.sizes):
                    weight = torch.zeros(len(nets), fan_out, fan_in, device=device)
                    bias = torch.zeros(len(nets), fan_out, device=device)
                    for i, position in enumerate(self.stack.order):
                        layer = self.nets[position].linears[l]
                        weight[i, : layer.out_features, : layer.in_features] = layer.weight_sigma
                        bias[i, : layer.out_features] = layer.bias_sigma
                    self.sigmas += [weight, bias]
            for p in self.sigmas:
                p.requires_grad_(True)
        self.params = [*self.stack.params, *self.sigmas]
        self.n_mean = len(self.stack.params)
        if noisy:
            self._noise_layout(device)

    def _noise_layout(self, device: torch.device) -> None:
        """Where each member's scaled noise goes in the padded per-layer (eps_in, eps_out) buffers: one flat index
        per drawn number, member by member (caller order), layer by layer, in_features then out_features."""
        offsets, total = [], 0
        for fan_in, fan_out in self.sizes:
            offsets.append((total, total + len(self.nets) * fan_in))
            total += len(self.nets) * (fan_in + fan_out)
        self.noise_numel = total
        index = []
        self.draw_sizes = []
        stack_position = {position: i for i, position in enumerate(self.stack.order)}
        for position, net in enumerate(self.nets):
            i = stack_position[position]
            drawn = 0
            for (in_at, out_at), (fan_in, fan_out), layer in zip(offsets, self.sizes, net.linears):
                index += range(in_at + i * fan_in, in_at + i * fan_in + layer.in_features)
                index += range(out_at + i * fan_out, out_at + i * fan_out + layer.out_features)
                drawn += layer.in_features + layer.out_features
            self.draw_sizes.append(drawn)
        self.noise_index = torch.tensor(index, device=device)
        self.offsets = offsets

    def noise(self, generators: Sequence[torch.Generator], device: torch.device) -> list[tuple[torch.Tensor, ...]]:
        """Fresh noise of every member (one ``randn`` per member's network, as ``EvolvableMLP.sample_noise``):
        per linear layer ``(eps_in (M, in), eps_out (M, out))``, zero on padding, in stack order."""
        raw = [
            torch.randn(size, generator=g, device=_draw_device(g)).to(device)
            for size, g in zip(self.draw_sizes, generators)
        ]
        flat = torch.zeros(self.noise_numel, device=device)
        flat[self.noise_index] = _scale_noise(torch.cat(raw))
        m = len(self.nets)
        return [
            (flat[a : a + m * fan_in].view(m, fan_in), flat[b : b + m * fan_out].view(m, fan_out))
            for (a, b), (fan_in, fan_out) in zip(self.offsets, self.sizes)
        ]

    def forward(self, params: Sequence[torch.Tensor], x: torch.Tensor, noise=None) -> torch.Tensor:
        """``x (M, B, in)`` (caller order) -> ``(M, B, out)``, under ``noise`` (:meth:`noise`) or noise-free."""
        means = list(params[: self.n_mean])
        if noise is not None:
            sigmas = params[self.n_mean :]
            for l, ((w, b), (eps_in, eps_out)) in enumerate(zip(self.linear_slots, noise)):
                means[w] = means[w] + sigmas[2 * l] * (eps_out[:, :, None] * eps_in[:, None, :])
                means[b] = means[b] + sigmas[2 * l + 1] * eps_out
        return self.stack.forward(means, x)

    @torch.no_grad()
    def write_back(self) -> None:
        """Each member's trained means, LayerNorm tensors and sigmas into its own network."""
        self.stack.write_back(self.nets)
        for i, position in enumerate(self.stack.order):
            for l, layer in enumerate(self.nets[position].linears if self.noisy else []):
                layer.weight_sigma.copy_(self.sigmas[2 * l][i, : layer.out_features, : layer.in_features])
                layer.bias_sigma.copy_(self.sigmas[2 * l + 1][i, : layer.out_features])

    def member_sums(self, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        """Per member (caller order) sum of squares of ``tensors`` (laid out as :attr:`params`)."""
        sq = sum(t.reshape(t.shape[0], -1).square().sum(dim=1) for t in tensors)
        out = torch.empty_like(sq)
        out[self.order] = sq
        return out


def train_dqn_stacked(
    agents: Sequence[DQNAgent], replay: Replays, steps: int, cfg: DQNConfig, seeds: Sequence[int]
) -> list[TrainStats]:
    """One training phase of same-depth MLP ``agents`` at once; what ``train_dqn`` computes for each member."""
    m = len(agents)
    first = agents[0]
    device = first.device
    names = first.network_names
    online = {name: NoisyStack([getattr(a, name) for a in agents], device, first.noisy) for name in names}
    target = {name: [p.detach().clone() for p in stack.params] for name, stack in online.items()}
    lr = torch.tensor([a.lr for a in agents], device=device)
    optimizers = {name: BatchedAdam(stack.params, stack.stack.permute(lr)) for name, stack in online.items()}
    generators = [torch.Generator().manual_seed(int(seed)) for seed in seeds]
    width = first.atoms if first.distributional else 1
    n_actions = first.n_actions
    support = first.support
    rows = torch.arange(cfg.dqn_batch_size, device=device)
    members = torch.arange(m, device=device)
    loss_sum = torch.zeros(m, device=device)

    def logits(params: dict[str, list[torch.Tensor]], x: torch.Tensor, noise: dict) -> torch.Tensor:
        """``(M, B, n_actions, atoms)`` (C51 logits) or ``(M, B, n_actions)``, as ``DQNAgent.logits``."""
        lead = x.shape[:2]
        if first.dueling:
            value = online["value"].forward(params["value"], x, noise.get("value")).reshape(*lead, 1, width)
            advantage = online["advantage"].forward(params["advantage"], x, noise.get("advantage"))
            advantage = advantage.reshape(*lead, n_actions, width)
            out = value + advantage - advantage.mean(dim=-2, keepdim=True)
        else:
            out = online["q"].forward(params["q"], x, noise.get("q")).reshape(*lead, n_actions, width)
        return out if first.distributional else out.squeeze(-1)

    def expected_q(out: torch.Tensor) -> torch.Tensor:
        return (torch.softmax(out, dim=-1) * support).sum(dim=-1) if first.distributional else out

    params = {name: stack.params for name, stack in online.items()}
    for _, batch, _ in stacked_draws(replay, seeds, steps, cfg.dqn_batch_size, 0, device):
        noise_online, noise_target = {}, {}
        if first.noisy:  # the reference's order per member: online networks, then the targets
            noise_online = {name: stack.noise(generators, device) for name, stack in online.items()}
            noise_target = {name: stack.noise(generators, device) for name, stack in online.items()}
        obs, next_obs = batch["obs"], batch["next_obs"]
        actions = batch["actions"].reshape(m, -1).long()
        rewards = batch["rewards"]
        bootstrap = batch["discounts"] * (1.0 - batch["terminated"])
        with torch.no_grad():
            target_logits = logits(target, next_obs, noise_target)
            chooser = logits(params, next_obs, noise_online) if cfg.double_q else target_logits
            next_actions = expected_q(chooser).argmax(dim=-1)  # (M, B)
            next_out = target_logits[members[:, None], rows[None, :], next_actions]
            if first.distributional:
                probs = torch.softmax(next_out, dim=-1).reshape(-1, width)
                projected = categorical_projection(
                    probs, rewards.reshape(-1), bootstrap.reshape(-1), support, first.v_min, first.v_max
                )
                target_values = projected.reshape(m, -1, width)
            else:
                target_values = rewards + bootstrap * next_out
        out = logits(params, obs, noise_online)
        out = out[members[:, None], rows[None, :], actions]
        if first.distributional:
            losses = -(target_values * torch.log_softmax(out, dim=-1)).sum(dim=-1).mean(dim=1)
        else:
            losses = nn.functional.smooth_l1_loss(out, target_values, reduction="none").mean(dim=1)
        flat = [p for name in names for p in params[name]]
        grads = torch.autograd.grad(losses.sum(), flat)
        by_name, k = {}, 0
        for name in names:
            by_name[name] = list(grads[k : k + len(params[name])])
            k += len(params[name])
        if cfg.dqn_grad_clip > 0:  # each member's global gradient norm, as nn.utils.clip_grad_norm_
            norm = sum(online[name].member_sums(by_name[name]) for name in names).sqrt()
            coef = (cfg.dqn_grad_clip / (norm + 1e-6)).clamp(max=1.0)
            for name in names:
                scale = coef[online[name].order]  # in stack order, as StackedMLP.permute
                by_name[name] = [g * scale.reshape(-1, *([1] * (g.dim() - 1))) for g in by_name[name]]
        for name in names:
            optimizers[name].step(by_name[name])
        with torch.no_grad():
            for name in names:
                torch._foreach_lerp_(target[name], [p.detach() for p in params[name]], cfg.dqn_tau)
        loss_sum += losses.detach()
    for stack in online.values():
        stack.write_back()
    for agent in agents:
        agent.clear_noise()
    return phase_stats(agents, steps, loss_sum, torch.zeros(m, device=device), 0)


class StackedDQNTrainer(GroupedTrainer):
    """``trainer="stacked"`` for DQN: MLP members of one depth trained in one stack (:func:`train_dqn_stacked`);
    a member alone, or members with a convolutional torso, train with the reference :func:`train_dqn`."""

    name = "stacked"
    reference = staticmethod(train_dqn)

    def __init__(self, cfg: DQNConfig) -> None:
        super().__init__(cfg, chunk_floats=None, max_width=None, max_padding=None)  # one stack per depth

    def chunks(self, agents: Sequence[DQNAgent]) -> list[list[int]]:
        if any(agent.torso is not None for agent in agents):  # pixel members: not stacked
            return [[i] for i in range(len(agents))]
        return super().chunks(agents)

    def train_chunk(
        self, agents: Sequence[DQNAgent], replay: Replays, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]:
        return train_dqn_stacked(agents, replay, steps, self.cfg, seeds)
