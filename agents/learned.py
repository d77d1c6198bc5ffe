"""What ``controller="learned"`` loads: the packaged :class:`~agents.slot_policy.SlotPolicy`, or the saved
controller of a directory (a ``SlotPolicy`` or a :class:`~agents.flat_policy.LearnedMutationPolicy`), checked
against the meta-env it will act on."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from agents.flat_policy import LearnedMutationPolicy
from agents.slot_policy import SlotPolicy, is_saved_slot_policy

PACKAGED_LEARNED = Path(__file__).parent / "trained" / "slot-policy-v2"
"""The learned controller shipped with the package (a :class:`~agents.slot_policy.SlotPolicy` trained on TD3
populations with the run-outcome credit; its training commands and settings are in its ``policy.json``). The
earlier ``slot-policy-v1`` is kept in ``benchmarks/controllers/`` of the repository."""


def load_learned(env: Any, directory: str | os.PathLike | None = None, seed: int | None = None) -> Any:
    """The saved controller in ``directory`` (``None``: the packaged one), checked against ``env``'s spaces.

    :raises ValueError: the directory holds no saved controller, or it does not fit ``env``.
    """
    path = PACKAGED_LEARNED if directory is None else Path(directory)
    if is_saved_slot_policy(path):
        policy: Any = SlotPolicy.load(path, seed=seed)
    else:
        policy = LearnedMutationPolicy.load(path, seed=seed)
    try:
        policy.check_env(env)
    except ValueError as error:
        if directory is not None:
            raise
        raise ValueError(
            f"the packaged learned controller does not fit this meta-env: {error}; train one for it "
            "(agents.train_slot_policy) and pass its directory (controller_path)"
        ) from None
    return policy
