"""The tanh MLP of the learned controllers (:class:`~agents.slot_policy.SlotPolicy`,
:class:`~agents.flat_policy.LearnedMutationPolicy`): built from a generator, its shapes computed, its forward pass."""

from __future__ import annotations

import math

import torch
from torch import nn


def tanh_mlp(
    n_in: int, hidden_sizes: tuple[int, ...], n_out: int, generator: torch.Generator
) -> tuple[nn.ModuleList, nn.Linear]:
    """The hidden layers and output layer of a learned controller's tanh MLP, drawn from ``generator``.

    Hidden layers: uniform in +-1/sqrt(fan-in), zero biases; the output layer starts near zero, so an untrained
    controller is close to uniform (SEARL's default). ``skip_init``: torch's global RNG is left untouched.
    """
    sizes = [n_in, *hidden_sizes]
    hidden = nn.ModuleList(nn.utils.skip_init(nn.Linear, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
    out = nn.utils.skip_init(nn.Linear, sizes[-1], n_out)
    with torch.no_grad():
        for layer in hidden:
            bound = 1.0 / math.sqrt(layer.in_features)
            layer.weight.uniform_(-bound, bound, generator=generator)
            layer.bias.zero_()
        out.weight.uniform_(-0.01, 0.01, generator=generator)
        out.bias.zero_()
    return hidden, out


def tanh_mlp_shapes(n_in: int, hidden_sizes: list[int], n_out: int) -> dict[str, list[int]]:
    """The ``state_dict`` shapes of a :func:`tanh_mlp` held as ``hidden`` and ``out``, computed (nothing built)."""
    sizes, shapes = [n_in, *hidden_sizes], {}
    for i, (fan_in, units) in enumerate(zip(sizes[:-1], sizes[1:])):
        shapes[f"hidden.{i}.weight"], shapes[f"hidden.{i}.bias"] = [units, fan_in], [units]
    shapes["out.weight"], shapes["out.bias"] = [n_out, sizes[-1]], [n_out]
    return shapes


def tanh_mlp_forward(hidden: nn.ModuleList, out: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    for layer in hidden:
        x = torch.tanh(layer(x))
    return out(x)
