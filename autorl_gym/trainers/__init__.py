"""What every algorithm's trainer backends share: the :class:`Trainer` protocol, the phase's seeded draws
(:mod:`~autorl_gym.trainers.phase`), grouping members into stacks (:mod:`~autorl_gym.trainers.base`), the batched
Adam of the stacked updates (:mod:`~autorl_gym.trainers.optim`) and CUDA graphs and precision
(:mod:`~autorl_gym.trainers.graphs`).

A backend takes the members' agents, the shared replay (or one replay per member), the number of gradient steps and
one seed per member, and trains every agent in place. The seed fixes the member's batches and noise, so a backend
changes speed, never results (up to float rounding). Each algorithm names and builds its own backends in its folder
(TD3's: :mod:`autorl_gym.algorithms.td3.backends`); ``"auto"`` is resolved once, when a run starts
(:meth:`autorl_gym.algorithms.base.Algorithm.resolve_trainer`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import torch

from autorl_gym.devices import check_device
from autorl_gym.trainers.graphs import matmul_precision
from autorl_gym.trainers.phase import Replays, TrainStats

if TYPE_CHECKING:
    from autorl_gym.algorithms.base import Agent


class Trainer(Protocol):
    """Trains a population's agents in place for one SEARL training phase."""

    name: str

    def train(self, agents: Sequence[Agent], replay: Replays, steps: int, seeds: Sequence[int]) -> list[TrainStats]:
        """Train ``agents`` in place, ``steps`` updates each, member ``i`` with ``seeds[i]`` (its batches and
        noise), from ``replay`` (one shared replay, or one per member)."""
        ...


def with_precision(trainer: Trainer, device: str | torch.device, tf32: bool) -> Trainer:
    """``trainer``, its training phases' CUDA matmuls and convolutions in TF32 where ``tf32`` and ``device`` is a
    CUDA device (``RunConfig.tf32``).

    :param trainer: any backend.
    :param device: the run's device.
    :param tf32: ``RunConfig.tf32``.
    """
    parsed = check_device(device)
    return TF32Trainer(trainer, parsed) if tf32 and parsed.type == "cuda" else trainer


class TF32Trainer:
    """A backend whose training phases run their CUDA matmuls and convolutions in TF32 (``RunConfig.tf32``)."""

    def __init__(self, trainer: Trainer, device: torch.device) -> None:
        self.trainer, self.device = trainer, device
        self.name = trainer.name

    def train(self, agents, replay: Replays, steps: int, seeds) -> list[TrainStats]:
        with matmul_precision(True, self.device):
            return self.trainer.train(agents, replay, steps, seeds)


__all__ = ["Trainer", "TrainStats", "check_device", "with_precision"]
