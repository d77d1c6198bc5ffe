"""Launch overhead off the GPU path: the stacked update replayed as captured CUDA graphs, and TF32 as an option.

A stacked TD3 update of a population is a few hundred small kernels; on a GPU
their launches, not their arithmetic, set the pace at the start sizes. A CUDA
graph records the kernels of one update once and replays them with a single
launch. :class:`GraphedSteps` does that for a training phase:

- the update is a function ``update(batch, noise, actor_step)`` that reads its
  inputs only from its arguments and changes state only in place (parameters,
  Adam moments, the step count, loss sums): no Python value that changes from
  step to step may enter it, since a graph bakes in what Python computed at
  capture (this is why :class:`~autorl_gym.algorithms.td3.stacked.BatchedAdam` keeps
  its step count in a tensor when graphs run);
- the first ``WARMUP`` updates of each kind (critic only, critic + actor) run
  eagerly on a side stream, as PyTorch asks before a capture; they are real
  updates of the phase, so nothing is computed twice;
- then each kind is captured once into its own graph (a phase's shapes never
  change) and every later update copies its batch and noise into the graph's
  static input tensors and replays it.

Why CUDA graphs and not ``torch.compile``: a population's shapes change every
generation (the architecture operator), so a compiled update would recompile
every generation (docs/speed.md, "On a GPU", has what that cost on the CPU), while a
capture costs one eager update.

Where graphs cannot run (a CPU device, or a capture that fails) the phase runs
eagerly, with the same numbers, and says so in one log line.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator

import torch

logger = logging.getLogger(__name__)

WARMUP = 3
"""Eager updates of each kind before its capture (PyTorch's documented warm-up for whole-update capture)."""


class TorchCUDA:
    """The part of ``torch.cuda`` that :class:`GraphedSteps` uses (the CPU tests replace it with a stand-in that
    records a capture as a call and replays it by calling)."""

    Stream = staticmethod(lambda device: torch.cuda.Stream(device))
    current_stream = staticmethod(lambda device: torch.cuda.current_stream(device))
    stream = staticmethod(lambda stream: torch.cuda.stream(stream))
    synchronize = staticmethod(lambda device: torch.cuda.synchronize(device))
    CUDAGraph = staticmethod(lambda: torch.cuda.CUDAGraph())

    @staticmethod
    def capture(graph, fn: Callable[[], None], pool, stream) -> None:
        """Record ``fn``'s kernels into ``graph`` (nothing runs until ``graph.replay()``)."""
        with torch.cuda.graph(graph, pool=pool, stream=stream):
            fn()


_said: set[str] = set()


def log_once(level: int, message: str, *args) -> None:
    """Log ``message % args`` the first time this process says it (a fallback is news once, not every phase)."""
    text = message % args
    if text not in _said:
        _said.add(text)
        logger.log(level, text)


Update = Callable[[dict[str, torch.Tensor], torch.Tensor, bool], None]


class GraphedSteps:
    """Runs ``update(batch, noise, actor_step)`` eagerly, or (on CUDA) as one captured graph per ``actor_step``.

    :param update: one TD3 update, in place (see the module docstring for what it may not do).
    :param device: where the update runs; graphs only on a CUDA device.
    :param enabled: ask for graphs; on a CPU device this logs one line and runs eagerly.
    :param cuda: the CUDA API used (:class:`TorchCUDA`, or a stand-in in the CPU tests).
    """

    def __init__(self, update: Update, device: torch.device, enabled: bool, cuda=None) -> None:
        self.update = update
        self.cuda = cuda if cuda is not None else TorchCUDA()
        self.enabled = enabled and device.type == "cuda"
        if enabled and device.type != "cuda":
            log_once(logging.INFO, "cuda_graphs: the device is %s, not CUDA; training phases run eagerly", device.type)
        self.graphs: dict[bool, object] = {}
        self.warmups = {False: 0, True: 0}
        self.static: tuple[dict[str, torch.Tensor], torch.Tensor] | None = None
        self.pool = None
        self.device = device
        self.stream = self.cuda.Stream(device) if self.enabled else None

    def __call__(self, batch: dict[str, torch.Tensor], noise: torch.Tensor, actor_step: bool) -> None:
        if not self.enabled:
            self.update(batch, noise, actor_step)
            return
        graph = self.graphs.get(actor_step)
        if graph is None and self.warmups[actor_step] < WARMUP:
            self.warmups[actor_step] += 1
            with self._side_stream():
                self.update(batch, noise, actor_step)
            return
        if graph is None:
            graph = self._capture(batch, noise, actor_step)
            if graph is None:  # the capture failed: eager from here on
                self.update(batch, noise, actor_step)
                return
        static_batch, static_noise = self.static
        for name, tensor in batch.items():
            static_batch[name].copy_(tensor, non_blocking=True)
        static_noise.copy_(noise, non_blocking=True)
        graph.replay()

    @contextlib.contextmanager
    def _side_stream(self) -> Iterator[None]:
        current = self.cuda.current_stream(self.device)
        self.stream.wait_stream(current)
        with self.cuda.stream(self.stream):
            yield
        current.wait_stream(self.stream)

    def _capture(self, batch: dict[str, torch.Tensor], noise: torch.Tensor, actor_step: bool):
        """Record one update of this kind on the static inputs; ``None`` (logged once) where capture fails."""
        if self.static is None:
            self.static = ({name: tensor.clone() for name, tensor in batch.items()}, noise.clone())
        graph = self.cuda.CUDAGraph()
        try:
            self.cuda.synchronize(self.device)
            self.cuda.capture(graph, lambda: self.update(*self.static, actor_step), self.pool, self.stream)
        except RuntimeError as error:  # e.g. an op that cannot be captured; nothing of the update ran
            log_once(logging.WARNING, "cuda_graphs: capture failed (%s); the training phase goes on eagerly", error)
            self.enabled = False
            self.cuda.synchronize(self.device)
            return None
        self.pool = graph.pool()
        self.graphs[actor_step] = graph
        return graph


@contextlib.contextmanager
def matmul_precision(tf32: bool, device: torch.device) -> Iterator[None]:
    """Within: FP32 matmuls and convolutions on CUDA in TF32 if ``tf32`` (restored after); no effect on a CPU.

    TF32 keeps FP32's range but rounds the matmul inputs to a 10-bit mantissa (unit roundoff 2^-11, about
    4.9e-4, against FP32's 6e-8), so a phase agrees with the FP32 reference to roughly 1e-3 relative rather than
    the 5e-5 the FP32 backends are tested to (the expected size from the format).
    """
    if device.type != "cuda" or not tf32:
        yield
        return
    matmul, conv = torch.backends.cuda.matmul, torch.backends.cudnn.conv
    saved = (matmul.fp32_precision, conv.fp32_precision)
    matmul.fp32_precision, conv.fp32_precision = "tf32", "tf32"
    try:
        yield
    finally:
        matmul.fp32_precision, conv.fp32_precision = saved
