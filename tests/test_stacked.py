"""The stacked trainer backends (stacked, fused) must compute what the sequential reference computes."""

from __future__ import annotations

import platform
import sys

import numpy as np
import pytest
import torch
from tiny import HIGH, LOW, agents_from_specs, make_replay, max_weight_diff

import autorl_gym.algorithms.td3.backends as trainers
import autorl_gym.searl as searl_module
from autorl_gym.algorithms.td3 import TD3Agent, TD3Config, fused_available, kernels, make_trainer
from autorl_gym.algorithms.td3.fused import FusedTrainer
from autorl_gym.algorithms.td3.sequential import SequentialTrainer
from autorl_gym.algorithms.td3.stacked import BatchedAdam, StackedTrainer
from autorl_gym.config import SEARLConfig
from autorl_gym.networks import EvolvableMLP
from autorl_gym.stacking import LN_EPS, StackedMLP, masked_layer_norm
from autorl_gym.trainers import phase
from autorl_gym.trainers.base import keep_freed_memory

NEEDS_CXX = pytest.mark.skipif(kernels.find_cxx_compiler() is None, reason="the fused kernels need a C++ compiler")
STACKED_BACKENDS = ["stacked", pytest.param("fused", marks=NEEDS_CXX)]

# Mixed depths, widths, activations (actor and critics differ) and learning rates.
SPECS = [
    ([32], "relu", "tanh", 1e-3, 2e-3),
    ([48], "tanh", "relu", 5e-4, 1e-3),
    ([24], "elu", "elu", 3e-3, 1e-4),
    ([32, 16], "elu", "relu", 1e-3, 1e-3),
    ([16, 40], "relu", "tanh", 2e-4, 4e-3),
]


def make_agents(layer_norm: bool = True) -> list[TD3Agent]:
    return agents_from_specs(SPECS, layer_norm)


@pytest.mark.parametrize("backend", STACKED_BACKENDS)
@pytest.mark.parametrize(
    "layer_norm, block, option",
    [
        (True, 100, None),
        (False, 100, None),
        (True, 5, None),
        (True, 100, {"grad_clip": 0.05}),
        (False, 5, {"grad_clip": 0.05}),
        (True, 100, {"preactivation_penalty": 0.5}),
        (False, 5, {"preactivation_penalty": 0.5, "grad_clip": 0.05}),
    ],
)
def test_stacked_backends_match_sequential(layer_norm, block, option, backend, monkeypatch):
    # block=5: the 12 updates' batches and noise come in draws of 5, 5 and 2 (policy delay across draws).
    # option: a gradient clamp small enough to act, a pre-activation penalty; each really changes the
    # reference's training (checked below), so it is proven the same in every backend.
    monkeypatch.setattr(phase, "DRAW_BLOCK", block)
    replay = make_replay()
    agents = make_agents(layer_norm)
    seq = [a.clone() for a in agents]
    bat = [a.clone() for a in agents]
    seeds = [101, 102, 103, 104, 105]
    cfg = TD3Config(batch_size=32, **(option or {}))
    seq_stats = SequentialTrainer(cfg).train(seq, replay, 12, seeds)
    trainer = make_trainer(backend, cfg)
    assert trainer.name == backend
    bat_stats = trainer.train(bat, replay, 12, seeds)
    for s, b, original in zip(seq, bat, agents):
        assert max_weight_diff(s, original) > 1e-4  # training really changed the weights
        assert max_weight_diff(s, b) < 1e-5
        assert s.hidden_sizes == b.hidden_sizes
    for s, b in zip(seq_stats, bat_stats):
        assert s.value_loss == pytest.approx(b.value_loss, rel=1e-4)
        assert s.actor_loss == pytest.approx(b.actor_loss, rel=1e-4, abs=1e-6)
        assert not b.diverged
    if option is not None:  # in the reference, the option changed every member's training
        without = [a.clone() for a in agents]
        SequentialTrainer(TD3Config(batch_size=32)).train(without, replay, 12, seeds)
        for s, u in zip(seq, without):
            assert max_weight_diff(s, u) > 1e-4


