"""How a benchmark builds a controller that is not a name: picklable factories and ``module:factory`` targets."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agents import PB2Policy, learned_names_arguments, load_learned, make_controller

ControllerFactory = Callable[[Any, int], Callable]
"""``factory(env, seed) -> controller``: how :func:`run_one` builds a controller that is not a name. A factory
whose ``argument_actions`` attribute is true gets a meta-env with argument actions."""


@dataclass(frozen=True)
class SavedController:
    """``factory(env, seed)`` for a saved learned controller's directory (picklable: for ``workers > 1``)."""

    directory: str

    @property
    def argument_actions(self) -> bool:
        """Whether the saved controller names arguments (then its runs' meta-env has argument actions)."""
        return learned_names_arguments(self.directory)

    def __call__(self, env: Any, seed: int) -> Callable:
        return load_learned(env, self.directory, seed)


@dataclass(frozen=True)
class UniformOver:
    """``factory(env, seed)`` for SEARL's uniform controller drawing from ``operators`` only (an operator ablation;
    picklable: for ``workers > 1``)."""

    operators: tuple[str, ...]

    def __call__(self, env: Any, seed: int) -> Callable:
        return make_controller("uniform", env, seed=seed, operators=self.operators)


@dataclass(frozen=True)
class PB2Over:
    """``factory(env, seed)`` for PB2 whose copies (or, with ``every_slot``, all slots) draw their operator from
    ``operators``, the GP choosing the hyperparameter operator's argument (:class:`agents.PB2Policy`; picklable:
    for ``workers > 1``)."""

    operators: tuple[str, ...]
    every_slot: bool = False
    argument_actions = True

    def __call__(self, env: Any, seed: int) -> Callable:
        return PB2Policy(env, seed=seed, operators=self.operators, every_slot=self.every_slot)


def load_factory(target: str) -> ControllerFactory:
    """The controller factory that ``target``, ``"module:attribute"``, names: imports ``module`` (runs its code:
    only for code you trust). ``attribute`` may be dotted (``module:Class.build``).

    :raises ValueError: ``target`` is not ``module:attribute``, the module is not found (on ``sys.path``: run from
        its folder with ``PYTHONPATH=.``), or the attribute is missing or not callable.
    """
    module_name, sep, attribute = target.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"invalid controller {target!r}: must be module:factory")
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        raise ValueError(
            f"controller {target!r}: no module {error.name!r} (is its folder on the path? e.g. PYTHONPATH=.)"
        ) from error
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"controller {target!r}: {module_name} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"controller {target!r} is a {type(obj).__name__}, not a factory(env, seed)")
    return obj
