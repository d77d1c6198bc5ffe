"""What ``controller="learned"`` loads: the packaged :class:`~agents.slot_policy.SlotPolicy`, or the saved
controller of a directory (a ``SlotPolicy``, a :class:`~agents.flat_policy.LearnedMutationPolicy` or an
:class:`~agents.sb3.SB3Policy`), checked against the meta-env it will act on; and what ``controller="ppo"`` loads,
the packaged :class:`~agents.sb3.SB3Policy`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from agents.base import DrawnArguments, OperatorView, argument_actions_needed, names_arguments
from agents.flat_policy import LearnedMutationPolicy
from agents.sb3 import SB3Policy, saved_sb3_policy
from agents.slot_policy import SlotPolicy, saved_slot_policy

PACKAGED_LEARNED = Path(__file__).parent / "trained" / "slot-policy-v2"
"""The learned controller shipped with the package (a :class:`~agents.slot_policy.SlotPolicy` trained on TD3
populations with the run-outcome credit; its training commands and settings are in its ``policy.json``). The
earlier ``slot-policy-v1`` is kept in ``benchmarks/controllers/`` of the repository."""

PACKAGED_PPO = Path(__file__).parent / "trained" / "ppo-v1"
"""What ``controller="ppo"`` loads: an :class:`~agents.sb3.SB3Policy`, Stable-Baselines3's PPO trained on the vector
env with argument actions (``benchmarks/release/train_sb3_ppo.py``; its command and settings are in its
``policy.json``). It acts on TD3 populations of 4 (the controller benchmark's) with ``argument_actions=True``, and
needs the ``sb3`` extra."""


def load_learned(env: Any, directory: str | os.PathLike | None = None, seed: int | None = None) -> Any:
    """The saved controller in ``directory`` (``None``: the packaged one), checked against ``env``'s spaces. On a
    meta-env with argument actions, a controller that names operators only acts through
    :class:`~agents.base.DrawnArguments` (SEARL draws every argument, as without argument actions); one that names
    arguments (a :class:`SlotPolicy` trained with them) needs argument actions.

    :raises ValueError: the directory holds no saved controller, or it does not fit ``env``.
    """
    if directory is None:
        return _checked(env, PACKAGED_LEARNED, seed, packaged="learned")
    return _checked(env, Path(directory), seed)


def load_ppo(env: Any, seed: int | None = None) -> Any:
    """The packaged PPO controller (:data:`PACKAGED_PPO`), checked against ``env``'s spaces: it names every
    operator's argument, so ``env`` needs ``argument_actions=True``.

    :raises ImportError: Stable-Baselines3 is not installed (the ``sb3`` extra).
    :raises ValueError: ``env`` has no argument actions, or it does not fit ``env`` otherwise.
    """
    if not names_arguments(env):
        raise ValueError(argument_actions_needed("ppo"))
    return _checked(env, PACKAGED_PPO, seed, packaged="ppo")


def _checked(env: Any, path: Path, seed: int | None, packaged: str | None = None) -> Any:
    """The controller saved in ``path``, checked against ``env``; ``packaged``: the name of the packaged controller
    it is (its refusal then says what it acts on and how to train one that fits)."""
    if saved_slot_policy(path) is not None:
        policy: Any = SlotPolicy.load(path, seed=seed)
    elif saved_sb3_policy(path) is not None:
        policy = SB3Policy.load(path, seed=seed)  # needs the sb3 extra
    else:
        policy = LearnedMutationPolicy.load(path, seed=seed)
    operators_only = not getattr(policy, "argument_actions", False) and names_arguments(env)
    try:
        policy.check_env(OperatorView(env) if operators_only else env)
    except ValueError as error:
        if packaged is None:
            raise
        raise ValueError(
            f"the packaged {packaged} controller does not fit this meta-env: {error}{FITS.get(packaged, '')}; "
            f"train one for it ({TRAINERS[packaged]}) and pass its directory (controller='learned', controller_path)"
        ) from None
    return DrawnArguments(policy) if operators_only else policy


TRAINERS = {"learned": "agents.train_slot_policy", "ppo": "benchmarks/release/train_sb3_ppo.py"}
"""What trains a controller of each packaged kind (named where a packaged one does not fit)."""

FITS = {"ppo": " (it acts on TD3 populations of 4, with argument actions)"}
"""What a packaged controller of one shape acts on (said where it does not fit)."""


def learned_names_arguments(directory: str | os.PathLike | None = None) -> bool:
    """Whether the saved controller in ``directory`` (``None``: the packaged one) names the operators' arguments, so
    that it needs a meta-env with ``argument_actions=True``."""
    path = PACKAGED_LEARNED if directory is None else directory
    slot, sb3 = saved_slot_policy(path), saved_sb3_policy(path)
    if slot is not None:
        return slot.get("arguments") is not None
    return sb3 is not None and sb3.get("argument_actions") is True
