"""A controller that applies the same operator to every slot, every generation."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import action_nvec
from autorl_gym import OPERATOR_CODES, OPERATORS


def operator_code(operator: str | int) -> int:
    """The code of an operator given by name (``"noop"``) or code (``0``).

    :raises ValueError: an unknown name or a code outside ``0..len(OPERATORS)-1``.
    :raises TypeError: neither a string nor an integer.
    """
    valid = ", ".join(f"{code} {name!r}" for code, name in enumerate(OPERATORS))
    if isinstance(operator, str):
        if operator not in OPERATOR_CODES:
            raise ValueError(f"unknown operator {operator!r}: must be one of {valid}")
        return OPERATOR_CODES[operator]
    if isinstance(operator, (int, np.integer)) and not isinstance(operator, (bool, np.bool_)):
        if not 0 <= int(operator) < len(OPERATORS):
            raise ValueError(f"invalid operator code {operator!r}: must be one of {valid}")
        return int(operator)
    raise TypeError(f"operator must be a name or an integer code ({valid}), got {operator!r}")


class FixedOperatorPolicy:
    """Every slot gets ``operator`` every generation.

    ``FixedOperatorPolicy(space, "noop")`` turns SEARL into a plain population of
    TD3 agents that share one replay (selection still copies the fittest);
    other operators give the single-operator ablations.

    :param action_space: the meta-env's ``MultiDiscrete`` action space.
    :param operator: an operator name (``"noop"``, ``"gaussian"``, ``"activation"``,
        ``"architecture"``, ``"hyperparameter"``) or its code (0-4).
    :raises ValueError: an unknown operator, or one the action space cannot express.
    """

    def __init__(self, action_space: spaces.MultiDiscrete, operator: str | int) -> None:
        nvec = action_nvec(action_space)
        self.code = operator_code(operator)
        self.operator = OPERATORS[self.code]
        if np.any(self.code >= nvec):
            raise ValueError(
                f"operator {self.operator!r} (code {self.code}) is outside the action space {action_space}"
            )
        self._action = np.full(nvec.shape, self.code, dtype=np.int64)

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        return self._action.copy()

    def __repr__(self) -> str:
        return f"FixedOperatorPolicy({self.operator!r})"
