"""The evolvable multi-layer perceptron: a network whose shape is state.

An :class:`EvolvableMLP` can grow (``add_layer``, ``add_nodes``) and switch its
hidden activation (``set_activation``) in place. Growth never touches an
existing weight: new rows/columns are appended, and they start small so that
the network computes almost the same function as before (exactly the same
function for ``add_layer(init="identity")`` with relu and no LayerNorm).

With ``noisy=True`` every hidden layer and the output layer is a
:class:`NoisyLinear` (NoisyNet, for DQN's exploration); growth keeps its noise
scales as well as its weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

ACTIVATION_FNS = {"relu": nn.functional.relu, "elu": nn.functional.elu, "tanh": torch.tanh}
ACTIVATION_IDS = {name: i for i, name in enumerate(ACTIVATION_FNS)}


def init_linear_(layer: nn.Linear, generator: torch.Generator | None) -> nn.Linear:
    """PyTorch's default ``nn.Linear`` init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), from ``generator``."""
    bound = 1.0 / math.sqrt(layer.in_features)
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=generator)
        layer.bias.uniform_(-bound, bound, generator=generator)
    return layer


def _scale_noise(x: torch.Tensor) -> torch.Tensor:
    """NoisyNet's ``f(x) = sign(x) sqrt(|x|)``."""
    return x.sign() * x.abs().sqrt()


def _draw_device(generator: torch.Generator | None) -> torch.device:
    """Where ``generator`` draws (noise is drawn there, then moved: the same values on every device)."""
    return generator.device if generator is not None else torch.device("cpu")


