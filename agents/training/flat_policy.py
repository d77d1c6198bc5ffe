"""Training a :class:`~agents.flat_policy.LearnedMutationPolicy` on a list of tasks and saving it with its log
(``history.json``)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.flat_policy import LearnedMutationPolicy
from agents.presets import CHEAP_META_EPISODE, TRAIN_TASKS
from autorl_gym import SEARLEnv

HISTORY_FILE = "history.json"


def train_learned_controller(
    directory: str | os.PathLike,
    tasks: Sequence[str] = TRAIN_TASKS,
    episodes: int = 30,
    settings: dict[str, Any] | None = None,
    policy_hidden_sizes: Sequence[int] = (64, 64),
    seed: int = 0,
    callback: Callable[[dict[str, Any]], None] | None = None,
    **train_kwargs: Any,
) -> LearnedMutationPolicy:
    """Train a :class:`LearnedMutationPolicy` on ``tasks`` and save it (plus ``history.json``) in ``directory``.

    :param directory: where the controller and its training log are written.
    :param tasks: inner tasks, cycled; one gradient step per round over them unless
        ``episodes_per_update`` is given.
    :param episodes: meta-episodes to train for.
    :param settings: ``SEARLEnv`` keyword arguments (default :data:`CHEAP_META_EPISODE`).
    :param policy_hidden_sizes: the controller's MLP.
    :param seed: the controller's seed.
    :param callback: called with each meta-episode's summary (progress output).
    :param train_kwargs: passed on to :func:`agents.training.reinforce.train_reinforce` (``lr``, ``entropy_coef``...).
    """
    settings = dict(CHEAP_META_EPISODE if settings is None else settings)
    tasks = list(tasks)
    env = SEARLEnv(**{**settings, "task": tasks[0]})
    try:
        policy = LearnedMutationPolicy(
            env.observation_space, env.action_space, hidden_sizes=tuple(policy_hidden_sizes), seed=seed
        )
        train_kwargs.setdefault("episodes_per_update", len(tasks))
        history = policy.train(env, episodes, tasks=tasks, callback=callback, **train_kwargs)
    finally:
        env.close()
    policy.save(directory)
    log = {"tasks": tasks, "settings": settings, "seed": seed, "history": history}
    (Path(directory) / HISTORY_FILE).write_text(json.dumps(log, indent=2, default=list))
    return policy


def trained_tasks(directory: str | os.PathLike) -> list[str] | None:
    """The tasks a controller saved by :func:`train_learned_controller` was trained on (``None`` if unknown)."""
    path = Path(directory) / HISTORY_FILE
    if not path.is_file():
        return None
    return list(json.loads(path.read_text()).get("tasks", [])) or None
