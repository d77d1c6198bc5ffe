"""Trainer backends: how the population's training phase is executed.

A backend takes the members' agents, the shared replay (or one replay per member), the number of
gradient steps and one seed per member, and trains every agent in place. The
seed fixes the member's batches and noise (:mod:`autorl_gym.trainers.phase`),
so a backend changes speed, never results (up to float rounding):

* ``"sequential"`` (:mod:`~autorl_gym.trainers.sequential`): the readable reference, one member after another;
* ``"stacked"`` (:mod:`~autorl_gym.trainers.stacked`): members of one depth stacked, differentiated by
  autograd; the GPU path;
* ``"fused"`` (:mod:`~autorl_gym.trainers.fused`): the stacked update with hand-written gradients and C
  kernels (:mod:`~autorl_gym.trainers.kernels`); CPU only, needs a C++ compiler.

``"auto"`` is resolved once, by :func:`resolve_trainer`, when a run starts.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from typing import Protocol

import torch

from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.config import TD3Config
from autorl_gym.trainers.graphs import matmul_precision
from autorl_gym.trainers.phase import Replays, TrainStats

logger = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("sequential", "stacked", "fused")
"""The concrete backends (what ``"auto"`` resolves to is one of them)."""


class Trainer(Protocol):
    """Trains a population's agents in place for one SEARL training phase."""

    name: str

    def train(
        self, agents: Sequence[TD3Agent], replay: Replays, steps: int, seeds: Sequence[int]
    ) -> list[TrainStats]: ...


@functools.cache
def fused_available() -> bool:
    """Whether the fused kernels build and load here (the reason is logged once when they do not)."""
    from autorl_gym.trainers.kernels import load_kernels

    try:
        load_kernels()
    except RuntimeError as error:
        logger.warning("fused CPU kernels unavailable (%s); trainer='auto' uses 'stacked'", error)
        return False
    return True


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device`` that exists here; one ValueError naming it otherwise."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"invalid device={device!r}: not a torch device ({exc})") from exc
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (parsed.index is not None and parsed.index >= count):
            raise ValueError(f"invalid device={device!r}: this machine has {count} CUDA device(s)")
    elif parsed.type != "cpu":
        raise ValueError(f"invalid device={device!r}: must be 'cpu' or a CUDA device ('cuda', 'cuda:1', ...)")
    return parsed


DQN_STACK_MIN_MEMBERS = 20
"""``trainer="auto"`` stacks DQN members (``"stacked"``) from this population size on, else trains them with the
reference: measured on CartPole-sized members (benchmarks/dqn_speed.py, benchmarks/README.md), a stack of 4 members
is 1.5-2.1x faster while they are [128] but 0.85-1.0x once they have deepened and mixed their activations; one of
20 was faster in every measured population (1.2-3.7x); one of 10 mixed ones was 0.94x on 1 thread."""


def resolve_trainer(
    name: str, device: str | torch.device, algorithm: str = "td3", population_size: int | None = None,
    pixels: bool = False, keep_learner: bool = False,
) -> str:  # fmt: skip
    """The concrete backend for ``trainer=name`` on ``device``.

    ``"auto"``: ``"fused"`` on a CPU where the kernels build, else ``"stacked"`` (the
    reason is logged); for DQN ``"stacked"`` (:mod:`~autorl_gym.trainers.dqn_stacked`) for vector observations and
    at least :data:`DQN_STACK_MIN_MEMBERS` members (``population_size``), else ``"sequential"`` (pixel members, with
    a convolutional torso, always train with the reference). A concrete name is returned as it is, after checking
    it can run there: ``"fused"`` needs a CPU and a C++ compiler (one clear error otherwise). ``keep_learner``
    (``reset_learner=False``): only the reference keeps a member's targets and optimisers between phases, so
    ``"auto"`` is ``"sequential"`` and another concrete name is refused.
    """
    if name not in ("auto", *BACKENDS):
        raise ValueError(f"invalid trainer={name!r}: must be one of {('auto', *BACKENDS)}")
    on_cpu = check_device(device).type == "cpu"
    if keep_learner:
        if name not in ("auto", "sequential"):
            raise ValueError(
                f"invalid trainer={name!r} with reset_learner=False: only 'sequential' keeps the members' target "
                "networks and optimisers between training phases"
            )
        return "sequential"
    if algorithm == "dqn":
        if name == "fused":
            raise ValueError("invalid trainer='fused' for algorithm='dqn': DQN trains with 'sequential' or 'stacked'")
        if name == "auto":
            large = population_size is not None and population_size >= DQN_STACK_MIN_MEMBERS
            name = "stacked" if large and not pixels else "sequential"
            logger.info("trainer='auto' resolved to %r for DQN (%s members)", name, population_size)
        return name
    if name == "fused":
        if not on_cpu:
            raise ValueError(f"invalid trainer='fused' for device={str(device)!r}: its kernels run on the CPU only")
        from autorl_gym.trainers.kernels import load_kernels

        load_kernels()  # one clear RuntimeError (no compiler, failed build) now, not mid-run
        return name
    if name == "auto":
        name = "fused" if on_cpu and fused_available() else "stacked"
        logger.info("trainer='auto' resolved to %r on %s", name, device)
    return name


def make_trainer(
    name: str,
    cfg: TD3Config,
    device: str | torch.device = "cpu",
    algorithm: str = "td3",
    dqn_cfg=None,
    cuda_graphs: bool = True,
    tf32: bool = False,
    keep_learner: bool = False,
) -> Trainer:
    """The backend called ``name`` (see ``RunConfig.trainer``; ``"auto"`` is resolved for ``device``); for
    ``algorithm="dqn"`` the DQN reference trainer with ``dqn_cfg`` (a ``DQNConfig``). ``cuda_graphs``: the stacked
    backend's CUDA graphs (``RunConfig.cuda_graphs``); ``tf32``: any backend's CUDA matmuls in TF32
    (``RunConfig.tf32``); ``keep_learner``: the reference keeps each member's targets and optimisers between
    phases (``RunConfig.reset_learner=False``)."""
    resolved = resolve_trainer(name, device, algorithm, keep_learner=keep_learner)
    trainer = _backend(resolved, cfg, algorithm, dqn_cfg, cuda_graphs, keep_learner)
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


def _backend(name: str, cfg: TD3Config, algorithm: str, dqn_cfg, cuda_graphs: bool, keep_learner: bool) -> Trainer:
    if algorithm == "dqn":
        from autorl_gym.config import DQNConfig
        from autorl_gym.trainers.dqn import DQNTrainer
        from autorl_gym.trainers.dqn_stacked import StackedDQNTrainer

        dqn_cfg = dqn_cfg if dqn_cfg is not None else DQNConfig()
        return StackedDQNTrainer(dqn_cfg) if name == "stacked" else DQNTrainer(dqn_cfg, keep_learner)
    if name == "sequential":
        from autorl_gym.trainers.sequential import SequentialTrainer

        return SequentialTrainer(cfg, keep_learner)
    if name == "stacked":
        from autorl_gym.trainers.stacked import StackedTrainer

        return StackedTrainer(cfg, cuda_graphs=cuda_graphs)
    from autorl_gym.trainers.fused import FusedTrainer

    return FusedTrainer(cfg)


__all__ = ["BACKENDS", "Trainer", "TrainStats", "fused_available", "make_trainer", "resolve_trainer"]
