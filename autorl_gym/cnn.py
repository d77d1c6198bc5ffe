"""The evolvable convolutional torso: pixel observations (Atari's 4 stacked 84x84 frames) to a flat feature vector.

An :class:`EvolvableCNN` is ``[Conv2d (no padding) -> act] x L -> flatten``. Its shape is state and its
mutations (paper appendix I: new layers, more channels, other kernel sizes, strides "in sum 8") change it in
place, keeping every weight wherever the shapes allow:

- :meth:`EvolvableCNN.add_layer` appends a 3x3 layer and re-assigns every layer's stride from
  :data:`STRIDE_TABLE` (the weights of the old layers are kept; their strides change, as in the original code);
- :meth:`EvolvableCNN.add_channels` gives a layer 8, 16 or 32 more filters that start small (the function
  barely moves);
- :meth:`EvolvableCNN.change_kernel` sets a layer's kernel to another size in {3, 4, 5}, keeping the weights on
  the overlapping centre.

Each mutation takes a ``numpy.random.Generator`` for its choices (new weights come from a torch generator seeded
from it) and returns a JSON-friendly record ``{"change": ..., ..., "out_features": [before, after]}``;
``change: "none"`` (with a ``reason``) when it could not apply.

All three may change :attr:`EvolvableCNN.out_features`. ``add_layer`` and ``change_kernel`` also change what
the flattened features mean (the spatial grid is re-sized, so the same column index now reads another pixel,
or another layer's); ``add_channels`` keeps the old features where they were (on the last layer the new
channels' features are appended after them: the flattening is channel-major). So after every torso mutation
whose record has ``out_features[0] != out_features[1]`` the head's first layer must be adapted with
:func:`adapt_linear_input`, which keeps the first ``min(old, new)`` input columns exactly and draws the rest
small (the function is then nearly kept after ``add_channels``, not after the other two).

The caller scales the input: ``forward`` takes float frames already divided by 255.

The torso's five mutations and the checks of its shapes live together: a mutation and the check of what it may
make must not drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from autorl_gym.networks import ACTIVATION_FNS, NoisyLinear

#: Strides per depth; every product is 8 (the paper's "in sum 8"). The original SEARL code's table
#: (``add_cnn_layer``) is the same except depth 1, where it has ``[4]`` (product 4); ours has ``(8,)``.
STRIDE_TABLE: dict[int, tuple[int, ...]] = {
    1: (8,),
    2: (4, 2),
    3: (4, 2, 1),
    4: (2, 2, 2, 1),
    5: (2, 1, 2, 1, 2),
    6: (2, 1, 2, 1, 2, 1),
}
STRIDE_PRODUCT = 8
STRIDE_CHOICES = (1, 2, 4)  # 8 as well, for a single layer
KERNEL_CHOICES = (3, 4, 5)  # what change_kernel moves between; 8 only as the first layer's start kernel
START_KERNEL = 8
NEW_LAYER_KERNEL = 3
#: Std of the new weights of add_channels and adapt_linear_input. Smaller than the MLP's 0.01 on purpose: the
#: fan-ins here are large (4 x 8 x 8 = 256 into a first-layer filter, 32 x 4 x 4 = 512 into the second layer, 2592
#: into the head), so the default init's own scale 1/sqrt(fan_in) is only 0.02 to 0.06 and new weights of 0.01
#: moved the start network's output by ~13 % (inner layer) and a linear head's by ~40 % (last layer) on random
#: frames; 0.001 moves them by < 1 %.
NEW_WEIGHT_SCALE = 1e-3


def _torch_generator(rng: np.random.Generator) -> torch.Generator:
    """A CPU torch generator seeded from ``rng`` (as :mod:`autorl_gym.mutation` does)."""
    return torch.Generator().manual_seed(int(rng.integers(2**62)))


def init_conv_(layer: nn.Conv2d, generator: torch.Generator | None) -> nn.Conv2d:
    """PyTorch's default ``nn.Conv2d`` init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with ``fan_in = in_ch * k * k``,
    from ``generator``."""
    fan_in = layer.in_channels * layer.kernel_size[0] * layer.kernel_size[1]
    bound = 1.0 / math.sqrt(fan_in)
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=generator)
        layer.bias.uniform_(-bound, bound, generator=generator)
    return layer


def spatial_sizes(input_hw: Sequence[int], kernels: Sequence[int], strides: Sequence[int]) -> list[tuple[int, int]]:
    """The (height, width) before the first layer and after each layer (``(n - k) // s + 1``, no padding).

    The list stops early, before the first layer whose input is smaller than its kernel (no output pixel): it
    has ``len(kernels) + 1`` entries exactly when the network's output is non-empty.
    """
    h, w = (int(n) for n in input_hw)
    sizes = [(h, w)]
    for k, s in zip(kernels, strides):
        if h < k or w < k:
            break
        h, w = (h - k) // s + 1, (w - k) // s + 1
        sizes.append((h, w))
    return sizes


def torso_features(input_hw: Sequence[int], channels: Sequence[int], kernels: Sequence[int], strides) -> int:
    """The flattened output size of a torso of these settings (last channels x height x width), computed without
    building it."""
    h, w = spatial_sizes(input_hw, kernels, strides)[-1]
    return int(channels[-1]) * h * w


def _fits(input_hw: Sequence[int], kernels: Sequence[int], strides: Sequence[int]) -> bool:
    return len(spatial_sizes(input_hw, kernels, strides)) == len(kernels) + 1


class EvolvableCNN(nn.Module):
    """Convolutional torso ``(B, in_channels, H, W) -> [Conv2d -> act] x L -> (B, out_features)``.

    :param in_channels: input channels (stacked frames).
    :param input_hw: the input's (height, width); fixes :attr:`out_features`.
    :param channels: output channels of each layer, 1 to ``max_channels``.
    :param kernels: square kernel size of each layer, in {3, 4, 5}; the first layer may also have 8.
    :param strides: stride of each layer, in {1, 2, 4} (or ``(8,)`` for a single layer), product 8.
    :param activation: hidden activation after every layer, one of ``relu``, ``elu``, ``tanh``.
    :param max_conv_layers: cap on the number of layers (1 to 6, the depths of :data:`STRIDE_TABLE`).
    :param max_channels: cap on a layer's channels.
    :param generator: torch generator for the initial weights (seeded runs).
    """

    def __init__(
        self,
        in_channels: int,
        input_hw: Sequence[int],
        channels: Sequence[int] = (32, 32),
        kernels: Sequence[int] = (8, 4),
        strides: Sequence[int] = (4, 2),
        activation: str = "relu",
        max_conv_layers: int = 6,
        max_channels: int = 256,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        channels, kernels, strides = [int(c) for c in channels], [int(k) for k in kernels], [int(s) for s in strides]
        _validate(in_channels, input_hw, channels, kernels, strides, activation, max_conv_layers, max_channels)
        self.in_channels = int(in_channels)
        self.input_hw = (int(input_hw[0]), int(input_hw[1]))
        self.activation = activation
        self.max_conv_layers, self.max_channels = int(max_conv_layers), int(max_channels)
        self.convs = nn.ModuleList()
        width = self.in_channels
        for c, k, s in zip(channels, kernels, strides):
            self.convs.append(init_conv_(nn.Conv2d(width, c, k, stride=s), generator))
            width = c

    # ---------------------------------------------------------------- state
    @property
    def channels(self) -> list[int]:
        return [conv.out_channels for conv in self.convs]

    @property
    def kernels(self) -> list[int]:
        return [conv.kernel_size[0] for conv in self.convs]

    @property
    def strides(self) -> list[int]:
        return [conv.stride[0] for conv in self.convs]

    @property
    def output_hw(self) -> tuple[int, int]:
        """The last layer's (height, width)."""
        return spatial_sizes(self.input_hw, self.kernels, self.strides)[-1]

    @property
    def out_features(self) -> int:
        """The flattened output size: last channels x height x width."""
        return torso_features(self.input_hw, self.channels, self.kernels, self.strides)

    def arch(self) -> dict:
        """Everything needed to rebuild this network's shape (weights excluded): ``EvolvableCNN(**arch)``."""
        return {
            "in_channels": self.in_channels,
            "input_hw": list(self.input_hw),
            "channels": self.channels,
            "kernels": self.kernels,
            "strides": self.strides,
            "activation": self.activation,
            "max_conv_layers": self.max_conv_layers,
            "max_channels": self.max_channels,
        }

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` floats, already scaled -> ``(B, out_features)`` (one ``(C, H, W)`` stack -> a vector)."""
        if not x.is_floating_point():
            raise TypeError(
                f"EvolvableCNN takes float input already scaled (divide uint8 frames by 255), got {x.dtype}"
            )
        act = ACTIVATION_FNS[self.activation]
        for conv in self.convs:
            x = act(conv(x))
        return x.flatten(-3)

    # ------------------------------------------------------------- mutation
    def set_activation(self, activation: str) -> None:
        """Switch the activation of every layer; weights are unchanged."""
        if activation not in ACTIVATION_FNS:
            raise ValueError(f"invalid activation={activation!r}: must be one of {tuple(ACTIVATION_FNS)}")
        self.activation = activation

    def room(self, layer: int) -> int:
        """How many channels layer ``layer`` may still gain under the cap."""
        return self.max_channels - self.convs[layer].out_channels

    def _record(self, before: int, change: str, **argument: Any) -> dict[str, Any]:
        return {"change": change, **argument, "out_features": [before, self.out_features]}

    def add_layer(self, rng: np.random.Generator) -> dict[str, Any]:
        """Append a layer (the last layer's channels, kernel 3, a fresh default init) and re-assign all strides
        from :data:`STRIDE_TABLE` for the new depth; the old layers keep their weights. Refused at
        ``max_conv_layers`` or when the output would have no pixel left."""
        before = self.out_features
        depth = len(self.convs) + 1
        if depth > self.max_conv_layers:
            return self._record(before, "none", reason=f"at max_conv_layers={self.max_conv_layers}")
        kernels, strides = [*self.kernels, NEW_LAYER_KERNEL], STRIDE_TABLE[depth]
        if not _fits(self.input_hw, kernels, strides):
            return self._record(before, "none", reason=f"input_hw={list(self.input_hw)} too small for {depth} layers")
        if any(k < s for k, s in zip(kernels, strides)):  # an old kernel would skip pixels at its new stride
            return self._record(before, "none", reason=f"kernels {kernels} below the strides {list(strides)}")
        generator = _torch_generator(rng)
        old_strides, ref = self.strides, self.convs[-1].weight
        size = self.channels[-1]
        conv = init_conv_(nn.Conv2d(size, size, NEW_LAYER_KERNEL), generator)  # on the CPU, where generator lives
        self.convs.append(conv.to(ref.device, ref.dtype))
        for layer, s in zip(self.convs, strides):
            layer.stride = (s, s)
        return self._record(
            before,
            "add_layer",
            layer=depth - 1,
            channels=size,
            kernel=NEW_LAYER_KERNEL,
            strides=[old_strides, list(strides)],
        )

    def add_channels(
        self,
        rng: np.random.Generator,
        choices: Sequence[int] = (8, 16, 32),
        scale: float = NEW_WEIGHT_SCALE,
        layer: int | None = None,
    ) -> dict[str, Any]:
        """Give a layer (uniform among those under ``max_channels``, or ``layer``) ``n`` more filters, ``n``
        uniform in ``choices`` and capped by the room left.

        The old filters are copied exactly; the new filters' weights are N(0, ``scale``^2), their biases 0; the
        next layer gets matching new input-channel slices ~ N(0, ``scale``^2) (on the default scale see
        :data:`NEW_WEIGHT_SCALE`). On an inner layer the output
        moves by far less than its own scale; on the last layer the old features are unchanged and the new
        ones (appended after them) are small.
        """
        before = self.out_features
        if layer is not None and not 0 <= layer < len(self.convs):
            raise ValueError(f"invalid layer={layer}: the network has layers 0..{len(self.convs) - 1}")
        layers = range(len(self.convs)) if layer is None else [layer]
        with_room = [i for i in layers if self.room(i) > 0]
        if not with_room:
            return self._record(before, "none", reason=f"at max_channels={self.max_channels}")
        layer = with_room[int(rng.integers(len(with_room)))]
        n = min(int(choices[int(rng.integers(len(choices)))]), self.room(layer))
        generator = _torch_generator(rng)
        self.convs[layer] = _grow_conv(self.convs[layer], n, 0, scale, generator)
        if layer + 1 < len(self.convs):
            self.convs[layer + 1] = _grow_conv(self.convs[layer + 1], 0, n, scale, generator)
        return self._record(before, "add_channels", layer=layer, channels=n, size=self.channels[layer])

    def change_kernel(self, rng: np.random.Generator, layer: int | None = None) -> dict[str, Any]:
        """Set a layer's kernel to another size in {3, 4, 5}, uniform among those that keep an output pixel.

        As in the original code the first layer (the 8x8 stem) is never changed: the layer is uniform among
        layers 1.. with a feasible new size (or ``layer``). The kernel keeps its weights on the overlapping
        centre (offset ``o = |k_new - k_old| // 2``): cropped when it shrinks, zero-padded when it grows. A grown
        kernel computes the old one on windows shifted by ``o``: where ``o`` is a multiple of the stride ``s``
        (always for 3 -> 4 and 4 -> 5, where ``o = 0``) its output, before the activation, is exactly the old
        output cropped by ``o / s`` pixels. Refused for a one-layer network or when no size fits.
        """
        before = self.out_features
        if layer is not None and not 1 <= layer < len(self.convs):
            raise ValueError(f"invalid layer={layer}: change_kernel changes layers 1..{len(self.convs) - 1}")
        layers = range(1, len(self.convs)) if layer is None else [layer]
        options = {i: self._kernel_options(i) for i in layers}
        options = {i: ks for i, ks in options.items() if ks}
        if not options:
            return self._record(before, "none", reason="no layer after the first can change its kernel and fit")
        keys = sorted(options)
        layer = keys[int(rng.integers(len(keys)))]
        kernel = options[layer][int(rng.integers(len(options[layer])))]
        old = self.convs[layer]
        old_kernel = old.kernel_size[0]
        new = nn.Conv2d(old.in_channels, old.out_channels, kernel, stride=old.stride).to(
            old.weight.device, old.weight.dtype
        )
        with torch.no_grad():
            new.weight.copy_(_resize_kernel(old.weight, kernel))
            new.bias.copy_(old.bias)
        self.convs[layer] = new
        return self._record(before, "change_kernel", layer=layer, kernel=[old_kernel, kernel])

    def _kernel_options(self, layer: int) -> list[int]:
        """The kernel sizes layer ``layer`` may move to with the output still non-empty."""
        options = []
        for k in KERNEL_CHOICES:
            kernels = self.kernels
            if k != kernels[layer] and k >= self.strides[layer]:  # a kernel below its stride skips pixels
                kernels[layer] = k
                if _fits(self.input_hw, kernels, self.strides):
                    options.append(k)
        return options


def _resize_kernel(weight: torch.Tensor, kernel: int) -> torch.Tensor:
    """``weight`` (out, in, k, k) as (out, in, kernel, kernel): centre crop or zero pad at offset ``|dk| // 2``."""
    k = weight.shape[-1]
    new = weight.new_zeros((*weight.shape[:2], kernel, kernel))
    if kernel >= k:
        o = (kernel - k) // 2
        new[..., o : o + k, o : o + k] = weight
    else:
        o = (k - kernel) // 2
        new.copy_(weight[..., o : o + kernel, o : o + kernel])
    return new


def _grow_conv(old: nn.Conv2d, extra_out: int, extra_in: int, scale: float, generator: torch.Generator) -> nn.Conv2d:
    """A copy of ``old`` with more filters/input channels: the old block copied, new entries ~ N(0, scale^2), new
    biases 0."""
    w = old.weight
    new = nn.Conv2d(old.in_channels + extra_in, old.out_channels + extra_out, old.kernel_size, stride=old.stride)
    new = new.to(w.device, w.dtype)
    with torch.no_grad():
        new.weight.copy_(torch.randn(new.weight.shape, generator=generator, dtype=w.dtype).to(w.device) * scale)
        new.weight[: old.out_channels, : old.in_channels].copy_(w)
        new.bias.zero_()
        new.bias[: old.out_channels].copy_(old.bias)
    return new


def adapt_linear_input(
    layer: nn.Linear, new_in_features: int, generator: torch.Generator | None, scale: float = NEW_WEIGHT_SCALE
) -> nn.Linear:
    """A copy of ``layer`` (of its class, on its device) taking ``new_in_features`` inputs: the head's first
    layer after a torso mutation changed :attr:`EvolvableCNN.out_features`.

    The first ``min(old, new)`` input columns and the bias are copied exactly; new columns are N(0, ``scale``^2).
    For a :class:`~autorl_gym.networks.NoisyLinear` the ``weight_sigma`` columns and ``bias_sigma`` are copied
    too and new sigma columns are ``noisy_std / sqrt(new_in_features)``; the copy's noise is off. The copy is
    new even when the size is unchanged (rebuild the optimiser either way).
    """
    if new_in_features < 1:
        raise ValueError(f"invalid new_in_features={new_in_features}: must be >= 1")
    w = layer.weight
    keep = min(layer.in_features, new_in_features)
    if isinstance(layer, NoisyLinear):
        new = NoisyLinear(new_in_features, layer.out_features, layer.noisy_std).to(w.device, w.dtype)
        with torch.no_grad():
            new.weight_sigma[:, :keep].copy_(layer.weight_sigma[:, :keep])
            new.bias_sigma.copy_(layer.bias_sigma)
    else:
        new = nn.Linear(new_in_features, layer.out_features).to(w.device, w.dtype)
    with torch.no_grad():
        new.weight.copy_(torch.randn(new.weight.shape, generator=generator, dtype=w.dtype).to(w.device) * scale)
        new.weight[:, :keep].copy_(w[:, :keep])
        new.bias.copy_(layer.bias)
    return new


def _validate(
    in_channels: int,
    input_hw: Sequence[int],
    channels: list[int],
    kernels: list[int],
    strides: list[int],
    activation: str,
    max_conv_layers: int,
    max_channels: int,
) -> None:
    """One clear ValueError naming the first bad setting."""
    if activation not in ACTIVATION_FNS:
        raise ValueError(f"invalid activation={activation!r}: must be one of {tuple(ACTIVATION_FNS)}")
    if in_channels < 1:
        raise ValueError(f"invalid in_channels={in_channels}: must be >= 1")
    if len(input_hw) != 2 or min(int(n) for n in input_hw) < 1:
        raise ValueError(f"invalid input_hw={list(input_hw)}: must be (height, width), both >= 1")
    check_layers(channels, kernels, strides, max_conv_layers, max_channels)
    sizes = spatial_sizes(input_hw, kernels, strides)
    if len(sizes) <= len(kernels):
        i = len(sizes) - 1
        trace = " -> ".join(f"{h}x{w}" for h, w in sizes)
        raise ValueError(
            f"input_hw={list(input_hw)} too small for kernels={kernels}, strides={strides}: the size goes "
            f"{trace}, smaller than layer {i}'s kernel {kernels[i]} (no output pixel)"
        )


def check_layers(
    channels: Sequence[int], kernels: Sequence[int], strides: Sequence[int], max_conv_layers: int, max_channels: int
) -> None:
    """The rules on a torso's layers that do not depend on the input size (the config checks them before a task
    is known); one clear ValueError naming the first bad setting."""
    channels, kernels, strides = list(channels), list(kernels), list(strides)
    if not 1 <= max_conv_layers <= len(STRIDE_TABLE):
        raise ValueError(f"invalid max_conv_layers={max_conv_layers}: must be 1 to {len(STRIDE_TABLE)}")
    if max_channels < 1:
        raise ValueError(f"invalid max_channels={max_channels}: must be >= 1")
    if not 1 <= len(channels) <= max_conv_layers:
        raise ValueError(
            f"invalid depth={len(channels)} (channels={channels}): must be 1 to {max_conv_layers} layers "
            f"(max_conv_layers={max_conv_layers})"
        )
    if len(kernels) != len(channels) or len(strides) != len(channels):
        raise ValueError(f"channels={channels}, kernels={kernels} and strides={strides} must have one entry per layer")
    if not all(1 <= c <= max_channels for c in channels):
        raise ValueError(f"invalid channels={channels}: each must be 1 to {max_channels} (max_channels)")
    for i, k in enumerate(kernels):
        if k not in KERNEL_CHOICES and not (i == 0 and k == START_KERNEL):
            raise ValueError(
                f"invalid kernels={kernels}: kernel {k} at layer {i}; each must be 3, 4 or 5 (8 for layer 0)"
            )
    allowed = (*STRIDE_CHOICES, STRIDE_PRODUCT) if len(strides) == 1 else STRIDE_CHOICES
    if not all(s in allowed for s in strides):
        raise ValueError(f"invalid strides={strides}: each must be 1, 2 or 4 (8 only for a single layer)")
    if math.prod(strides) != STRIDE_PRODUCT:
        raise ValueError(
            f"invalid strides={strides}: the product must be {STRIDE_PRODUCT} (the paper's 'in sum 8'), "
            f"got {math.prod(strides)}"
        )
