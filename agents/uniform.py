"""SEARL's default controller: every slot draws its operator uniformly at random."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import action_nvec
from autorl_gym import OPERATOR_CODES, OPERATORS


class UniformMutationPolicy:
    """Uniform-random operator per slot, from its own seeded generator (SEARL's default).

    :param action_space: the meta-env's ``MultiDiscrete`` action space.
    :param seed: seed of the policy's own ``numpy.random.Generator``.
    :param operators: the operator names to draw from (an ablation, e.g. without ``"gaussian"``); ``None``: all.
    """

    def __init__(
        self, action_space: spaces.MultiDiscrete, seed: int | None = None, operators: Sequence[str] | None = None
    ) -> None:
        self.nvec = action_nvec(action_space)
        self.rng = np.random.default_rng(seed)
        self.codes = None  # every code of the action space, drawn as SEARL does
        if operators is not None and set(operators) != set(OPERATORS[: int(self.nvec[0])]):
            unknown = [name for name in operators if name not in OPERATOR_CODES]
            if unknown or not operators:
                raise ValueError(f"invalid operators={list(operators)!r}: a non-empty subset of {list(OPERATORS)}")
            self.codes = np.array(sorted(OPERATOR_CODES[name] for name in set(operators)))

    def state_dict(self) -> dict[str, Any]:
        """The generator's state (checkpointed so a resumed run draws the same operators)."""
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        if self.codes is None:
            return self.rng.integers(0, self.nvec)
        return self.codes[self.rng.integers(0, len(self.codes), size=len(self.nvec))]
