"""The GPU path's launch-overhead removal (CUDA graphs) and TF32 option, checked on the CPU.

No GPU runs these tests. What they pin: the update the graphs capture is graph-safe (it reads its inputs
only from its arguments and keeps its state in tensors), the warm-up / capture / replay protocol computes
exactly what the eager phase computes, a failed capture falls back with one log line, and TF32 is scoped.
A stand-in for the CUDA API records a capture as a function and replays it by calling it on the static
inputs, so a phase that mixed up its inputs (e.g. trained on the first batch again) would fail here.
"""

from __future__ import annotations

import contextlib
import logging

import pytest
import torch
from tiny import agents_from_specs, make_replay, max_weight_diff

import autorl_gym.algorithms.td3.stacked as stacked_module
import autorl_gym.trainers.graphs as graphs
from autorl_gym.algorithms.td3 import TD3Config, make_trainer
from autorl_gym.algorithms.td3.stacked import StackedTrainer

SPECS = [
    ([32], "relu", "tanh", 1e-3, 2e-3),
    ([48], "tanh", "relu", 5e-4, 1e-3),
    ([24, 16], "elu", "elu", 3e-3, 1e-4),
    ([16, 40], "relu", "tanh", 2e-4, 4e-3),
]
STEPS = 13  # warm-ups (3 of each kind), both captures, then replays of both kinds


class Stream:
    def wait_stream(self, other) -> None:
        pass


class Graph:
    def __init__(self) -> None:
        self.fn = None
        self.replays = 0

    def replay(self) -> None:
        self.replays += 1
        self.fn()

    def pool(self):
        return "pool"


class FakeCUDA:
    """Records captures instead of running them; ``fail`` makes every capture raise as an uncapturable op does."""

    def __init__(self, fail: bool = False) -> None:
        self.fail = fail
        self.graphs: list[Graph] = []

    Stream = staticmethod(lambda device: Stream())
    current_stream = staticmethod(lambda device: Stream())
    stream = staticmethod(lambda stream: contextlib.nullcontext())
    synchronize = staticmethod(lambda device: None)

    def CUDAGraph(self) -> Graph:  # noqa: N802 (torch's name)
        return Graph()

    def capture(self, graph: Graph, fn, pool, stream) -> None:
        if self.fail:
            raise RuntimeError("operation not permitted when stream is capturing")
        graph.fn = fn  # nothing runs now, as in a real capture
        self.graphs.append(graph)


def weight_diff(a, b) -> float:
    return max(max_weight_diff(x, y) for x, y in zip(a, b))


def train(monkeypatch, cuda=None, cuda_graphs=True):
    if cuda is not None:

        def graphed(update, device, enabled):
            return graphs.GraphedSteps(update, torch.device("cuda"), enabled, cuda=cuda)

        monkeypatch.setattr(stacked_module, "GraphedSteps", graphed)
    agents = agents_from_specs(SPECS, True)
    stats = StackedTrainer(TD3Config(), cuda_graphs=cuda_graphs).train(agents, make_replay(), STEPS, [3, 4, 5, 6])
    return agents, stats


def test_adam_keeps_its_step_count_on_the_device_only_where_graphs_run():
    """The step count a captured Adam step reads must be a tensor (a Python number would be baked into the graph);
    both kinds give the same numbers bit for bit."""
    torch.manual_seed(0)
    start = [torch.randn(3, 4), torch.randn(3)]
    lr = torch.tensor([1e-3, 2e-3, 5e-4])
    results = []
    for device_step in (False, True):
        params = [p.clone() for p in start]
        opt = stacked_module.BatchedAdam(params, lr, device_step=device_step)
        assert isinstance(opt.step_count, torch.Tensor) == device_step
        g = torch.Generator().manual_seed(1)
        for _ in range(50):
            opt.step([torch.randn(p.shape, generator=g) for p in params])
        results.append(params)
    assert all(torch.equal(a, b) for a, b in zip(*results))