class NoisyLinear(nn.Linear):
    """Factorised Gaussian noisy linear layer (NoisyNet, Fortunato et al. 2018).

    ``weight`` and ``bias`` are the means (so everything that reads or perturbs
    an ``nn.Linear``'s ``weight``/``bias`` works unchanged); ``weight_sigma``
    and ``bias_sigma`` are the learned noise scales, initialised to
    ``noisy_std / sqrt(in_features)``. With noise on, the layer computes
    ``x @ (weight + weight_sigma * outer(eps_out, eps_in)).T + bias + bias_sigma * eps_out``
    with ``eps = f(N(0, 1))``, ``f(x) = sign(x) sqrt(|x|)``, from the last
    :meth:`sample_noise`; with noise off (the state after construction and
    :meth:`clear_noise`) it is the plain linear layer of the means, the
    "noise-free" network. The current noise lives in non-persistent buffers: a
    ``state_dict`` holds ``weight``, ``bias``, ``weight_sigma``, ``bias_sigma``.

    The stacked and fused trainer backends (:mod:`autorl_gym.stacking`,
    :mod:`autorl_gym.algorithms.td3.fused`) copy only ``weight`` and ``bias``: they do
    NOT support noisy networks (they would silently train the noise-free means).

    :param noisy_std: ``sigma_0`` of the factorised init.
    """

    def __init__(self, in_features: int, out_features: int, noisy_std: float = 0.5) -> None:
        super().__init__(in_features, out_features)
        self.noisy_std = float(noisy_std)
        sigma = self.noisy_std / math.sqrt(in_features)
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma))
        self.register_buffer("eps_in", torch.zeros(in_features), persistent=False)
        self.register_buffer("eps_out", torch.zeros(out_features), persistent=False)
        self.noise_on = False

    def sample_noise(self, generator: torch.Generator | None) -> None:
        """Draw fresh noise (``in_features`` then ``out_features`` normals, one call) and switch it on."""
        raw = torch.randn(self.in_features + self.out_features, generator=generator, device=_draw_device(generator))
        self.set_noise(_scale_noise(raw.to(self.weight.device, self.weight.dtype)))

    def set_noise(self, eps: torch.Tensor) -> None:
        """Switch noise on with ``eps`` = the already scaled ``f(eps_in)`` followed by ``f(eps_out)``."""
        self.eps_in, self.eps_out = eps[: self.in_features], eps[self.in_features :]
        self.noise_on = True

    def clear_noise(self) -> None:
        """Switch the noise off: the layer computes the plain linear map of its means."""
        if self.noise_on:
            self.eps_in.zero_()
            self.eps_out.zero_()
            self.noise_on = False

    FACTORISED_ROWS = 16
    """Inputs of at most this many rows (acting: one observation) skip forming the noisy weight matrix: ``x @
    weight.T + ((x * eps_in) @ weight_sigma.T) * eps_out``, the same map (equal up to float rounding) at two
    matrix-vector products instead of three passes over ``in x out`` weights (much faster for an Atari head's
    first layer). Larger batches (training) form the matrix: one matmul instead of two."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.noise_on:
            return nn.functional.linear(x, self.weight, self.bias)
        bias = self.bias + self.bias_sigma * self.eps_out
        if x.numel() <= self.FACTORISED_ROWS * self.in_features:
            noise = nn.functional.linear(x * self.eps_in, self.weight_sigma) * self.eps_out
            return nn.functional.linear(x, self.weight, bias) + noise
        weight = self.weight + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        return nn.functional.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, noisy_std={self.noisy_std}"


def mlp_parameter_count(widths: Sequence[int], noisy: bool = False, norm_every_layer: bool = False) -> int:
    """The weights of an MLP of layer widths ``widths`` (input, hidden..., output), counted without building it:
    each linear layer's matrix and bias (twice for a noisy layer: means and noise scales), and with
    ``norm_every_layer`` a LayerNorm's gain and shift for every layer's outputs (an upper bound of the norms)."""
    scale = 2 if noisy else 1
    return sum(scale * (a * b + b) + (2 * b if norm_every_layer else 0) for a, b in zip(widths, widths[1:]))


class EvolvableMLP(nn.Module):
    """MLP ``in -> [Linear -> LayerNorm? -> act] x L -> Linear -> out_act?``.

    :param in_dim: input features.
    :param out_dim: output features.
    :param hidden_sizes: units of each hidden layer.
    :param activation: hidden activation, one of ``relu``, ``elu``, ``tanh``.
    :param layer_norm: LayerNorm after each hidden linear layer.
    :param output_activation: ``None`` or ``"tanh"`` (applied to the output).
    :param max_layers: cap on the number of hidden layers.
    :param max_units: cap on the units of a hidden layer.
    :param generator: torch generator for the initial weights (seeded runs).
    :param noisy: every hidden and the output layer is a :class:`NoisyLinear` (the means are initialised
        exactly as the plain layers, from the same draws of ``generator``).
    :param noisy_std: ``sigma_0`` of the noisy layers' init.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden_sizes: Sequence[int],
        activation: str = "relu",
        layer_norm: bool = True,
        output_activation: str | None = None,
        max_layers: int = 3,
        max_units: int = 500,
        generator: torch.Generator | None = None,
        noisy: bool = False,
        noisy_std: float = 0.5,
    ) -> None:
        super().__init__()
        if activation not in ACTIVATION_FNS:
            raise ValueError(f"invalid activation={activation!r}: must be one of {tuple(ACTIVATION_FNS)}")
        if output_activation not in (None, "tanh"):
            raise ValueError(f"invalid output_activation={output_activation!r}: must be None or 'tanh'")
        if not 1 <= len(hidden_sizes) <= max_layers or not all(1 <= h <= max_units for h in hidden_sizes):
            raise ValueError(
                f"invalid hidden_sizes={list(hidden_sizes)!r}: "
                f"must be 1 to {max_layers} layers of 1 to {max_units} units"
            )
        self.in_dim, self.out_dim = int(in_dim), int(out_dim)
        self.activation = activation
        self.layer_norm = bool(layer_norm)
        self.output_activation = output_activation
        self.max_layers, self.max_units = int(max_layers), int(max_units)
        self.noisy, self.noisy_std = bool(noisy), float(noisy_std)
        self.hidden = nn.ModuleList()
        self.norms = nn.ModuleList()
        width = self.in_dim
        for size in hidden_sizes:
            self.hidden.append(init_linear_(self._new_linear(width, size), generator))
            self.norms.append(nn.LayerNorm(size) if self.layer_norm else nn.Identity())
            width = size
        self.out = init_linear_(self._new_linear(width, self.out_dim), generator)

    def _new_linear(self, in_features: int, out_features: int) -> nn.Linear:
        """A layer of this network's kind (on the CPU, default init; callers set the means)."""
        if self.noisy:
            return NoisyLinear(in_features, out_features, self.noisy_std)
        return nn.Linear(in_features, out_features)

    # ---------------------------------------------------------------- state
    @property
    def hidden_sizes(self) -> list[int]:
        """Current hidden layer sizes."""
        return [layer.out_features for layer in self.hidden]

    def arch(self) -> dict:
        """Everything needed to rebuild this network's shape (weights excluded)."""
        return {
            "in_dim": self.in_dim,
            "out_dim": self.out_dim,
            "hidden_sizes": self.hidden_sizes,
            "activation": self.activation,
            "layer_norm": self.layer_norm,
            "output_activation": self.output_activation,
            "max_layers": self.max_layers,
            "max_units": self.max_units,
            "noisy": self.noisy,
            "noisy_std": self.noisy_std,
        }

    @property
    def linears(self) -> list[nn.Linear]:
        """The linear layers in order: hidden layers, then the output layer."""
        return [*self.hidden, self.out]

    # ---------------------------------------------------------------- noise
    def sample_noise(self, generator: torch.Generator | None) -> None:
        """Fresh NoisyNet noise in every layer, switched on (a no-op when not ``noisy``).

        One ``torch.randn`` call on ``generator``'s device per network: per layer in order (hidden layers,
        then the output layer) ``in_features`` then ``out_features`` normals; moved to the network's device.
        """
        if not self.noisy:
            return
        layers = self.linears
        sizes = [n for layer in layers for n in (layer.in_features, layer.out_features)]
        raw = torch.randn(sum(sizes), generator=generator, device=_draw_device(generator))
        ref = self.out.weight
        eps = _scale_noise(raw.to(ref.device, ref.dtype))
        start = 0
        for layer in layers:
            width = layer.in_features + layer.out_features
            layer.set_noise(eps[start : start + width])
            start += width

    def clear_noise(self) -> None:
        """Switch the noise off in every layer: the network of the means (a no-op when not ``noisy``)."""
        if self.noisy:
            for layer in self.linears:
                layer.clear_noise()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pre_output(x)
        return torch.tanh(x) if self.output_activation == "tanh" else x

    def pre_output(self, x: torch.Tensor) -> torch.Tensor:
        """The output layer's result before the output activation (the actor's pre-tanh values)."""
        act = ACTIVATION_FNS[self.activation]
        for linear, norm in zip(self.hidden, self.norms):
            x = act(norm(linear(x)))
        return self.out(x)

    # ------------------------------------------------------------- mutation
    def set_activation(self, activation: str) -> None:
        """Switch the hidden activation (all hidden layers); weights are unchanged."""
        if activation not in ACTIVATION_FNS:
            raise ValueError(f"invalid activation={activation!r}: must be one of {tuple(ACTIVATION_FNS)}")
        self.activation = activation

    def can_add_layer(self) -> bool:
        return len(self.hidden) < self.max_layers

    def room(self, layer: int) -> int:
        """How many units hidden layer ``layer`` may still gain under the cap."""
        return self.max_units - self.hidden[layer].out_features

    def add_layer(self, init: str = "fresh", generator: torch.Generator | None = None) -> None:
        """Append a hidden layer of the last hidden layer's size after it.

        ``init="fresh"`` initialises it as a new ``nn.Linear`` (the paper);
        ``init="identity"`` sets weight = I and bias = 0 (Net2Net), which keeps
        the function exactly when the activation is relu and there is no
        LayerNorm (relu is idempotent on the previous layer's output). A noisy
        network gets a :class:`NoisyLinear` whose means are set the same way and
        whose sigmas are the fresh ``noisy_std / sqrt(size)``; growth switches
        the whole network's noise off (noise-free until the next ``sample_noise``).
        """
        if not self.can_add_layer():
            raise ValueError(f"cannot add a layer: already {len(self.hidden)} layers (max_layers={self.max_layers})")
        if init not in ("fresh", "identity"):
            raise ValueError(f"invalid init={init!r}: must be 'fresh' or 'identity'")
        size = self.hidden[-1].out_features
        ref = self.out.weight
        layer = self._new_linear(size, size)  # initialised on the CPU, where the generator lives
        if init == "fresh":
            init_linear_(layer, generator)
        else:
            with torch.no_grad():
                layer.weight.copy_(torch.eye(size))
                layer.bias.zero_()
        self.hidden.append(layer.to(device=ref.device, dtype=ref.dtype))
        self.norms.append(nn.LayerNorm(size).to(ref.device, ref.dtype) if self.layer_norm else nn.Identity())
        self.clear_noise()

    def add_nodes(self, layer: int, n: int, scale: float = 0.01, generator: torch.Generator | None = None) -> None:
        """Add ``n`` units to hidden layer ``layer``, keeping every existing weight.

        The new units' incoming weights and the new outgoing columns are drawn
        from N(0, ``scale``^2), their biases are zero, their LayerNorm gain 1 and
        shift 0. The output then moves by far less than its own scale (with
        LayerNorm, the layer's normalisation statistics shift a little too).
        In a noisy network every old sigma is kept and the new sigma entries are
        ``noisy_std / sqrt(new fan_in)``; the network's noise is switched off.
        """
        if not 0 <= layer < len(self.hidden):
            raise ValueError(f"invalid layer={layer}: the network has hidden layers 0..{len(self.hidden) - 1}")
        if n < 1 or n > self.room(layer):
            raise ValueError(
                f"invalid n={n} for layer {layer}: must be 1..{self.room(layer)} (max_units={self.max_units})"
            )
        old = self.hidden[layer]
        grown = _grow_linear(old, extra_out=n, extra_in=0, scale=scale, generator=generator)
        self.hidden[layer] = grown
        if self.layer_norm:
            norm = nn.LayerNorm(grown.out_features).to(old.weight.device, old.weight.dtype)
            with torch.no_grad():
                norm.weight[: old.out_features].copy_(self.norms[layer].weight)
                norm.bias[: old.out_features].copy_(self.norms[layer].bias)
            self.norms[layer] = norm
        if layer + 1 < len(self.hidden):
            self.hidden[layer + 1] = _grow_linear(self.hidden[layer + 1], 0, n, scale, generator)
        else:
            self.out = _grow_linear(self.out, 0, n, scale, generator)
        self.clear_noise()


