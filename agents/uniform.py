"""SEARL's default controller: every slot draws its operator uniformly at random."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import action_nvec


class UniformMutationPolicy:
    """Uniform-random operator per slot, from its own seeded generator (SEARL's default).

    :param action_space: the meta-env's ``MultiDiscrete`` action space.
    :param seed: seed of the policy's own ``numpy.random.Generator``.
    """

    def __init__(self, action_space: spaces.MultiDiscrete, seed: int | None = None) -> None:
        self.nvec = action_nvec(action_space)
        self.rng = np.random.default_rng(seed)

    def state_dict(self) -> dict[str, Any]:
        """The generator's state (checkpointed so a resumed run draws the same operators)."""
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        return self.rng.integers(0, self.nvec)
