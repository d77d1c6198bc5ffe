"""The in-process executor (``executor="serial"``): every phase runs here, one member after another (or the
members' tasks in lockstep)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from autorl_gym.evaluation import Rollout, make_task, rollout, rollout_lockstep
from autorl_gym.trainers import Trainer
from autorl_gym.trainers.phase import Replays, TrainStats


def evaluate_members(
    envs: Sequence[gym.Env],
    agents: Sequence[Any],
    seeds: Sequence[int],
    min_steps: int,
    noise: float | None,
    random_actions: bool,
    lockstep: bool,
) -> list[Rollout]:
    """``agents[i]`` acts in ``envs[i]`` with ``numpy.random.default_rng(seeds[i])``: all tasks in lockstep
    (:func:`~autorl_gym.evaluation.rollout_lockstep`, TD3's ``evaluator="lockstep"``) or one member after another
    (:func:`~autorl_gym.evaluation.rollout`). One generator per member, so both draw exactly the same numbers."""
    rngs = [np.random.default_rng(int(seed)) for seed in seeds]
    if lockstep and agents:
        return rollout_lockstep(agents, envs, rngs, min_steps, noise, random_actions)
    return [rollout(a, e, r, min_steps, noise, random_actions) for a, e, r in zip(agents, envs, rngs)]


def replace_task(envs: list[gym.Env] | dict[int, gym.Env], slot: int, task: str) -> None:
    """A fresh copy of ``task`` for ``slot`` after its old one raised."""
    try:
        envs[slot].close()
    except Exception:  # noqa: BLE001 - the broken env may not even close
        pass
    envs[slot] = make_task(task)


class SerialExecutor:
    """Every phase in this process: the task copies live here (:attr:`envs`) and :attr:`trainer` trains.

    :param task: the task id; one copy per slot is made from it.
    :param n: the number of slots.
    :param trainer: the run's trainer backend.
    :param lockstep: evaluate all members' tasks in lockstep (TD3 with ``evaluator="lockstep"``).
    :param first_task: an already made copy of ``task``: slot 0's.
    """

    name = "serial"

    def __init__(self, task: str, n: int, trainer: Trainer, lockstep: bool, first_task: gym.Env | None = None):
        self.task = task
        self.trainer = trainer
        self.lockstep = lockstep
        first = [first_task] if first_task is not None else []
        self.envs: list[gym.Env] = first + [make_task(task) for _ in range(n - len(first))]
        """One task copy per slot."""

    def evaluate(
        self,
        slots: Sequence[int],
        agents: Sequence[Any],
        seeds: Sequence[int],
        min_steps: int,
        noise: float | None,
        random_actions: bool,
    ) -> list[Rollout]:
        envs = [self.envs[s] for s in slots]
        results = evaluate_members(envs, agents, seeds, min_steps, noise, random_actions, self.lockstep)
        for slot, result in zip(slots, results):
            if result.error is not None:
                replace_task(self.envs, slot, self.task)
        return results

    def train(
        self,
        agents: Sequence[Any],
        replay: Replays,
        steps: int,
        seeds: Sequence[int],
        slots: Sequence[int] | None = None,
    ) -> list[TrainStats]:
        return self.trainer.train(agents, replay, steps, seeds)

    def replays_replaced(self) -> None:
        """Nothing to do: the trainer reads the driver's replays themselves."""

    def close(self) -> None:
        for env in self.envs:
            env.close()
