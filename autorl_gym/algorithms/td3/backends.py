"""TD3's trainer backends and the rule ``trainer="auto"`` follows:

* ``"sequential"`` (:mod:`~autorl_gym.algorithms.td3.sequential`): the readable reference, one member after another;
* ``"stacked"`` (:mod:`~autorl_gym.algorithms.td3.stacked`): members of one depth stacked, differentiated by
  autograd; the GPU path;
* ``"fused"`` (:mod:`~autorl_gym.algorithms.td3.fused`): the stacked update with hand-written gradients and C
  kernels (:mod:`~autorl_gym.algorithms.td3.kernels`); CPU only, needs a C++ compiler.

Each is held to the reference in a test: ``tests/test_stacked.py::test_stacked_backends_match_sequential`` (and
at the paper's wide sizes), ``tests/test_fused.py::test_backward_matches_autograd`` and
``test_stacked_phases_match_sequential``; a CUDA-graph capture (:mod:`autorl_gym.trainers.graphs`) replays the
stacked update as it is (``tests/test_graphs.py``). A change of :func:`~autorl_gym.algorithms.td3.agent.td3_update`
must be made in every backend, or those tests fail.
"""

from __future__ import annotations

import functools
import logging

import torch

from autorl_gym.algorithms.base import kept_learner_trainer
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.devices import check_device
from autorl_gym.trainers import Trainer, with_precision

logger = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("sequential", "stacked", "fused")
"""TD3's concrete backends (what ``"auto"`` resolves to is one of them)."""


@functools.cache
def fused_available() -> bool:
    """Whether the fused kernels build and load here (the reason is logged once when they do not)."""
    from autorl_gym.algorithms.td3.kernels import load_kernels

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

    :param name: ``"auto"`` or one of :data:`BACKENDS`.
    :param device: the run's device.
    :param keep_learner: ``RunConfig.reset_learner`` is off.
    :raises ValueError: an unknown name, or one that cannot run on ``device``.
    :raises RuntimeError: ``"fused"`` where its kernels do not build.
    """
    if name not in ("auto", *BACKENDS):
        raise ValueError(f"invalid trainer={name!r}: must be one of {('auto', *BACKENDS)}")
    on_cpu = check_device(device).type == "cpu"
    if keep_learner:
        return kept_learner_trainer(name)
    if name == "fused":
        if not on_cpu:
            raise ValueError(f"invalid trainer='fused' for device={str(device)!r}: its kernels run on the CPU only")
        from autorl_gym.algorithms.td3.kernels import load_kernels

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
    """The TD3 backend called ``name`` (``"auto"`` is resolved for ``device``).

    :param name: ``"auto"`` or one of :data:`BACKENDS` (``RunConfig.trainer``).
    :param cfg: TD3's settings.
    :param device: the run's device.
    :param cuda_graphs: the stacked backend's CUDA graphs (``RunConfig.cuda_graphs``).
    :param tf32: its CUDA matmuls in TF32 (``RunConfig.tf32``).
    :param keep_learner: the reference keeps each member's targets and optimisers between phases
        (``RunConfig.reset_learner=False``).
    """
    resolved = resolve_trainer(name, device, keep_learner=keep_learner)
    if resolved == "sequential":
        from autorl_gym.algorithms.td3.sequential import SequentialTrainer

        trainer = SequentialTrainer(cfg, keep_learner)
    elif resolved == "stacked":
        from autorl_gym.algorithms.td3.stacked import StackedTrainer

        trainer = StackedTrainer(cfg, cuda_graphs=cuda_graphs)
    else:
        from autorl_gym.algorithms.td3.fused import FusedTrainer

        trainer = FusedTrainer(cfg)
    return with_precision(trainer, device, tf32)
