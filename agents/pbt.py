"""Modified PBT's explore step as a controller: the fresh copies made by selection explore, the rest keep going."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import action_nvec
from autorl_gym import EXPLORE_OPERATORS, OPERATOR_CODES, OPERATORS


def copied_slots(selected: Sequence[int]) -> np.ndarray:
    """Which new slots are extra copies: a slot whose source was already taken by an earlier slot.

    ``selected`` is ``info["selected"]`` (for each new slot, the old slot it was copied from). With truncation
    selection these are the replaced bottom members; the first slot of each source continues as that member.
    """
    seen: set[int] = set()
    copies = np.zeros(len(selected), dtype=bool)
    for slot, source in enumerate(selected):
        copies[slot] = int(source) in seen
        seen.add(int(source))
    return copies


class PBTExplorePolicy:
    """``controller="pbt"``: every slot that selection just filled with a copy explores with one operator drawn
    uniformly from ``operators``; every other slot gets ``noop`` (PBT changes a member only when it exploits).

    Paired with ``selection="truncation"`` (the ``pbt`` method), the copies are the bottom members replaced by
    top ones, and explore is SEARL's hyperparameter (learning rates x 0.8 / 1.2), activation and architecture
    operators (the paper's modified PBT).

    :param action_space: the meta-env's ``MultiDiscrete`` action space.
    :param seed: seed of the policy's own generator.
    :param operators: what explore draws from; ``None``: ``EXPLORE_OPERATORS``.
    """

    def __init__(
        self, action_space: spaces.MultiDiscrete, seed: int | None = None, operators: Sequence[str] | None = None
    ) -> None:
        self.nvec = action_nvec(action_space)
        self.rng = np.random.default_rng(seed)
        names = EXPLORE_OPERATORS if operators is None else tuple(operators)
        unknown = [name for name in names if name not in OPERATOR_CODES]
        if unknown or not names:
            raise ValueError(f"invalid operators={list(names)!r}: a non-empty subset of {list(OPERATORS)}")
        self.codes = np.array(sorted({OPERATOR_CODES[name] for name in names}))
        if np.any(self.codes[-1] >= self.nvec):
            raise ValueError(f"operators {list(names)} are outside the action space {action_space}")

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        # No "selected" in info (an env wrapper that drops it): nothing was copied, nothing explores.
        copies = copied_slots(info.get("selected", [*range(len(self.nvec))]))
        if len(copies) != len(self.nvec):
            raise ValueError(f"info['selected'] has {len(copies)} slots, the action space {len(self.nvec)}")
        drawn = self.codes[self.rng.integers(0, len(self.codes), size=len(self.nvec))]  # one draw per slot, always
        return np.where(copies, drawn, OPERATOR_CODES["noop"]).astype(np.int64)
