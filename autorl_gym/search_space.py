"""The hyperparameter spaces of the paper's appendix D, and drawing a configuration from one.

=============  ===================================  ===================================
parameter      PBT (and ``init_hyperparameters``     random search
               ``="random"``, appendix E)
=============  ===================================  ===================================
learning rate  log-uniform in [1e-5, 5e-3]           log-uniform in [1e-5, 5e-3]
activation     relu, tanh, elu                       relu, tanh, elu
layers         1 or 2                                1, 2 or 3
units          128 ... 384 (uniform integers)        64 ... 500 (uniform integers)
=============  ===================================  ===================================

Actor and critic draw their
learning rates independently; every hidden layer draws its own size; the run's caps (``max_layers``,
``max_units``, ``lr_min``, ``lr_max``) bound every range. A search (random search, TPE) also draws every other
learning rate SEARL's hyperparameter operator mutates (:func:`other_learning_rates`: SAC's entropy coefficient's
``alpha_lr``), each on its own from the same log-uniform range.

Random search for DQN (Rainbow) draws from the paper's appendix-I table instead: the same learning rates and
activations, an MLP head of 1-3 layers of 64-384 units (:data:`DQN_RANDOM_SEARCH_SPACE`) and, on pixel tasks, a
CNN torso (:data:`DQN_CNN_SPACE`) of 1-3 layers of 64-384 channels (capped by ``max_channels``), strides in
{1, 2, 4} whose product is 8 (a single layer has 8) and kernels in {3, 4, 5} no smaller than their layer's stride
(a single layer's is 8), so that every layer's windows cover its input: a kernel smaller than its stride skips
pixels between windows, and a 1-layer torso of stride 8 with a kernel of at most 5 would see 35 % of the screen.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from autorl_gym.cnn import KERNEL_CHOICES, START_KERNEL, STRIDE_CHOICES, STRIDE_PRODUCT
from autorl_gym.config import ACTIVATIONS, SEARLConfig


@dataclass(frozen=True)
class SearchSpace:
    """Ranges of the architecture and learning rates (inclusive)."""

    layers: tuple[int, int]
    units: tuple[int, int]
    lr: tuple[float, float] = (1e-5, 5e-3)
    activations: tuple[str, ...] = ACTIVATIONS


PBT_SPACE = SearchSpace(layers=(1, 2), units=(128, 384))
"""The PBT column of the paper's appendix D: where PBT and ``init_hyperparameters="random"`` start."""
RANDOM_SEARCH_SPACE = SearchSpace(layers=(1, 3), units=(64, 500))
"""The random-search column of the paper's appendix D (wider: its configurations never change)."""
DQN_RANDOM_SEARCH_SPACE = SearchSpace(layers=(1, 3), units=(64, 384))
"""Random search for DQN, the MLP part of the paper's appendix-I table."""


@dataclass(frozen=True)
class CNNSearchSpace:
    """Ranges of a convolutional torso (inclusive): depth, channels of each layer, kernel sizes."""

    layers: tuple[int, int] = (1, 3)
    channels: tuple[int, int] = (64, 384)
    kernels: tuple[int, ...] = KERNEL_CHOICES


DQN_CNN_SPACE = CNNSearchSpace()
"""Random search for DQN on pixels, the CNN part of the paper's appendix-I table."""


def stride_choices(layers: int) -> list[tuple[int, ...]]:
    """Every stride sequence of ``layers`` layers the torso allows: each in {1, 2, 4}, product 8 (``(8,)`` for one
    layer), in lexicographic order."""
    if layers == 1:
        return [(STRIDE_PRODUCT,)]
    return [s for s in itertools.product(STRIDE_CHOICES, repeat=layers) if math.prod(s) == STRIDE_PRODUCT]


def kernel_choices(space: CNNSearchSpace, stride: int) -> list[int]:
    """The kernels of ``space`` a layer of ``stride`` may have: those at least as large as the stride (its
    windows then leave no pixel between them); a stride larger than every kernel of the space (a single layer's
    8) gets the 8x8 start kernel."""
    fitting = [int(k) for k in space.kernels if k >= stride]
    return fitting or [START_KERNEL]


