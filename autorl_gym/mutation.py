"""SEARL's mutation operators (paper appendix A); each returns a record of what it did.

Operator codes are the meta-environment's action values and never change:
0 ``noop``, 1 ``gaussian``, 2 ``activation``, 3 ``architecture``,
4 ``hyperparameter``. A record is a JSON-friendly dict
``{"operator": name, "code": int, "argument": {...}}``.

Each operator draws its argument from SEARL's generator (which rate, how many nodes, which activation), unless the
caller names it (:func:`operator_arguments`: the argument actions of the meta-environment,
``RunConfig.argument_actions``); a named argument is applied as it is and the record says so (``"chosen": true``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from autorl_gym.algorithms.base import Agent
from autorl_gym.config import ACTIVATIONS, OPERATORS, MutationConfig

OPERATOR_CODES: dict[str, int] = {name: code for code, name in enumerate(OPERATORS)}


def _record(operator: str, /, **argument: Any) -> dict[str, Any]:
    return {"operator": operator, "code": OPERATOR_CODES[operator], "argument": argument}


def _torch_generator(rng: np.random.Generator) -> torch.Generator:
    return torch.Generator().manual_seed(int(rng.integers(2**62)))


GAUSSIAN_STRENGTHS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)
"""The strengths an argument action may give the gaussian operator: multiples of its noise's stds
(``gaussian_std``, ``super_mutation_std``)."""


def operator_arguments(learning_rates: tuple[str, ...], cfg: MutationConfig) -> dict[str, tuple[Any, ...]]:
    """The arguments an action may name for each operator, in order (argument bin ``b >= 1`` names entry
    ``(b - 1) % len``; bin 0 keeps SEARL's random draw).

    :param learning_rates: the algorithm's learning rates (``Algorithm.learning_rates``).
    :param cfg: the members' mutation settings (``Algorithm.mutation_cfg``: DQN grows by its own node counts).
    :returns: ``noop``: none; ``gaussian``: a strength of :data:`GAUSSIAN_STRENGTHS`; ``activation``: the activation
        every network switches to; ``architecture``: ``"add_layer"`` or a node count of ``new_node_choices``
        (added to a hidden layer with room, drawn); ``hyperparameter``: ``(rate, factor)``, a learning rate and a
        factor of ``lr_factors``.
    """
    return {
        "noop": (),
        "gaussian": GAUSSIAN_STRENGTHS,
        "activation": ACTIVATIONS,
        "architecture": ("add_layer", *(int(n) for n in cfg.new_node_choices)),
        "hyperparameter": tuple((rate, float(f)) for rate in learning_rates for f in cfg.lr_factors),
    }


def argument_bins(arguments: dict[str, tuple[Any, ...]]) -> int:
    """How many values an action's argument takes: bin 0 (SEARL's draw) and one per argument of the operator that
    has the most.

    :param arguments: each operator's arguments (:func:`operator_arguments`).
    """
    return 1 + max(len(values) for values in arguments.values())


def mutate_noop(agent: Agent, rng: np.random.Generator, cfg: MutationConfig, argument: Any = None) -> dict[str, Any]:
    """Change nothing: the member just trains longer with its current settings."""
    return _record("noop")


def mutate_gaussian(
    agent: Agent, rng: np.random.Generator, cfg: MutationConfig, argument: float | None = None
) -> dict[str, Any]:
    """Perturb a subset of the ACTOR's weight matrices (ERL, Khadka & Tumer 2018, Algorithm 3); for DQN, of every
    stream's (``agent.gaussian_networks``; a noisy layer's means, not its noise scales). A SAC actor's output layer
    holds the mean and the ``log_std`` rows: the entries fall on both (docs/algorithms.md, SAC).

    As the original code: ``k`` of the ``L`` weight matrices (not biases, not LayerNorm),
    ``k`` uniform in ``1..L``, are picked without replacement. In each, ``c`` distinct entries are
    drawn, ``c`` uniform in ``1..ceil(gaussian_fraction * size)`` (at least one: an operator that
    may change nothing would cost a controller its choice for nothing). Each entry gets, with
    ``super_mutation_prob``, noise of std ``super_mutation_std * |w|``, with ``reset_prob`` a fresh
    N(0, 1) value, otherwise noise of std ``gaussian_std * |w|``; results are clipped to
    +-``weight_clip``. ``argument``: a strength that multiplies both stds (the matrices and entries are drawn as
    ever).
    """
    strength = 1.0 if argument is None else float(argument)
    # x 1.0 is exact: without an argument these are SEARL's stds, and its arithmetic is unchanged
    super_std, regular_std = strength * cfg.super_mutation_std, strength * cfg.gaussian_std
    matrices = [layer.weight for net in agent.gaussian_networks for layer in (*net.hidden, net.out)]
    how_many = int(rng.integers(1, len(matrices) + 1))
    chosen = sorted(int(k) for k in rng.choice(len(matrices), size=how_many, replace=False))
    entries = 0
    with torch.no_grad():
        for k in chosen:
            weight = matrices[k]
            flat = weight.detach().cpu().numpy().reshape(-1).copy()
            count = int(rng.integers(1, math.ceil(cfg.gaussian_fraction * flat.size) + 1))
            idx = rng.choice(flat.size, size=count, replace=False)
            kind = rng.random(count)
            normal = rng.standard_normal(count)
            w = flat[idx]
            super_mut = kind < cfg.super_mutation_prob
            reset = (~super_mut) & (kind < cfg.super_mutation_prob + cfg.reset_prob)
            regular = ~(super_mut | reset)
            w = np.where(super_mut, w + normal * super_std * np.abs(w), w)
            w = np.where(reset, normal, w)
            w = np.where(regular, w + normal * regular_std * np.abs(w), w)
            flat[idx] = np.clip(w, -cfg.weight_clip, cfg.weight_clip)
            weight.copy_(torch.from_numpy(flat.reshape(weight.shape)).to(weight.device, weight.dtype))
            entries += count
    if argument is not None:
        return _record("gaussian", matrices=chosen, entries=entries, strength=strength, chosen=True)
    return _record("gaussian", matrices=chosen, entries=entries)


def mutate_activation(
    agent: Agent, rng: np.random.Generator, cfg: MutationConfig, argument: str | None = None
) -> dict[str, Any]:
    """Switch to a different activation: each TD3 network (actor, critic_1, critic_2) draws its own; a DQN agent
    draws one for its whole Q-function (every stream and a pixel agent's torso: ``SHARED_ACTIVATION``), as the
    original code. ``argument``: the activation every network switches to (one that has it keeps it)."""
    changes = {}
    torso = getattr(agent, "torso", None)  # a pixel DQN's convolutional torso switches too
    nets = {**agent.networks, **({"cnn": torso} if torso is not None else {})}
    if argument is not None:
        for name, net in nets.items():
            net.set_activation(argument)
            changes[name] = argument
        return _record("activation", **changes, chosen=True)
    shared = None
    for name, net in nets.items():
        if shared is None or not agent.SHARED_ACTIVATION:
            choices = [a for a in ACTIVATIONS if a != net.activation]
            shared = choices[int(rng.integers(len(choices)))]
        net.set_activation(shared)
        changes[name] = shared
    return _record("activation", **changes)


PIXEL_ARCHITECTURE_CHANGES: tuple[tuple[str, float], ...] = (
    ("add_layer", 0.10),
    ("cnn_add_layer", 0.10),
    ("cnn_change_kernel", 0.10),
    ("cnn_add_channels", 0.35),
    ("add_nodes", 0.35),
)
"""For a pixel DQN, what the architecture operator changes and how often (the original code's split): a new MLP
layer, a new conv layer, another kernel size, more channels, more MLP nodes."""
PIXEL_FALLBACK: tuple[str, ...] = ("cnn_add_channels", "add_nodes", "add_layer", "cnn_change_kernel", "cnn_add_layer")
"""Where the drawn change cannot apply (a cap, or no room in the input), the others in this order: more channels
first, as the original code falls back to adding channels."""


def _grow_head(
    agent: Agent,
    rng: np.random.Generator,
    cfg: MutationConfig,
    want_layer: bool | None = None,
    nodes: int | None = None,
) -> dict[str, Any]:
    """Grow every MLP of ``agent`` alike: a new layer where ``want_layer`` (``None``: drawn with
    ``new_layer_prob``) or where no layer has room, else more nodes (``nodes``, or drawn from
    ``new_node_choices``; a new layer at the layer cap); ``change: "none"`` only at every cap."""
    nets = list(agent.networks.values())
    actor = agent.policy_net
    generator = _torch_generator(rng)
    if want_layer is None:
        want_layer = bool(rng.random() < cfg.new_layer_prob)
    with_room = [i for i in range(len(actor.hidden)) if actor.room(i) > 0]
    if actor.can_add_layer() and (want_layer or not with_room):
        for net in nets:
            net.add_layer(init=cfg.new_layer_init, generator=generator)
        return {"change": "add_layer", "layer": len(actor.hidden) - 1, "size": actor.hidden_sizes[-1]}
    if not with_room:
        return {"change": "none", "reason": "at max_layers and max_units"}
    layer = with_room[int(rng.integers(len(with_room)))]
    if nodes is None:
        nodes = int(cfg.new_node_choices[int(rng.integers(len(cfg.new_node_choices)))])
    nodes = min(nodes, actor.room(layer))
    for net in nets:
        net.add_nodes(layer, nodes, scale=cfg.new_weight_scale, generator=generator)
    return {"change": "add_nodes", "layer": layer, "nodes": nodes}


def _pixel_change(agent: Agent, change: str, rng: np.random.Generator, cfg: MutationConfig) -> dict[str, Any]:
    if change.startswith("cnn_"):
        return agent.mutate_torso(rng, change.removeprefix("cnn_"))
    return _grow_head(agent, rng, cfg, want_layer=change == "add_layer")


def mutate_architecture(
    agent: Agent, rng: np.random.Generator, cfg: MutationConfig, argument: str | int | None = None
) -> dict[str, Any]:
    """Grow actor and critics the same way: a new layer (p=``new_layer_prob``) or more nodes; a pixel DQN draws
    from :data:`PIXEL_ARCHITECTURE_CHANGES` (its convolutional torso or its MLP head, see
    ``DQNAgent.mutate_torso``).

    A new layer copies the last hidden layer's size and is appended after it.
    Otherwise a hidden layer with room under the cap gains 16, 32 or 64 nodes
    (``new_node_choices``; fewer if the cap is closer). At the layer cap, nodes
    are added instead; a pixel DQN's change that cannot apply falls back to the
    others (:data:`PIXEL_FALLBACK`, each refusal listed under ``refused``). Only at
    every cap does the record say ``change: "none"``. ``argument``: ``"add_layer"`` or a node count, applied to the
    MLPs (a pixel agent's torso is left as it is).
    """
    if argument is not None:
        want_layer = argument == "add_layer"
        grown = _grow_head(agent, rng, cfg, want_layer=want_layer, nodes=None if want_layer else int(argument))
        return _record("architecture", **grown, chosen=True)
    if getattr(agent, "torso", None) is None:
        return _record("architecture", **_grow_head(agent, rng, cfg))
    u = rng.random()
    bounds = np.cumsum([share for _, share in PIXEL_ARCHITECTURE_CHANGES])
    drawn = PIXEL_ARCHITECTURE_CHANGES[min(int(np.searchsorted(bounds, u, side="right")), len(bounds) - 1)][0]
    refused = []
    for change in (drawn, *(c for c in PIXEL_FALLBACK if c != drawn)):
        record = _pixel_change(agent, change, rng, cfg)
        if not record["change"].endswith("none"):
            return _record("architecture", **record, **({"refused": refused} if refused else {}))
        refused.append({"change": change, "reason": record["reason"]})
    return _record("architecture", change="none", reason="at every cap of the torso and the head", refused=refused)


def mutate_hyperparameter(
    agent: Agent, rng: np.random.Generator, cfg: MutationConfig, argument: tuple[str, float] | None = None
) -> dict[str, Any]:
    """Multiply the actor or the critic learning rate (50/50; DQN: its one rate) by 0.8 or 1.2, clipped to
    [lr_min, lr_max]. ``argument``: ``(rate, factor)``, the rate and the factor."""
    if argument is not None:
        name, factor = argument[0], float(argument[1])
    else:
        names = agent.LEARNING_RATES  # TD3: actor or critic; DQN: its one Q-network rate
        name = names[int(rng.integers(len(names)))]
        factor = float(cfg.lr_factors[int(rng.integers(len(cfg.lr_factors)))])
    old = getattr(agent, name)
    new = float(np.clip(old * factor, cfg.lr_min, cfg.lr_max))
    setattr(agent, name, new)
    if argument is not None:
        return _record("hyperparameter", name=name, factor=factor, old=old, new=new, chosen=True)
    return _record("hyperparameter", name=name, factor=factor, old=old, new=new)


MUTATIONS: tuple[Callable[..., dict[str, Any]], ...] = (
    mutate_noop,
    mutate_gaussian,
    mutate_activation,
    mutate_architecture,
    mutate_hyperparameter,
)


def mutate(agent: Agent, code: int, rng: np.random.Generator, cfg: MutationConfig, choice: int = 0) -> dict[str, Any]:
    """Apply the operator with action value ``code`` to ``agent`` in place and return its record.

    :param agent: the member's agent.
    :param code: the operator's code (0-4).
    :param rng: SEARL's mutation generator (the operator's random draws).
    :param cfg: the members' mutation settings.
    :param choice: the action's argument bin: 0 draws the argument as SEARL does; ``b >= 1`` names entry
        ``(b - 1) % n`` of the operator's :func:`operator_arguments` (``noop`` takes none and ignores it).
    """
    if not 0 <= int(code) < len(MUTATIONS):
        raise ValueError(f"invalid operator code {code!r}: must be 0..{len(MUTATIONS) - 1} ({', '.join(OPERATORS)})")
    if int(choice) < 0:
        raise ValueError(f"invalid argument bin {choice!r}: must be >= 0 (0: SEARL's random draw)")
    values = operator_arguments(tuple(agent.LEARNING_RATES), cfg)[OPERATORS[int(code)]] if choice else ()
    argument = values[(int(choice) - 1) % len(values)] if values else None
    return MUTATIONS[int(code)](agent, rng, cfg, argument)
