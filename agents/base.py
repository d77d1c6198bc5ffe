"""The controller protocol."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces


def action_nvec(action_space: Any, same_operators: bool = False) -> np.ndarray:
    """The operator counts per slot of a meta-env action space, after checking it is a ``MultiDiscrete``.

    :param same_operators: also require every slot to offer the same operators.
    :raises TypeError: not a ``MultiDiscrete`` space.
    :raises ValueError: slots with different operator counts when ``same_operators``.
    """
    if not isinstance(action_space, spaces.MultiDiscrete):
        raise TypeError(f"action_space must be a gymnasium MultiDiscrete space, got {action_space!r}")
    nvec = np.asarray(action_space.nvec, dtype=np.int64).reshape(-1)
    if same_operators and np.any(nvec != nvec[0]):
        raise ValueError(f"every slot must offer the same operators, got nvec {nvec.tolist()}")
    return nvec


def names_arguments(env: Any) -> bool:
    """Whether ``env``'s actions name an argument per slot (``argument_actions=True``): its action space is not its
    operator-only ``operator_space``."""
    operator_space = getattr(env, "operator_space", None)
    return operator_space is not None and env.action_space.shape != operator_space.shape


@runtime_checkable
class MutationPolicy(Protocol):
    """A controller: called with the meta-observation and info, it returns the action.

    The action is one operator code per population slot (see
    ``autorl_gym.OPERATORS``: 0 noop, 1 gaussian, 2 activation, 3 architecture,
    4 hyperparameter). ``info`` is the one the environment returned with
    ``observation``; after a ``step`` its ``records`` describe the offspring
    that the *previous* action produced (``operator``, ``fitness``,
    ``parent_fitness``), which is what an adaptive controller learns from. A
    controller may keep state (then give it a ``reset()``); it must not touch
    the environment, and any randomness comes from its own seeded generator.
    Example, a ten-line controller that grows the weakest half and keeps the rest::

        import numpy as np
        from autorl_gym import OPERATOR_CODES

        class GrowTheWeak:
            def __init__(self, action_space):
                self.n = len(action_space.nvec)

            def __call__(self, observation, info):
                weak = observation["fitness_rank"] < 0.5  # rank 1 = best
                return np.where(weak, OPERATOR_CODES["architecture"], OPERATOR_CODES["noop"])

        policy = GrowTheWeak(env.action_space)
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
    """

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray: ...


class DrawnArguments:
    """An operator-only controller on a meta-env with argument actions (``argument_actions=True``): each slot's
    operator is the controller's, its argument bin 0 (SEARL's random draw), so the run is the one the controller
    makes without argument actions. State, ``reset`` and everything else are the wrapped controller's.

    :param policy: a controller built for one operator code per slot.
    """

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        codes = np.asarray(self.policy(observation, info), dtype=np.int64).reshape(-1)
        return np.stack([codes, np.zeros_like(codes)], axis=-1).reshape(-1)

    def __getattr__(self, name: str) -> Any:
        if name == "policy":  # not set yet (unpickling)
            raise AttributeError(name)
        return getattr(self.policy, name)


class OperatorView:
    """A meta-env seen by an operator-only controller: its observation and info as they are, its action space one
    operator code per slot (``env.operator_space``); every other attribute is the env's.

    :param env: a ``SEARLEnv`` (or its vector or wrapped form) with ``argument_actions=True``.
    """

    def __init__(self, env: Any) -> None:
        self.env = env
        self.action_space = env.operator_space

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


def argument_actions_needed(name: str) -> str:
    """The one-line error for controller ``name`` of :data:`agents.ARGUMENT_CONTROLLERS` on a meta-env without argument
    actions."""
    what = "the hyperparameter operator's argument" if name == "pb2" else "every operator's argument"
    return f"controller={name!r} chooses {what}: the meta-env needs argument_actions=True (CLI: --argument-actions)"
