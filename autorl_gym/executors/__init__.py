"""Executors: where a run's evaluation and training phases execute.

An executor runs whole phases with explicit seeds, so where members run never changes a result; selection,
mutation and the replay's order stay in the driver (:class:`~autorl_gym.searl.SEARL`):

* ``"serial"`` (:class:`~autorl_gym.executors.serial.SerialExecutor`): in-process, one task copy per slot (the
  default);
* ``"ray"`` (:class:`~autorl_gym.executors.ray_executor.RayExecutor`, the ``ray`` extra): a fixed pool of
  ``num_workers`` Ray actors, each holding the slots ``slot % num_workers == w`` with their own task copies and a
  mirror of the replay.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import gymnasium as gym

    from autorl_gym.algorithms.base import Algorithm
    from autorl_gym.config import SEARLConfig
    from autorl_gym.evaluation import Rollout
    from autorl_gym.trainers import Trainer
    from autorl_gym.trainers.phase import Replays, TrainStats

from autorl_gym.config import EXECUTORS


class Executor(Protocol):
    """Runs a run's evaluation and training phases (one task copy per slot, owned by the executor)."""

    name: str
    trainer: Trainer
    """The run's trainer backend (the serial executor calls it; the Ray workers build the same backend)."""

    def evaluate(
        self,
        slots: Sequence[int],
        agents: Sequence[Any],
        seeds: Sequence[int],
        min_steps: int,
        noise: float | None,
        random_actions: bool,
    ) -> list[Rollout]:
        """One :class:`~autorl_gym.evaluation.Rollout` per slot, in slot order: ``agents[i]`` acts in slot
        ``slots[i]``'s task copy with ``numpy.random.default_rng(seeds[i])``. A task copy that raised is replaced."""
        ...

    def train(
        self,
        agents: Sequence[Any],
        replay: Replays,
        steps: int,
        seeds: Sequence[int],
        slots: Sequence[int] | None = None,
    ) -> list[TrainStats]:
        """Train ``agents`` in place, ``steps`` updates each, member ``i`` with ``seeds[i]`` from ``replay`` (one
        shared replay, or one per member). ``slots``: the population slots ``agents`` are (in order; ``None``:
        the whole population, in slot order)."""
        ...

    def replays_replaced(self) -> None:
        """The driver's replays were overwritten (a checkpoint was loaded): forget any copies of them."""
        ...

    def close(self) -> None: ...


def make_executor(cfg: SEARLConfig, trainer: Trainer, algorithm: Algorithm, first_task: gym.Env) -> Executor:
    """The executor of ``cfg.run.executor`` (``cfg``: ``algorithm`` and ``trainer`` resolved) for a run of
    ``algorithm`` trained by ``trainer``.

    ``first_task`` is a task copy the driver made to read the spaces: the serial executor keeps it as slot 0's,
    the Ray executor closes it (its workers make their own).
    """
    run = cfg.run
    n = cfg.population.population_size
    lockstep = run.evaluator == "lockstep" and algorithm.lockstep
    if run.executor == "serial":
        from autorl_gym.executors.serial import SerialExecutor

        return SerialExecutor(run.task, n, trainer, lockstep, first_task)
    if run.executor == "ray":
        from autorl_gym.executors.ray_executor import RayExecutor

        first_task.close()
        return RayExecutor(cfg, trainer, lockstep)
    raise ValueError(f"invalid executor={run.executor!r}: must be one of {EXECUTORS}")


__all__ = ["EXECUTORS", "Executor", "make_executor"]
