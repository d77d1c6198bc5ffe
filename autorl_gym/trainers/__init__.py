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

``"auto"`` is resolved once, by :func:`resolve_trainer`, when a run starts. DQN's backends are
:mod:`~autorl_gym.trainers.dqn` (the reference) and :mod:`~autorl_gym.trainers.dqn_stacked`; each algorithm
names and builds its own (:mod:`autorl_gym.algorithms`).

Changing an update
------------------
The readable update is the reference: :func:`autorl_gym.algorithms.td3.td3_update` (DQN:
:func:`autorl_gym.algorithms.dqn.dqn_update`). A change of it must be made in every backend of that algorithm, or
the tests that hold each backend to the reference fail:

* TD3 stacked: :func:`~autorl_gym.trainers.stacked.critic_losses` / ``actor_losses`` (autograd), checked by
  ``tests/test_stacked.py::test_stacked_backends_match_sequential`` and
  ``test_stacked_backends_match_sequential_at_the_papers_wide_sizes``;
* TD3 fused: the hand-written gradients in :mod:`~autorl_gym.trainers.fused` and the C kernels in
  ``kernels.c`` behind their checked boundary (:mod:`~autorl_gym.trainers.kernels`), checked by
  ``tests/test_fused.py::test_backward_matches_autograd`` and ``test_stacked_phases_match_sequential``;
* SAC stacked and fused: :func:`~autorl_gym.algorithms.sac.train_sac_stacked` (autograd) and
  :func:`~autorl_gym.algorithms.sac.train_sac_fused` (hand-written gradients, the TD3 fused trainer's kernels),
  checked by ``tests/test_sac.py::test_the_stacked_backend_equals_the_reference`` and
  ``test_the_fused_backend_equals_the_reference``;
* DQN stacked: :mod:`~autorl_gym.trainers.dqn_stacked`, checked by
  ``tests/test_dqn_stacked.py::test_stacked_phase_equals_the_reference_for_every_rainbow_switch``;
* a CUDA-graph capture (:mod:`~autorl_gym.trainers.graphs`) replays the stacked update as it is, checked by
  ``tests/test_graphs.py``.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import torch

from autorl_gym.config import TD3Config
from autorl_gym.devices import check_device
from autorl_gym.trainers.graphs import matmul_precision
from autorl_gym.trainers.phase import Replays, TrainStats

if TYPE_CHECKING:
    from autorl_gym.algorithms.base import Agent

logger = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("sequential", "stacked", "fused")
"""The concrete backends (what ``"auto"`` resolves to is one of them)."""


class Trainer(Protocol):
    """Trains a population's agents in place for one SEARL training phase."""

    name: str

    def train(self, agents: Sequence[Agent], replay: Replays, steps: int, seeds: Sequence[int]) -> list[TrainStats]:
        """Train ``agents`` in place, ``steps`` updates each, member ``i`` with ``seeds[i]`` (its batches and
        noise), from ``replay`` (one shared replay, or one per member)."""
        ...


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


def resolve_trainer(name: str, device: str | torch.device, keep_learner: bool = False) -> str:
    """The concrete TD3 backend for ``trainer=name`` on ``device``.

    ``"auto"``: ``"fused"`` on a CPU where the kernels build, else ``"stacked"`` (the reason is logged). A concrete
    name is returned as it is, after checking it can run there: ``"fused"`` needs a CPU and a C++ compiler (one
    clear error otherwise). ``keep_learner`` (``reset_learner=False``): only the reference keeps a member's targets
    and optimisers between phases, so ``"auto"`` is ``"sequential"`` and another concrete name is refused.
    """
    if name not in ("auto", *BACKENDS):
        raise ValueError(f"invalid trainer={name!r}: must be one of {('auto', *BACKENDS)}")
    on_cpu = check_device(device).type == "cpu"
    if keep_learner:
        from autorl_gym.algorithms.base import kept_learner_trainer

        return kept_learner_trainer(name)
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
    cuda_graphs: bool = True,
    tf32: bool = False,
    keep_learner: bool = False,
) -> Trainer:
    """The TD3 backend called ``name`` (see ``RunConfig.trainer``; ``"auto"`` is resolved for ``device``).
    ``cuda_graphs``: the stacked backend's CUDA graphs (``RunConfig.cuda_graphs``); ``tf32``: its CUDA matmuls in
    TF32 (``RunConfig.tf32``); ``keep_learner``: the reference keeps each member's targets and optimisers between
    phases (``RunConfig.reset_learner=False``)."""
    resolved = resolve_trainer(name, device, keep_learner=keep_learner)
    if resolved == "sequential":
        from autorl_gym.trainers.sequential import SequentialTrainer

        trainer = SequentialTrainer(cfg, keep_learner)
    elif resolved == "stacked":
        from autorl_gym.trainers.stacked import StackedTrainer

        trainer = StackedTrainer(cfg, cuda_graphs=cuda_graphs)
    else:
        from autorl_gym.trainers.fused import FusedTrainer

        trainer = FusedTrainer(cfg)
    return with_precision(trainer, device, tf32)


def with_precision(trainer: Trainer, device: str | torch.device, tf32: bool) -> Trainer:
    """``trainer``, its training phases' CUDA matmuls and convolutions in TF32 where ``tf32`` and ``device`` is a
    CUDA device (``RunConfig.tf32``)."""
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


__all__ = [
    "BACKENDS",
    "Trainer",
    "TrainStats",
    "check_device",
    "fused_available",
    "make_trainer",
    "resolve_trainer",
    "with_precision",
]
