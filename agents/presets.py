"""Cheap meta-episode settings and the task split for controller studies.

``CHEAP_META_EPISODE`` makes one SEARL run (one meta-episode) take seconds
to tens of seconds on one CPU core, so controllers can be trained over many
of them::

    env = SEARLEnv(task_pool=TRAIN_TASKS, **CHEAP_META_EPISODE)

Controllers are trained on ``TRAIN_TASKS`` and compared on
``HELD_OUT_TASKS``, which they never saw.
"""

from __future__ import annotations

from typing import Any

CHEAP_META_EPISODE: dict[str, Any] = {
    "population_size": 4,
    "hidden_sizes": (32,),
    "min_eval_steps": 200,
    "budget": 5_000,
    # Fewer TD3 updates per generation than the paper (0.5, 250): training is ~90 % of a
    # generation's time, and a controller needs many meta-episodes more than strong agents.
    "train_fraction": 0.2,
    "min_train_steps": 100,
    "torch_threads": 1,
}
"""Keyword arguments of ``SEARLEnv`` for cheap meta-episodes (about 6 generations)."""

TRAIN_TASKS: tuple[str, ...] = ("Pendulum-v1", "InvertedPendulum-v5", "Reacher-v5")
"""Tasks controllers are trained on. (MountainCarContinuous-v0 is left out: its 999-step
episodes leave one generation per cheap meta-episode, a single decision to learn from.)"""

HELD_OUT_TASKS: tuple[str, ...] = ("InvertedDoublePendulum-v5", "Hopper-v5")
"""Tasks no controller is trained on: where controllers are compared."""