def test_capture_and_replay_compute_exactly_the_eager_phase(monkeypatch):
    eager, eager_stats = train(monkeypatch, cuda_graphs=False)
    cuda = FakeCUDA()
    graphed, graphed_stats = train(monkeypatch, cuda)
    assert len(cuda.graphs) == 4  # one per kind (critic only, critic + actor) in each of the two depth stacks
    # Per stack: 3 + 3 warm-ups, the two capturing steps replay at once, so 13 - 6 = 7 replays in all.
    assert sum(g.replays for g in cuda.graphs) == 2 * (STEPS - 2 * graphs.WARMUP)
    assert weight_diff(eager, graphed) == 0.0
    assert [s.value_loss for s in eager_stats] == [s.value_loss for s in graphed_stats]
    assert [s.actor_loss for s in eager_stats] == [s.actor_loss for s in graphed_stats]


def test_a_failed_capture_goes_on_eagerly_with_one_log_line(monkeypatch, caplog):
    graphs._said.clear()
    eager, _ = train(monkeypatch, cuda_graphs=False)
    with caplog.at_level(logging.WARNING, logger=graphs.__name__):
        fallen, _ = train(monkeypatch, FakeCUDA(fail=True))
        train(monkeypatch, FakeCUDA(fail=True))  # a second phase: no second line
    lines = [r.getMessage() for r in caplog.records if "cuda_graphs" in r.getMessage()]
    assert len(lines) == 1 and "capture failed" in lines[0] and "eagerly" in lines[0]
    assert weight_diff(eager, fallen) == 0.0


def test_on_a_cpu_graphs_are_off_with_one_log_line(monkeypatch, caplog):
    graphs._said.clear()
    with caplog.at_level(logging.INFO, logger=graphs.__name__):
        on, _ = train(monkeypatch, cuda_graphs=True)
        train(monkeypatch, cuda_graphs=True)
    off, _ = train(monkeypatch, cuda_graphs=False)
    lines = [r.getMessage() for r in caplog.records if "cuda_graphs" in r.getMessage()]
    assert lines == ["cuda_graphs: the device is cpu, not CUDA; training phases run eagerly"]
    assert weight_diff(on, off) == 0.0


def test_tf32_is_scoped_to_cuda_phases():
    saved = torch.backends.cuda.matmul.fp32_precision
    with graphs.matmul_precision(True, torch.device("cpu")):
        assert torch.backends.cuda.matmul.fp32_precision == saved
    with graphs.matmul_precision(True, torch.device("cuda")):  # only sets flags: runs without a GPU
        assert torch.backends.cuda.matmul.fp32_precision == "tf32"
        assert torch.backends.cudnn.conv.fp32_precision == "tf32"
    assert torch.backends.cuda.matmul.fp32_precision == saved
    # On a CPU the option changes nothing: the plain backend comes back.
    assert type(make_trainer("stacked", TD3Config(), "cpu", tf32=True)) is StackedTrainer


def test_gpu_chunking_default_is_one_stack_per_depth():
    trainer = StackedTrainer(TD3Config())
    assert trainer.chunk_floats == StackedTrainer.AUTO_CHUNK_FLOATS and trainer.chunk_floats_on_gpu is None
    assert StackedTrainer(TD3Config(), chunk_floats=1000).chunk_floats_on_gpu == 1000


@pytest.mark.parametrize("steps", [1, 5])
def test_phases_shorter_than_the_warm_up_never_capture(monkeypatch, steps):
    cuda = FakeCUDA()
    monkeypatch.setattr(
        stacked_module, "GraphedSteps", lambda u, d, e: graphs.GraphedSteps(u, torch.device("cuda"), e, cuda=cuda)
    )
    agents = agents_from_specs(SPECS[:2], True)
    StackedTrainer(TD3Config()).train(agents, make_replay(), steps, [1, 2])
    assert cuda.graphs == []
