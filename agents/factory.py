"""Controllers by name: :data:`CONTROLLERS` and :func:`make_controller` (what ``ExperimentConfig.controller``
and ``autorl-gym bench-controllers`` name)."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from typing import Any

from agents.bandit import BanditMutationPolicy
from agents.base import DrawnArguments, OperatorView, names_arguments
from agents.fixed import FixedOperatorPolicy
from agents.learned import PACKAGED_LEARNED, learned_names_arguments, load_learned, load_ppo
from agents.pb2 import SKLEARN_MISSING, PB2Policy
from agents.pbt import PBTExplorePolicy
from agents.sb3 import SB3_MISSING, saved_sb3_policy
from agents.uniform import UniformMutationPolicy
from autorl_gym import OPERATORS

CONTROLLERS: tuple[str, ...] = (
    "uniform", "pbt", "pb2", "bandit", "bandit-softmax", "bandit-slot", "learned", "ppo", *OPERATORS,
)  # fmt: skip
"""Names :func:`make_controller` knows; an operator name means :class:`FixedOperatorPolicy` (``"noop"``...)."""
ARGUMENT_CONTROLLERS: tuple[str, ...] = ("pb2", "ppo")
"""The controllers that name operators' arguments: they need the meta-env's ``argument_actions=True``."""


def needs_argument_actions(name: str, learned: str | None = None) -> bool:
    """Whether controller ``name`` names operators' arguments, so that it needs a meta-env with
    ``argument_actions=True``: one of :data:`ARGUMENT_CONTROLLERS`, or ``"learned"`` where the saved controller
    (``learned``; ``None``: the packaged one) was trained with them."""
    return name in ARGUMENT_CONTROLLERS or (name == "learned" and learned_names_arguments(learned))


def require_controller_extra(name: str, learned: str | None = None) -> None:
    """One ``ImportError`` naming the extra to install where controller ``name`` needs a library that is missing:
    ``"pb2"`` scikit-learn (the ``pb2`` extra); ``"ppo"``, or ``"learned"`` with a saved SB3 policy (``learned``),
    Stable-Baselines3 (the ``sb3`` extra). Checked before any run starts, not in its first generation."""
    if name == "pb2" and importlib.util.find_spec("sklearn") is None:
        raise ImportError(SKLEARN_MISSING)
    saved = PACKAGED_LEARNED if learned is None else learned
    sb3 = name == "ppo" or (name == "learned" and saved_sb3_policy(saved) is not None)
    if sb3 and importlib.util.find_spec("stable_baselines3") is None:
        raise ImportError(SB3_MISSING)


def make_controller(
    name: str, env: Any, seed: int | None = None, learned: str | None = None, operators: Sequence[str] | None = None
) -> Callable:
    """A fresh controller by name, for ``env``'s spaces.

    :param name: ``"uniform"`` (SEARL), ``"pbt"`` (modified PBT's explore: only selection's copies mutate),
        ``"pb2"`` (PB2's explore: the copies' learning-rate change chosen by a GP bandit; needs argument actions),
        ``"bandit"`` (UCB1, shared statistics), ``"bandit-softmax"``,
        ``"bandit-slot"`` (UCB1 per slot), ``"learned"`` (the packaged controller, or the one saved in
        ``learned``), ``"ppo"`` (the packaged Stable-Baselines3 PPO policy, :data:`~agents.learned.PACKAGED_PPO`:
        names every operator's argument, needs argument actions and the ``sb3`` extra), or an operator name
        (``"noop"``: a plain TD3 population with shared replay).
    :param env: the meta-env the controller will act on.
    :param seed: the controller's seed.
    :param learned: directory of a saved :class:`~agents.slot_policy.SlotPolicy` or :class:`LearnedMutationPolicy`
        (for ``"learned"``; ``None``: the packaged one, :data:`PACKAGED_LEARNED`).
    :param operators: the operators ``"uniform"`` (an ablation), ``"pbt"`` or ``"pb2"`` (explore) draws from;
        ``None`` or all five for the others (and ``"pb2"``'s default, :class:`PB2Policy`'s).
    :raises ValueError: an unknown name, a saved controller that does not fit ``env``, or an operator subset for a
        controller other than ``"uniform"``, ``"pbt"`` and ``"pb2"``.
    """
    if name == "pb2":  # all five (a run's default setting) is PB2's own default, as for the others
        everything = operators is None or set(operators) == set(OPERATORS)
        return PB2Policy(env, seed=seed, operators=None if everything else operators)
    if name == "ppo":
        _no_operators(name, operators)
        return load_ppo(env, seed)
    if name == "learned":  # a saved controller that names arguments acts as it is; one that does not, through SEARL's
        _no_operators(name, operators)
        return load_learned(env, learned, seed)
    if names_arguments(env):
        # argument actions: an operator-only controller names the operators and SEARL draws every argument
        return DrawnArguments(_operator_controller(name, OperatorView(env), seed, learned, operators))
    return _operator_controller(name, env, seed, learned, operators)


def _operator_controller(
    name: str, env: Any, seed: int | None, learned: str | None, operators: Sequence[str] | None
) -> Callable:
    space = env.action_space
    if name == "uniform":
        return UniformMutationPolicy(space, seed=seed, operators=operators)
    if name == "pbt":
        return PBTExplorePolicy(space, seed=seed, operators=operators)
    _no_operators(name, operators)
    if name == "bandit":
        return BanditMutationPolicy(space, method="ucb", seed=seed)
    if name == "bandit-softmax":
        return BanditMutationPolicy(space, method="softmax", seed=seed)
    if name == "bandit-slot":
        return BanditMutationPolicy(space, method="ucb", per_slot=True, seed=seed)
    if name in OPERATORS:
        return FixedOperatorPolicy(space, name)
    raise ValueError(f"unknown controller {name!r}: must be one of {CONTROLLERS}")


def _no_operators(name: str, operators: Sequence[str] | None) -> None:
    """Refuse an operator subset for a controller that does not draw from one."""
    if operators is not None and set(operators) != set(OPERATORS):
        raise ValueError(
            f"operators={list(operators)!r} restricts the 'uniform', 'pbt' and 'pb2' controllers only, not {name!r}"
        )
