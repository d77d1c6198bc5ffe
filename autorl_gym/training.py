"""Trainer backends: how the population's training phase is executed.

A backend takes the members' agents, the shared replay, the number of
gradient steps and one seed per member, and trains every agent in place. The
seed fixes the member's batches and noise, so a backend changes speed, never
results (up to float rounding). ``SequentialTrainer`` is the readable
reference; ``BatchedTrainer`` (:mod:`autorl_gym.batched`) stacks the members
into one computation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from autorl_gym.algorithms.td3 import TD3Agent, TrainStats, train_td3
from autorl_gym.config import TRAINERS, TD3Config
from autorl_gym.replay import SharedReplay


class Trainer(Protocol):
    """Trains a population's agents in place for one SEARL training phase."""

    def train(
        self, agents: Sequence[TD3Agent], replay: SharedReplay, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]: ...


class SequentialTrainer:
    """The reference backend: one member after another, :func:`~autorl_gym.algorithms.td3.train_td3` each."""

    def __init__(self, cfg: TD3Config) -> None:
        self.cfg = cfg

    def train(
        self, agents: Sequence[TD3Agent], replay: SharedReplay, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]:
        return [train_td3(agent, replay, steps, self.cfg, seed) for agent, seed in zip(agents, seeds)]


def make_trainer(name: str, cfg: TD3Config) -> Trainer:
    """The backend called ``name`` (see ``RunConfig.trainer``)."""
    if name == "sequential":
        return SequentialTrainer(cfg)
    if name in ("batched", "fused"):
        from autorl_gym.batched import BatchedTrainer

        return BatchedTrainer(cfg, fused=True if name == "fused" else None)
    raise ValueError(f"invalid trainer={name!r}: must be one of {TRAINERS}")