def test_stacked_forward_matches_modules():
    g = torch.Generator().manual_seed(1)
    nets = [
        EvolvableMLP(5, 2, [16, 8], activation="relu", generator=g),
        EvolvableMLP(5, 2, [24, 8], activation="tanh", generator=g),
        EvolvableMLP(5, 2, [8, 12], activation="elu", generator=g),
    ]
    nets.append(EvolvableMLP(5, 2, [20, 4], activation="relu", generator=g))
    stack = StackedMLP(nets, torch.device("cpu"), blocks=[(0, 2), (2, 4)])
    assert stack.order == [0, 1, 3, 2]  # sorted by activation within each block
    x = torch.randn(4, 7, 5, generator=g)
    out = stack.forward(stack.params, x)
    for i, net in enumerate(nets):
        torch.testing.assert_close(out[i], net(x[i]), atol=1e-6, rtol=1e-5)
    # One block forwards just its members, inputs and outputs in the caller's order.
    torch.testing.assert_close(stack.forward(stack.params, x[2:], block=1), out[2:], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(stack.forward(stack.params, x[:2], block=0), out[:2], atol=1e-6, rtol=1e-5)


# (mean, std) of the pre-activations: up to a mean/std ratio of 10^4.
LN_RATIOS = [(1.0, 1.0), (10.0, 0.1), (30.0, 0.01), (100.0, 0.01)]


def ln_tolerance(mean: float, std: float) -> float:
    """1e-3, or 4 float32 ulps of ``mean`` in units of ``std`` where that is larger.

    A float32 mean is off by half an ulp at best, and every output by that over std: at 100/0.01
    one ulp of 100 is 7.6e-4 std, and torch's own float32 layer_norm is off by 1.1e-3 to 1.7e-3
    there (5 seeds), so 1e-3 cannot be met; the bound is 3.1e-3 there, 1e-3 at the other ratios.
    """
    return max(1e-3, 4 * float(np.spacing(np.float32(mean))) / std)


def ln_case(mean: float, std: float):
    """M=2 members, B=64 rows, padded width 500; member 0 has 128 real units, member 1 all 500.

    Returns ``h`` (mean + std * N(0, 1) on real units, 0 on padded ones), the real-unit mask
    ``(M, 1, W)``, the counts ``(M,)`` and the float64 LayerNorm of each member's real units.
    """
    m, b, w, sizes = 2, 64, 500, [128, 500]
    counts = torch.tensor(sizes)
    mask = (torch.arange(w)[None, :] < counts[:, None]).float()[:, None, :]
    g = torch.Generator().manual_seed(0)
    h = ((mean + std * torch.randn(m, b, w, generator=g)) * mask).float()
    reference = torch.zeros(m, b, w, dtype=torch.float64)
    for i, n in enumerate(sizes):
        real = h[i, :, :n].double()
        mu = real.mean(-1, keepdim=True)
        var = ((real - mu) ** 2).mean(-1, keepdim=True)
        reference[i, :, :n] = (real - mu) / torch.sqrt(var + LN_EPS)
    return h, mask, counts, reference


@pytest.mark.parametrize("mean, std", LN_RATIOS)
def test_masked_layer_norm_is_precise_at_large_mean_to_std_ratios(mean, std):
    """The masked LayerNorm stays within float32 rounding of float64 on real units (:func:`ln_tolerance`),
    padded outputs exactly 0.

    (The one-pass formula var = E[h^2] - E[h]^2 gave 6.7 at 30/0.01 and NaN at 100/0.01.)
    """
    h, mask, counts, reference = ln_case(mean, std)
    gain = mask[:, 0, :].clone()  # 1 on real units, 0 on padded units
    shift = torch.zeros_like(gain)
    out = masked_layer_norm(h, mask, counts.float()[:, None, None], gain, shift, padded=True)
    real = mask.expand_as(h).bool()
    assert torch.isfinite(out).all()
    assert (out.double() - reference)[real].abs().max().item() < ln_tolerance(mean, std)
    assert torch.all(out[~real] == 0)


@pytest.mark.parametrize("layer_norm", [True, False])
def test_padded_units_stay_zero_through_training(layer_norm):
    g = torch.Generator().manual_seed(2)
    nets = [
        EvolvableMLP(4, 1, [8, 6], layer_norm=layer_norm, generator=g),
        EvolvableMLP(4, 1, [20, 10], layer_norm=layer_norm, generator=g),
    ]
    stack = StackedMLP(nets, torch.device("cpu"))
    opt = BatchedAdam(stack.params, torch.tensor([1e-2, 1e-2]))
    x = torch.randn(2, 16, 4, generator=g)
    y = torch.randn(2, 16, 1, generator=g)
    for _ in range(25):
        loss = ((stack.forward(stack.params, x) - y) ** 2).mean(dim=(1, 2)).sum()
        opt.step(torch.autograd.grad(loss, stack.params))
    params = iter(stack.params)
    for layer, (small, _) in enumerate([(8, 20), (6, 10)]):
        weight, bias = next(params), next(params)
        assert torch.all(weight[0, small:, :] == 0) and torch.all(bias[0, small:] == 0)
        if layer == 1:  # the padded inputs of the second layer (from layer 0's padded units)
            assert torch.all(weight[0, :, 8:] == 0)
        if layer_norm:
            gain, shift = next(params), next(params)
            assert torch.all(gain[0, small:] == 0) and torch.all(shift[0, small:] == 0)
    out_weight = next(params)
    assert torch.all(out_weight[0, :, 6:] == 0)
    assert out_weight[0, :, :6].abs().sum() > 0  # the real part did train


def test_batched_adam_matches_torch_adam():
    g = torch.Generator().manual_seed(3)
    init = torch.randn(3, 4, 5, generator=g)
    lrs = [1e-3, 5e-3, 1e-4]
    stacked = init.clone().requires_grad_(True)
    opt = BatchedAdam([stacked], torch.tensor(lrs))
    singles = [init[i].clone().requires_grad_(True) for i in range(3)]
    torch_opts = [torch.optim.Adam([p], lr=lr) for p, lr in zip(singles, lrs)]
    for _ in range(10):
        grads = torch.randn(3, 4, 5, generator=g)
        opt.step([grads])
        for i, (p, o) in enumerate(zip(singles, torch_opts)):
            p.grad = grads[i].clone()
            o.step()
    for i in range(3):
        torch.testing.assert_close(stacked[i].detach(), singles[i].detach(), atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("backend", STACKED_BACKENDS)
def test_growth_after_stacked_phase_keeps_weights(backend):
    replay = make_replay()
    agents = make_agents()
    make_trainer(backend, TD3Config(batch_size=16)).train(agents, replay, 6, [1, 2, 3, 4, 5])
    agent = agents[0]
    before = agent.actor.hidden[0].weight.detach().clone()
    out_before = agent.actor.out.weight.detach().clone()
    agent.actor.add_nodes(0, 8, generator=torch.Generator().manual_seed(0))
    assert torch.equal(agent.actor.hidden[0].weight[:32], before)
    assert torch.equal(agent.actor.out.weight[:, :32], out_before)
    # And the grown agent trains stacked again next to the others.
    stats = make_trainer(backend, TD3Config(batch_size=16)).train(agents, replay, 4, [6, 7, 8, 9, 10])
    assert not any(s.diverged for s in stats)


def test_make_trainer_names(monkeypatch):
    cfg = TD3Config()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # resolving names only: no GPU is touched
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert isinstance(make_trainer("sequential", cfg), SequentialTrainer)
    assert isinstance(make_trainer("stacked", cfg), StackedTrainer)
    assert isinstance(make_trainer("auto", cfg, device="cuda"), StackedTrainer)  # off the CPU: stacked
    if fused_available():
        assert isinstance(make_trainer("fused", cfg), FusedTrainer)
        assert isinstance(make_trainer("auto", cfg), FusedTrainer)
    else:
        assert isinstance(make_trainer("auto", cfg), StackedTrainer)
    for bad in ("fast", "batched"):  # "batched" no longer exists
        with pytest.raises(ValueError, match=f"'{bad}'"):
            make_trainer(bad, cfg)
    with pytest.raises(ValueError, match="CPU"):
        make_trainer("fused", cfg, device="cuda")


def test_auto_falls_back_to_stacked_without_kernels(monkeypatch):
    monkeypatch.setattr(trainers, "fused_available", lambda: False)
    assert trainers.resolve_trainer("auto", "cpu") == "stacked"
    trainer = make_trainer("auto", TD3Config())
    assert isinstance(trainer, StackedTrainer)
    assert trainer.chunk_floats == StackedTrainer.AUTO_CHUNK_FLOATS


def test_fused_trainer_needs_a_cxx_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(tmp_path))  # no cached build to fall back on
    monkeypatch.setattr(kernels, "find_cxx_compiler", lambda: None)
    monkeypatch.setattr(kernels, "load_kernels", kernels.load_kernels.__wrapped__)  # not the cached library
    with pytest.raises(RuntimeError, match=r"C\+\+ compiler"):
        FusedTrainer(TD3Config())
    with pytest.raises(RuntimeError, match=r"C\+\+ compiler"):
        make_trainer("fused", TD3Config())
    # "auto" does not fail: it falls back to the stacked backend.
    monkeypatch.setattr(trainers, "fused_available", trainers.fused_available.__wrapped__)
    assert trainers.fused_available() is False
    assert isinstance(make_trainer("auto", TD3Config()), StackedTrainer)
    assert list(tmp_path.iterdir()) == []


def test_keep_freed_memory_is_opt_in(monkeypatch):
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert keep_freed_memory()
    calls = []
    monkeypatch.setattr(searl_module, "keep_freed_memory", lambda: calls.append(True) or True)

    def build(**kwargs) -> None:
        cfg = SEARLConfig.from_kwargs(
            task="Pendulum-v1", population_size=2, hidden_sizes=[8], budget=2000, min_eval_steps=50, **kwargs
        )
        searl_module.SEARL(cfg, seed=0)

    build()  # the default config does not touch the allocator
    assert calls == []
    build(keep_freed_memory=False)
    assert calls == []
    build(keep_freed_memory=True)
    assert calls == [True]


def test_chunks_group_by_depth_cap_size_and_keep_wide_members_alone():
    g = torch.Generator().manual_seed(5)
    hidden = [[64], [64], [64, 32], [300], [64], [32, 32]]
    agents = [TD3Agent(3, LOW, HIGH, h, generator=g) for h in hidden]
    # the stacked update: two [64] members per chunk, [300] (wider than 256) alone
    trainer = StackedTrainer(TD3Config(batch_size=100), chunk_floats=2 * 100 * 64 * 2)
    chunks = trainer.chunks(agents)
    assert sorted(i for c in chunks for i in c) == list(range(6))
    assert [3] in chunks  # wider than max_width: alone
    for chunk in chunks:
        assert len({len(agents[i].hidden_sizes) for i in chunk}) == 1 and len(chunk) <= 2
    stats = trainer.train(agents, make_replay(), 3, list(range(6)))
    assert all(not s.diverged and s.steps == 3 for s in stats)


def test_chunk_cap_default_depends_on_the_backend_and_bad_values_are_refused():
    cfg = TD3Config()
    stacked = StackedTrainer(cfg)
    assert stacked.chunk_floats == StackedTrainer.AUTO_CHUNK_FLOATS == 2**19
    assert stacked.max_width == StackedTrainer.AUTO_MAX_WIDTH == 256
    assert StackedTrainer(cfg, chunk_floats=None).chunk_floats is None
    assert StackedTrainer(cfg, max_width=None).max_width is None
    backends = [StackedTrainer]
    if kernels.find_cxx_compiler() is not None:  # fused: one stack per depth, wide members stacked too
        fused = FusedTrainer(cfg)
        assert fused.chunk_floats is None and fused.max_width is None
        assert FusedTrainer(cfg, chunk_floats=2**19).chunk_floats == 2**19
        backends.append(FusedTrainer)
    for backend in backends:
        for bad in (0, -5, 2.5, "big"):
            with pytest.raises(ValueError, match="chunk_floats"):
                backend(cfg, chunk_floats=bad)
            with pytest.raises(ValueError, match="max_width"):
                backend(cfg, max_width=bad)


WIDE_SPECS = [  # the paper's scale: members at the 500-unit cap, at 3 layers, and wide 2-layer ones
    ([500], "relu", "tanh", 1e-3, 2e-3),
    ([500], "tanh", "relu", 3e-4, 1e-3),
    ([96, 80, 64], "elu", "relu", 1e-3, 1e-3),
    ([128, 100, 60], "relu", "elu", 2e-3, 5e-4),
    ([400, 300], "relu", "relu", 1e-3, 1e-3),
    ([256, 500], "tanh", "elu", 5e-4, 3e-3),
]


@pytest.mark.parametrize("backend", STACKED_BACKENDS)
def test_stacked_backends_match_sequential_at_the_papers_wide_sizes(backend):
    """Wide members stacked (``max_width=None``: on a CPU they would train alone by default) match the reference:
    weights within 5e-5 (measured at most 1.2e-5 stacked, 6.3e-6 fused: Adam turns rounding noise in near-zero
    gradients into steps of up to the learning rate, so it is wider than the 1e-5 of small sizes), losses 1e-4."""
    replay = make_replay()
    agents = agents_from_specs(WIDE_SPECS)
    seq = [a.clone() for a in agents]
    bat = [a.clone() for a in agents]
    seeds = list(range(201, 201 + len(agents)))
    cfg = TD3Config(batch_size=32)
    seq_stats = SequentialTrainer(cfg).train(seq, replay, 6, seeds)
    trainer = make_trainer(backend, cfg)
    trainer.max_width = trainer.max_padding = None
    assert all(len(chunk) > 1 for chunk in trainer.chunks(bat))  # every wide member really is stacked
    bat_stats = trainer.train(bat, replay, 6, seeds)
    for s, b, original in zip(seq, bat, agents):
        assert max_weight_diff(s, original) > 1e-4
        assert max_weight_diff(s, b) < 5e-5
    for s, b in zip(seq_stats, bat_stats):
        assert s.value_loss == pytest.approx(b.value_loss, rel=1e-4)
        assert s.actor_loss == pytest.approx(b.actor_loss, rel=1e-4, abs=1e-6)


def test_stacks_split_by_width_only_where_padding_wastes_much_arithmetic():
    g = torch.Generator().manual_seed(5)
    cfg = TD3Config(batch_size=100)
    trainer = StackedTrainer(cfg, chunk_floats=None, max_width=None, max_padding=1.25)

    def chunks(hidden):
        agents = [TD3Agent(17, -np.ones(6, np.float32), np.ones(6, np.float32), h, generator=g) for h in hidden]
        return sorted(sorted(hidden[i] for i in c) for c in trainer.chunks(agents))

    # [128]-[192]: a stack pads to 1.5x the work, but that waste is cheaper than another stack's calls.
    assert chunks([[128], [192], [160], [128]]) == [[[128], [128], [160], [192]]]
    # Wide, mixed 2-layer members: similar widths stack, [260, 280] is not padded to [480, 500].
    assert chunks([[480, 500], [260, 280], [470, 490], [250, 290]]) == [
        [[250, 290], [260, 280]],
        [[470, 490], [480, 500]],
    ]
    assert chunks([[400, 300]] * 3) == [[[400, 300]] * 3]  # equal members: one stack
    assert StackedTrainer(cfg).max_padding is None  # the autograd update's default: one stack per depth
    for bad in (0.5, -1, "wide"):
        with pytest.raises(ValueError, match="max_padding"):
            StackedTrainer(cfg, max_padding=bad)


@NEEDS_CXX
def test_fused_split_by_width_matches_sequential():
    """The fused default splits wide mixed members by width; each stack still computes the reference's numbers."""
    g = torch.Generator().manual_seed(2)
    hidden = [[480, 500], [260, 280], [470, 490], [250, 290]]
    agents = [TD3Agent(3, LOW, HIGH, h, generator=g) for h in hidden]
    seq, fused = [a.clone() for a in agents], [a.clone() for a in agents]
    trainer = FusedTrainer(TD3Config())
    assert len(trainer.chunks(fused)) == 2
    replay, seeds = make_replay(), [4, 5, 6, 7]
    SequentialTrainer(TD3Config()).train(seq, replay, 4, seeds)
    trainer.train(fused, replay, 4, seeds)
    for s, f, original in zip(seq, fused, agents):
        assert max_weight_diff(s, original) > 1e-4
        assert max_weight_diff(s, f) < 5e-5
