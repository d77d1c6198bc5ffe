"""The batched trainer backend must compute what the sequential reference computes."""

from __future__ import annotations

import platform
import shutil
import sys

import pytest
import torch
from tiny import HIGH, LOW, make_replay, max_weight_diff

from autorl_gym.algorithms import td3
from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.batched import BatchedAdam, BatchedTrainer, StackedMLP, find_cxx_compiler, keep_freed_memory
from autorl_gym.config import TD3Config
from autorl_gym.networks import EvolvableMLP
from autorl_gym.training import SequentialTrainer, make_trainer

NEEDS_CXX = pytest.mark.skipif(find_cxx_compiler() is None, reason="the fused kernels need a C++ compiler")

# Mixed depths, widths, activations (actor and critics differ) and learning rates.
SPECS = [
    ([32], "relu", "tanh", 1e-3, 2e-3),
    ([48], "tanh", "relu", 5e-4, 1e-3),
    ([24], "elu", "elu", 3e-3, 1e-4),
    ([32, 16], "elu", "relu", 1e-3, 1e-3),
    ([16, 40], "relu", "tanh", 2e-4, 4e-3),
]


def make_agents(layer_norm: bool = True) -> list[TD3Agent]:
    g = torch.Generator().manual_seed(0)
    agents = []
    for hidden, actor_act, critic_act, actor_lr, critic_lr in SPECS:
        agent = TD3Agent(
            3,
            LOW,
            HIGH,
            hidden,
            activation=actor_act,
            layer_norm=layer_norm,
            actor_lr=actor_lr,
            critic_lr=critic_lr,
            generator=g,
        )
        agent.critic_1.set_activation(critic_act)
        agents.append(agent)
    return agents


@pytest.mark.parametrize("fused", [False, pytest.param(True, marks=NEEDS_CXX)])
@pytest.mark.parametrize("layer_norm, block", [(True, 100), (False, 100), (True, 5)])
def test_batched_matches_sequential(layer_norm, block, fused, monkeypatch):
    # block=5: the 12 updates' batches and noise come in draws of 5, 5 and 2 (policy delay across draws)
    monkeypatch.setattr(td3, "DRAW_BLOCK", block)
    replay = make_replay()
    agents = make_agents(layer_norm)
    seq = [a.clone() for a in agents]
    bat = [a.clone() for a in agents]
    seeds = [101, 102, 103, 104, 105]
    cfg = TD3Config(batch_size=32)
    seq_stats = SequentialTrainer(cfg).train(seq, replay, 12, seeds)
    bat_stats = BatchedTrainer(cfg, fused=fused).train(bat, replay, 12, seeds)
    for s, b, original in zip(seq, bat, agents):
        assert max_weight_diff(s, original) > 1e-4  # training really changed the weights
        assert max_weight_diff(s, b) < 1e-5
        assert s.hidden_sizes == b.hidden_sizes
    for s, b in zip(seq_stats, bat_stats):
        assert s.critic_loss == pytest.approx(b.critic_loss, rel=1e-4)
        assert s.actor_loss == pytest.approx(b.actor_loss, rel=1e-4, abs=1e-6)
        assert not b.diverged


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
    for layer, (small, big) in enumerate([(8, 20), (6, 10)]):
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


@pytest.mark.parametrize("fused", [False, pytest.param(True, marks=NEEDS_CXX)])
def test_growth_after_batched_phase_keeps_weights(fused):
    replay = make_replay()
    agents = make_agents()
    BatchedTrainer(TD3Config(batch_size=16), fused=fused).train(agents, replay, 6, [1, 2, 3, 4, 5])
    agent = agents[0]
    before = agent.actor.hidden[0].weight.detach().clone()
    out_before = agent.actor.out.weight.detach().clone()
    agent.actor.add_nodes(0, 8, generator=torch.Generator().manual_seed(0))
    assert torch.equal(agent.actor.hidden[0].weight[:32], before)
    assert torch.equal(agent.actor.out.weight[:, :32], out_before)
    # And the grown agent trains batched again next to the others.
    stats = BatchedTrainer(TD3Config(batch_size=16), fused=fused).train(agents, replay, 4, [6, 7, 8, 9, 10])
    assert not any(s.diverged for s in stats)


def test_make_trainer_names():
    cfg = TD3Config()
    assert isinstance(make_trainer("batched", cfg), BatchedTrainer)
    assert isinstance(make_trainer("sequential", cfg), SequentialTrainer)
    if find_cxx_compiler() is not None:
        assert make_trainer("fused", cfg).fused
    with pytest.raises(ValueError, match="'fast'"):
        make_trainer("fast", cfg)


def test_fused_trainer_needs_a_cxx_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(tmp_path))  # no cached build to fall back on
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    from autorl_gym import fused

    monkeypatch.setattr(fused, "load_kernels", fused.load_kernels.__wrapped__)
    with pytest.raises(RuntimeError, match="C\\+\\+ compiler"):
        BatchedTrainer(TD3Config(), fused=True)


def test_allocator_keeps_freed_memory_unless_told_not_to(monkeypatch):
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert keep_freed_memory()
    monkeypatch.setenv("AUTORL_GYM_MALLOPT", "0")
    assert not keep_freed_memory()


def test_chunks_group_by_depth_cap_size_and_keep_wide_members_alone():
    g = torch.Generator().manual_seed(5)
    hidden = [[64], [64], [64, 32], [300], [64], [32, 32]]
    agents = [TD3Agent(3, LOW, HIGH, h, generator=g) for h in hidden]
    # the autograd update: two [64] members per chunk, [300] (wider than 256) alone
    trainer = BatchedTrainer(TD3Config(batch_size=100), chunk_floats=2 * 100 * 64 * 2, fused=False)
    chunks = trainer.chunks(agents)
    assert sorted(i for c in chunks for i in c) == list(range(6))
    assert [3] in chunks  # wider than max_width: alone
    for chunk in chunks:
        assert len({len(agents[i].hidden_sizes) for i in chunk}) == 1 and len(chunk) <= 2
    stats = trainer.train(agents, make_replay(), 3, list(range(6)))
    assert all(not s.diverged and s.steps == 3 for s in stats)


def test_chunk_cap_default_depends_on_the_backend_and_bad_values_are_refused():
    cfg = TD3Config()
    assert BatchedTrainer(cfg, fused=False).chunk_floats == BatchedTrainer.EAGER_CHUNK_FLOATS
    assert BatchedTrainer(cfg, chunk_floats=None).chunk_floats is None
    if find_cxx_compiler() is not None:
        assert BatchedTrainer(cfg, fused=True).chunk_floats is None
    for bad in (0, -5, 2.5, "big"):
        with pytest.raises(ValueError, match="chunk_floats"):
            BatchedTrainer(cfg, chunk_floats=bad)
        with pytest.raises(ValueError, match="max_width"):
            BatchedTrainer(cfg, max_width=bad)
    assert BatchedTrainer(cfg, fused=False).max_width == BatchedTrainer.EAGER_MAX_WIDTH
    if find_cxx_compiler() is not None:  # fused, wide members stack too
        assert BatchedTrainer(cfg, fused=True).max_width is None
