"""Inner off-policy algorithms that SEARL tunes: TD3 for continuous actions, Rainbow-style DQN for discrete ones.

Both agents offer what the rest of SEARL uses: ``networks`` (name -> :class:`~autorl_gym.networks.EvolvableMLP`,
grown and re-activated by the operators), ``policy_net`` (whose sizes the architecture operator reads),
``gaussian_networks`` (whose weight matrices the gaussian operator perturbs), ``SHARED_ACTIVATION`` (one new
activation for all networks, or one each), ``LEARNING_RATES`` (what the hyperparameter operator may change),
``actor_lr``/``critic_lr``, ``hidden_sizes``, ``act(obs, noise, rng)`` (``noise=None``: noise-free), ``clone``,
``state``/``from_state``, ``make_learner()`` and ``learner`` (the target networks and optimisers of a training
phase, kept between phases only with ``reset_learner=False``: :mod:`~autorl_gym.algorithms.learner`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from autorl_gym.algorithms.td3 import TD3Agent, TD3Learner, td3_update

ALGORITHM_SPACES = {"td3": "a continuous gymnasium.spaces.Box", "dqn": "a gymnasium.spaces.Discrete"}


def algorithm_for(space: gym.Space) -> str | None:
    """The algorithm a task's action space calls for: ``"td3"`` (Box), ``"dqn"`` (Discrete), else None."""
    if isinstance(space, gym.spaces.Box):
        return "td3"
    if isinstance(space, gym.spaces.Discrete):
        return "dqn"
    return None


def resolve_algorithm(name: str, task: str, space: gym.Space) -> str:
    """``algorithm=name`` for ``task`` with action space ``space``: ``"auto"`` picks by the space; a concrete name
    is checked against it (one ValueError naming both otherwise)."""
    fits = algorithm_for(space)
    if name == "auto":
        if fits is None:
            raise ValueError(f"task {task!r} has action space {space}: no algorithm here handles it")
        return fits
    if name not in ALGORITHM_SPACES:
        raise ValueError(f"invalid algorithm={name!r}: must be one of {('auto', *ALGORITHM_SPACES)}")
    if fits != name:
        raise ValueError(
            f"invalid algorithm={name!r} for task {task!r}: {name.upper()} needs {ALGORITHM_SPACES[name]} action "
            f"space, the task has {space}" + (f"; use algorithm={fits!r} or 'auto'" if fits else "")
        )
    return name


def agent_from_state(state: dict[str, Any], device: str = "cpu") -> Any:
    """Rebuild a TD3 or DQN agent from its ``state()`` (a DQN state says ``kind: dqn``)."""
    if state.get("kind") == "dqn":
        from autorl_gym.algorithms.dqn import DQNAgent

        return DQNAgent.from_state(state, device)
    return TD3Agent.from_state(state, device)


__all__ = ["TD3Agent", "TD3Learner", "agent_from_state", "algorithm_for", "resolve_algorithm", "td3_update"]