class _Draws:
    """An Optuna trial's ``suggest_int``/``suggest_categorical`` answered from a numpy generator: one uniform integer
    per draw, so that :func:`sample_cnn` and :func:`suggest_cnn` are one procedure."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def suggest_int(self, name: str, low: int, high: int) -> int:
        return int(self.rng.integers(low, high + 1))

    def suggest_categorical(self, name: str, choices: list) -> Any:
        return choices[int(self.rng.integers(len(choices)))]


def suggest_cnn(space: CNNSearchSpace, trial: Any, cfg: SEARLConfig) -> dict[str, Any]:
    """One torso from ``space`` within ``cfg``'s caps (``max_conv_layers``, ``max_channels``), asked of an Optuna
    ``trial`` (``--method tpe`` on pixels): ``cnn_channels``, ``cnn_kernels``, ``cnn_strides``. Asks, in this
    order: the depth (``conv_layers``), each layer's channels, the strides (one categorical per depth over
    :func:`stride_choices`, e.g. ``"2-4"``), each layer's kernel (one categorical per stride over
    :func:`kernel_choices`): every layer's kernel covers its stride."""
    p = cfg.population
    layers = trial.suggest_int("conv_layers", space.layers[0], min(space.layers[1], p.max_conv_layers))
    high = min(space.channels[1], p.max_channels)
    low = min(space.channels[0], high)
    channels = [trial.suggest_int(f"channels_{i}", low, high) for i in range(layers)]
    options = ["-".join(map(str, s)) for s in stride_choices(layers)]
    strides = [int(s) for s in trial.suggest_categorical(f"strides_{layers}", options).split("-")]
    kernels = [
        int(trial.suggest_categorical(f"kernel_{i}_stride_{stride}", kernel_choices(space, stride)))
        for i, stride in enumerate(strides)
    ]
    return {"cnn_channels": channels, "cnn_kernels": kernels, "cnn_strides": strides}


def sample_cnn(space: CNNSearchSpace, rng: np.random.Generator, cfg: SEARLConfig) -> dict[str, Any]:
    """:func:`suggest_cnn`'s torso drawn from ``rng`` (random search): each draw uniform among its choices."""
    return suggest_cnn(space, _Draws(rng), cfg)


def space_bounds(space: SearchSpace, cfg: SEARLConfig) -> tuple[tuple[int, int], tuple[int, int], tuple[float, float]]:
    """``space``'s ranges of depth, units per layer and learning rate within ``cfg``'s caps (inclusive)."""
    p, m = cfg.population, cfg.mutation
    high = min(space.units[1], p.max_units)
    layers = (space.layers[0], min(space.layers[1], p.max_layers))
    return layers, (min(space.units[0], high), high), (max(space.lr[0], m.lr_min), min(space.lr[1], m.lr_max))


SEARCHED_RATES = ("actor_lr", "critic_lr")
"""The learning rates every configuration draws (DQN's one rate ``lr`` starts as ``actor_lr``)."""


def other_learning_rates(learning_rates: Sequence[str]) -> tuple[str, ...]:
    """The learning rates of an algorithm (``Algorithm.learning_rates``: those SEARL's hyperparameter operator
    mutates) that a search draws beyond :data:`SEARCHED_RATES`, in their order: SAC's ``alpha_lr``; none for TD3
    and DQN. Each is the start value of the config field of its name (``sac.alpha_lr``)."""
    return tuple(name for name in learning_rates if name not in (*SEARCHED_RATES, "lr"))


def suggest_hyperparameters(
    space: SearchSpace, trial: Any, cfg: SEARLConfig, other_rates: Sequence[str] = ()
) -> dict[str, Any]:
    """:func:`sample_hyperparameters`'s configuration, asked of an Optuna ``trial`` (``--method tpe``): the same
    space, depth, units per layer, both learning rates (log-uniform), the activation and then each of
    ``other_rates`` (log-uniform in the same range)."""
    (l_low, l_high), (u_low, u_high), (lr_low, lr_high) = space_bounds(space, cfg)
    layers = trial.suggest_int("layers", l_low, l_high)
    sizes = [trial.suggest_int(f"units_{i}", u_low, u_high) for i in range(layers)]
    actor_lr = trial.suggest_float("actor_lr", lr_low, lr_high, log=True)
    critic_lr = trial.suggest_float("critic_lr", lr_low, lr_high, log=True)
    activation = trial.suggest_categorical("activation", list(space.activations))
    others = {name: trial.suggest_float(name, lr_low, lr_high, log=True) for name in other_rates}
    return {"hidden_sizes": sizes, "activation": activation, "actor_lr": actor_lr, "critic_lr": critic_lr, **others}


def sample_hyperparameters(
    space: SearchSpace, rng: np.random.Generator, cfg: SEARLConfig, other_rates: Sequence[str] = ()
) -> dict[str, Any]:
    """One configuration from ``space`` within ``cfg``'s caps: ``hidden_sizes``, ``activation``, ``actor_lr``,
    ``critic_lr`` and each of ``other_rates`` (:func:`other_learning_rates`). Draws, in this order: the depth, each
    layer's units, both learning rates, the activation, each other rate (log-uniform in the same range; drawn last,
    so that a configuration without them is drawn as before)."""
    (l_low, l_high), (low, high), (lr_low, lr_high) = space_bounds(space, cfg)
    layers = int(rng.integers(l_low, l_high + 1))
    sizes = [int(rng.integers(low, high + 1)) for _ in range(layers)]
    actor_lr, critic_lr = np.exp(rng.uniform(np.log(lr_low), np.log(lr_high), size=2))
    activation = space.activations[int(rng.integers(len(space.activations)))]
    others = {name: float(np.exp(rng.uniform(np.log(lr_low), np.log(lr_high)))) for name in other_rates}
    return {
        "hidden_sizes": sizes,
        "activation": activation,
        "actor_lr": float(actor_lr),
        "critic_lr": float(critic_lr),
        **others,
    }
