"""Inner off-policy algorithms that SEARL tunes, one folder each: TD3 (the paper's, continuous actions), SAC and
DDPG (continuous), Rainbow-style DQN (discrete).

Each is registered by one :func:`~autorl_gym.registry.register_algorithm` call (:mod:`autorl_gym.registry`);
:mod:`autorl_gym.algorithms.base` says what a new algorithm must provide, and what every algorithm shares lives
beside it (:mod:`~autorl_gym.algorithms.learner`). Everything outside the algorithms' folders works through
:func:`get_algorithm` and the :class:`~autorl_gym.algorithms.base.Agent` protocol, never an algorithm's modules.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from autorl_gym.algorithms.base import Agent, Algorithm, TaskSpec
from autorl_gym.registry import get_algorithm, registered


def algorithm_for(space: gym.Space) -> str | None:
    """The algorithm ``"auto"`` picks for a task's action space (the first in the registry that handles it), or
    None."""
    for name in registered():
        algorithm = get_algorithm(name)
        if algorithm.auto and algorithm.handles(space):
            return name
    return None


def resolve_algorithm(name: str, task: str, space: gym.Space) -> type[Algorithm]:
    """``algorithm=name`` for ``task`` with action space ``space``: ``"auto"`` picks by the space; a concrete name
    is checked against it (one ValueError naming both otherwise)."""
    if name == "auto":
        fits = algorithm_for(space)
        if fits is None:
            raise ValueError(f"task {task!r} has action space {space}: no algorithm here handles it")
        return get_algorithm(fits)
    algorithm = get_algorithm(name)
    if not algorithm.handles(space):
        fits = algorithm_for(space)
        raise ValueError(
            f"invalid algorithm={name!r} for task {task!r}: {name.upper()} needs {algorithm.space_description} "
            f"action space, the task has {space}" + (f"; use algorithm={fits!r} or 'auto'" if fits else "")
        )
    return algorithm


def resolve_run(cfg, spec: TaskSpec) -> tuple[type[Algorithm], str]:
    """The algorithm and the concrete trainer backend a run of ``cfg`` on the task of ``spec`` uses: the one rule
    of :class:`~autorl_gym.searl.SEARL` and :class:`~autorl_gym.env.SEARLEnv` (``"auto"`` resolved once)."""
    run = cfg.run
    algorithm = resolve_algorithm(run.algorithm, spec.task, spec.action_space)
    algorithm.check_settings(cfg)  # a named algorithm's were checked by validate; auto's are known here
    algorithm.check_task(spec)
    trainer = algorithm.resolve_trainer(
        run.trainer, run.device, cfg.population.population_size, spec.pixels, keep_learner=not run.reset_learner
    )
    return algorithm, trainer


def kind_of(state: dict[str, Any]) -> Any:
    """The algorithm a saved agent names (``kind``; an agent saved without one is TD3's)."""
    return state.get("kind", "td3")


def agent_from_state(state: dict[str, Any], device: str = "cpu") -> Agent:
    """Rebuild an agent of any registered algorithm from its ``state()`` (:func:`kind_of`)."""
    return get_algorithm(kind_of(state)).agent_from_state(state, device)


__all__ = [
    "Agent",
    "Algorithm",
    "TaskSpec",
    "agent_from_state",
    "algorithm_for",
    "get_algorithm",
    "kind_of",
    "resolve_run",
]
