"""The evolvable multi-layer perceptron: a network whose shape is state.

An :class:`EvolvableMLP` can grow (``add_layer``, ``add_nodes``) and switch its
hidden activation (``set_activation``) in place. Growth never touches an
existing weight: new rows/columns are appended, and they start small so that
the network computes almost the same function as before (exactly the same
function for ``add_layer(init="identity")`` with relu and no LayerNorm).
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
        self.hidden = nn.ModuleList()
        self.norms = nn.ModuleList()
        width = self.in_dim
        for size in hidden_sizes:
            self.hidden.append(init_linear_(nn.Linear(width, size), generator))
            self.norms.append(nn.LayerNorm(size) if self.layer_norm else nn.Identity())
            width = size
        self.out = init_linear_(nn.Linear(width, self.out_dim), generator)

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
        }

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
        LayerNorm (relu is idempotent on the previous layer's output).
        """
        if not self.can_add_layer():
            raise ValueError(f"cannot add a layer: already {len(self.hidden)} layers (max_layers={self.max_layers})")
        if init not in ("fresh", "identity"):
            raise ValueError(f"invalid init={init!r}: must be 'fresh' or 'identity'")
        size = self.hidden[-1].out_features
        ref = self.out.weight
        layer = nn.Linear(size, size)  # initialised on the CPU, where the generator lives
        if init == "fresh":
            init_linear_(layer, generator)
        else:
            with torch.no_grad():
                layer.weight.copy_(torch.eye(size))
                layer.bias.zero_()
        self.hidden.append(layer.to(device=ref.device, dtype=ref.dtype))
        self.norms.append(nn.LayerNorm(size).to(ref.device, ref.dtype) if self.layer_norm else nn.Identity())

    def add_nodes(self, layer: int, n: int, scale: float = 0.01, generator: torch.Generator | None = None) -> None:
        """Add ``n`` units to hidden layer ``layer``, keeping every existing weight.

        The new units' incoming weights and the new outgoing columns are drawn
        from N(0, ``scale``^2), their biases are zero, their LayerNorm gain 1 and
        shift 0. The output then moves by far less than its own scale (with
        LayerNorm, the layer's normalisation statistics shift a little too).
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


def _grow_linear(
    old: nn.Linear, extra_out: int, extra_in: int, scale: float, generator: torch.Generator | None
) -> nn.Linear:
    """A larger copy of ``old``: the old block is copied, new rows/columns ~ N(0, scale^2), new biases 0."""
    w = old.weight
    new = nn.Linear(old.in_features + extra_in, old.out_features + extra_out).to(w.device, w.dtype)
    with torch.no_grad():
        noise = torch.randn(new.weight.shape, generator=generator, dtype=w.dtype).to(w.device) * scale
        new.weight.copy_(noise)
        new.weight[: old.out_features, : old.in_features].copy_(w)
        new.bias.zero_()
        new.bias[: old.out_features].copy_(old.bias)
    return new
