"""Members of one depth as one stacked, padded network: the forward pass that evaluation and training share.

Small networks are dispatch-bound: twenty [128]-unit MLPs cost twenty times
the kernel launches of one. A :class:`StackedMLP` holds the weights of ``M``
same-depth :class:`~autorl_gym.networks.EvolvableMLP` s stacked along a leading
member axis (``torch.bmm``), each layer zero-padded to the widest member.
Masks keep padding inert: a padded unit's pre-activation is exactly zero,
LayerNorm statistics are taken over real units only, and a padded weight
receives a zero gradient, so Adam leaves it at exactly zero.

The lockstep evaluator (:mod:`autorl_gym.evaluation`) runs the members' actors
through it, and the stacked trainer (:mod:`autorl_gym.algorithms.td3.stacked`)
differentiates it with autograd.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from autorl_gym.networks import ACTIVATION_FNS, ACTIVATION_IDS, EvolvableMLP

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
            h = masked_layer_norm(h, masks[l], counts[l], params[i], params[i + 1], padded[l])
            i += 2
        x = activate(h)
    y = _linear(params[i], params[i + 1], x)
    return torch.tanh(y) if output_tanh else y


def _linear(weight: torch.Tensor, bias: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.bmm(x, weight.transpose(1, 2)) + bias.unsqueeze(1)


def masked_layer_norm(
    h: torch.Tensor, mask: torch.Tensor, count: torch.Tensor, gain: torch.Tensor, shift: torch.Tensor, padded: bool
) -> torch.Tensor:
    """LayerNorm of each member's real units: ``h`` ``(M, B, W)``, ``mask`` ``(M, 1, W)``, ``count`` ``(M, 1, 1)``,
    ``gain`` / ``shift`` ``(M, W)`` (zero on padded units); ``padded``: whether any member is padded."""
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

    def forward(
        self, params: Sequence[torch.Tensor], x: torch.Tensor, block: int | None = None, pre_output: bool = False
    ) -> torch.Tensor:
        """``x``: ``(M', B, in)`` for all members, or for block ``block`` only -> ``(M', B, out)``; with
        ``pre_output``, before the output tanh."""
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
            self.output_tanh and not pre_output,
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