def _grow_linear(
    old: nn.Linear, extra_out: int, extra_in: int, scale: float, generator: torch.Generator | None
) -> nn.Linear:
    """A larger copy of ``old`` (of its class): the old block is copied, new rows/columns ~ N(0, scale^2), new
    biases 0. For a :class:`NoisyLinear` the old sigma blocks are copied too, new sigmas are ``noisy_std /
    sqrt(new fan_in)``; the copy's noise is off."""
    w = old.weight
    in_features, out_features = old.in_features + extra_in, old.out_features + extra_out
    if isinstance(old, NoisyLinear):
        new = NoisyLinear(in_features, out_features, old.noisy_std).to(w.device, w.dtype)
        with torch.no_grad():
            new.weight_sigma[: old.out_features, : old.in_features].copy_(old.weight_sigma)
            new.bias_sigma[: old.out_features].copy_(old.bias_sigma)
    else:
        new = nn.Linear(in_features, out_features).to(w.device, w.dtype)
    with torch.no_grad():
        noise = torch.randn(new.weight.shape, generator=generator, dtype=w.dtype).to(w.device) * scale
        new.weight.copy_(noise)
        new.weight[: old.out_features, : old.in_features].copy_(w)
        new.bias.zero_()
        new.bias[: old.out_features].copy_(old.bias)
    return new
