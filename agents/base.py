"""The controller protocol."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class MutationPolicy(Protocol):
    """A controller: called with the meta-observation and info, it returns the action.

    The action is one operator code per population slot (see
    ``autorl_gym.OPERATORS``). A controller may learn from what it sees; it
    must not touch the environment. Example::

        class AlwaysGrow:
            def __init__(self, action_space):
                self.n = len(action_space.nvec)

            def __call__(self, observation, info):
                return np.full(self.n, autorl_gym.OPERATOR_CODES["architecture"])
    """

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray: ...
