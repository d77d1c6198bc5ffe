"""EvolvableCNN: shape arithmetic, validation, mutations keep weights and runnability, head adaptation, seeding."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from autorl_gym.cnn import STRIDE_TABLE, EvolvableCNN, adapt_linear_input
from autorl_gym.networks import NoisyLinear, init_linear_

FRAMES, HW = 4, (84, 84)


def make_net(seed=0, **kwargs) -> EvolvableCNN:
    return EvolvableCNN(FRAMES, HW, generator=torch.Generator().manual_seed(seed), **kwargs)


def frames(n=2, seed=123, hw=HW) -> torch.Tensor:
    """Scaled frames, as the caller passes them: uint8 / 255."""
    raw = torch.randint(0, 256, (n, FRAMES, *hw), generator=torch.Generator().manual_seed(seed), dtype=torch.uint8)
    return raw.float() / 255.0


def params(net: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def rel_change(new: torch.Tensor, old: torch.Tensor) -> float:
    return float((new - old).norm() / old.norm())


def mutate_randomly(net: EvolvableCNN, rng: np.random.Generator) -> dict:
    op = int(rng.integers(4))
    if op == 0:
        return net.add_layer(rng)
    if op == 1:
        return net.add_channels(rng)
    if op == 2:
        return net.change_kernel(rng)
    net.set_activation(["relu", "elu", "tanh"][int(rng.integers(3))])
    return {"change": "activation", "out_features": [net.out_features, net.out_features]}


# ------------------------------------------------------------------ shape
def test_start_network_runs_and_out_features_by_hand():
    net = make_net()
    # 84 -> (84 - 8) / 4 + 1 = 20 -> (20 - 4) / 2 + 1 = 9; 32 channels x 9 x 9
    assert net.output_hw == (9, 9)
    assert net.out_features == 32 * 9 * 9 == 2592
    with torch.no_grad():
        out = net(frames())
    assert out.shape == (2, 2592)
    assert net.channels == [32, 32] and net.kernels == [8, 4] and net.strides == [4, 2]


def test_stride_table_products_are_all_8():
    assert sorted(STRIDE_TABLE) == [1, 2, 3, 4, 5, 6]
    for depth, strides in STRIDE_TABLE.items():
        assert len(strides) == depth and math.prod(strides) == 8
        EvolvableCNN(FRAMES, HW, [8] * depth, [8] + [3] * (depth - 1), strides)  # every depth builds on 84x84


def test_uint8_input_is_refused():
    with pytest.raises(TypeError, match="divide uint8"):
        make_net()(torch.zeros(1, FRAMES, *HW, dtype=torch.uint8))


# ------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"strides": [4, 4]}, r"invalid strides=\[4, 4\]: the product must be 8 \(the paper's 'in sum 8'\), got 16"),
        ({"strides": [8, 1]}, r"invalid strides=\[8, 1\]: each must be 1, 2 or 4"),
        ({"kernels": [8, 7]}, r"invalid kernels=\[8, 7\]: kernel 7 at layer 1"),
        ({"kernels": [4, 8]}, r"invalid kernels=\[4, 8\]: kernel 8 at layer 1"),
        ({"channels": [32, 0]}, r"invalid channels=\[32, 0\]"),
        ({"channels": [32, 300]}, r"invalid channels=\[32, 300\]"),
        ({"input_hw": (16, 16)}, r"input_hw=\[16, 16\] too small .* 16x16 -> 3x3, smaller than layer 1's kernel 4"),
        (
            {"channels": [8] * 7, "kernels": [8] + [3] * 6, "strides": [2, 1, 2, 1, 2, 1, 1]},
            r"invalid depth=7 .*max_conv_layers=6",
        ),
        ({"max_conv_layers": 7}, r"invalid max_conv_layers=7"),
        ({"activation": "gelu"}, r"invalid activation='gelu'"),
    ],
)
def test_bad_configs_raise_one_clear_error(kwargs, match):
    args = {"in_channels": FRAMES, "input_hw": HW, **kwargs}
    with pytest.raises(ValueError, match=match):
        EvolvableCNN(**args)


# ---------------------------------------------------------------- mutations
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_mutation_sequences_stay_runnable_and_within_caps(seed):
    rng = np.random.default_rng(seed)
    net = make_net(seed, max_channels=64)
    head = init_linear_(nn.Linear(net.out_features, 5), torch.Generator().manual_seed(seed))
    head_gen = torch.Generator().manual_seed(seed)
    x = frames(n=1, seed=seed)
    changes = set()
    for _ in range(30):
        before = net.out_features
        record = mutate_randomly(net, rng)
        changes.add(record["change"])
        assert record["out_features"] == [before, net.out_features]
        depth = len(net.channels)
        assert 1 <= depth <= 6 and all(1 <= c <= 64 for c in net.channels)
        assert math.prod(net.strides) == 8
        assert net.strides == list(STRIDE_TABLE[depth])  # the start strides are the table's depth-2 row
        assert all(k in (3, 4, 5) for k in net.kernels[1:]) and net.kernels[0] == 8
        EvolvableCNN(**net.arch())  # the mutated shape passes the constructor's validation
        head = adapt_linear_input(head, net.out_features, head_gen)
        with torch.no_grad():
            out = net(x)
            assert out.shape == (1, net.out_features)
            assert torch.isfinite(head(out)).all()
    assert {"add_layer", "add_channels", "change_kernel"} <= changes


def test_add_layer_keeps_weights_and_reassigns_strides_then_refuses_at_the_cap():
    rng = np.random.default_rng(0)
    net = make_net()
    before = params(net)
    record = net.add_layer(rng)
    assert record["change"] == "add_layer" and record["strides"] == [[4, 2], [4, 2, 1]]
    assert net.channels == [32, 32, 32] and net.kernels == [8, 4, 3]
    assert record["out_features"] == [2592, 32 * 7 * 7]
    after = net.state_dict()
    for key, value in before.items():
        assert torch.equal(after[key], value)
    for depth in (4, 5, 6):
        assert net.add_layer(rng)["change"] == "add_layer"
        assert net.strides == list(STRIDE_TABLE[depth])
    state = params(net)
    refused = net.add_layer(rng)
    assert refused["change"] == "none" and "max_conv_layers=6" in refused["reason"]
    assert refused["out_features"] == [net.out_features] * 2 and len(net.channels) == 6
    assert all(torch.equal(net.state_dict()[k], v) for k, v in state.items())


def test_add_layer_refuses_when_the_output_would_be_empty():
    net = EvolvableCNN(FRAMES, (32, 32))  # 32 -> 7 -> 2: a 3x3 layer has no output pixel
    record = net.add_layer(np.random.default_rng(0))
    assert record["change"] == "none" and "too small" in record["reason"]
    assert len(net.channels) == 2


def test_add_channels_on_an_inner_layer_keeps_old_weights_and_nearly_the_output():
    net = make_net()
    x = frames()
    with torch.no_grad():
        old_out = net(x)
    old0, old1 = params(net.convs[0]), params(net.convs[1])
    record = net.add_channels(np.random.default_rng(0), layer=0)
    n = record["channels"]
    assert record["change"] == "add_channels" and n in (8, 16, 32) and net.channels == [32 + n, 32]
    assert record["out_features"] == [2592, 2592]
    assert torch.equal(net.convs[0].weight[:32], old0["weight"]) and torch.equal(net.convs[0].bias[:32], old0["bias"])
    assert torch.equal(net.convs[0].bias[32:], torch.zeros(n))
    assert torch.equal(net.convs[1].weight[:, :32], old1["weight"]) and torch.equal(net.convs[1].bias, old1["bias"])
    assert 0 < net.convs[1].weight[:, 32:].abs().max() < 0.1  # new input slices: small, not zero
    with torch.no_grad():
        assert rel_change(net(x), old_out) < 0.05


@pytest.mark.parametrize("noisy", [False, True])
def test_add_channels_on_the_last_layer_and_the_adapted_head(noisy):
    net = make_net()
    x = frames()
    head = NoisyLinear(net.out_features, 6, noisy_std=0.4) if noisy else nn.Linear(net.out_features, 6)
    init_linear_(head, torch.Generator().manual_seed(1))
    with torch.no_grad():
        old_features = net(x)
        old_q = head(old_features)
    record = net.add_channels(np.random.default_rng(3), layer=1)
    n = record["channels"]
    assert record["out_features"] == [2592, (32 + n) * 81] and net.out_features == (32 + n) * 81
    new_head = adapt_linear_input(head, net.out_features, torch.Generator().manual_seed(0))
    assert type(new_head) is type(head) and new_head.in_features == net.out_features
    assert torch.equal(new_head.weight[:, :2592], head.weight) and torch.equal(new_head.bias, head.bias)
    assert new_head.weight[:, 2592:].abs().max() < 0.1
    if noisy:
        assert torch.equal(new_head.weight_sigma[:, :2592], head.weight_sigma)
        assert torch.equal(new_head.bias_sigma, head.bias_sigma) and new_head.noisy_std == 0.4
        assert torch.allclose(new_head.weight_sigma[:, 2592:], torch.tensor(0.4 / math.sqrt(net.out_features)))
    with torch.no_grad():
        features = net(x)
        assert torch.equal(features[:, :2592], old_features)  # channel-major flattening: old features come first
        assert rel_change(new_head(features), old_q) < 0.05


def test_adapt_linear_input_shrinks_to_the_first_columns():
    head = init_linear_(nn.Linear(10, 3), torch.Generator().manual_seed(2))
    small = adapt_linear_input(head, 4, None)
    assert small.in_features == 4 and torch.equal(small.weight, head.weight[:, :4])
    assert torch.equal(small.bias, head.bias)


def test_add_channels_respects_the_cap():
    net = make_net(max_channels=40)
    rng = np.random.default_rng(0)
    for _ in range(4):
        net.add_channels(rng, layer=1)
    assert net.channels[1] == 40
    net.add_channels(rng, layer=0)
    net.add_channels(rng, layer=0)
    assert net.channels == [40, 40]
    record = net.add_channels(rng)
    assert record["change"] == "none" and "max_channels=40" in record["reason"]


@pytest.mark.parametrize("start_kernel", [3, 4, 5])
def test_change_kernel_keeps_the_centre_weights(start_kernel):
    seen = set()
    for seed in range(8):
        net = EvolvableCNN(FRAMES, HW, kernels=(8, start_kernel), generator=torch.Generator().manual_seed(0))
        old = params(net.convs[1])
        with torch.no_grad():
            hidden = torch.relu(net.convs[0](frames()))
            old_pre = net.convs[1](hidden)
        record = net.change_kernel(np.random.default_rng(seed))
        assert record["change"] == "change_kernel" and record["layer"] == 1
        k = record["kernel"][1]
        assert record["kernel"] == [start_kernel, k] and k != start_kernel and net.kernels == [8, k]
        seen.add(k)
        w = net.convs[1].weight
        assert torch.equal(net.convs[1].bias, old["bias"]) and net.strides == [4, 2]
        if k > start_kernel:  # grown: old kernel in the centre, zero border
            o = (k - start_kernel) // 2
            assert torch.equal(w[..., o : o + start_kernel, o : o + start_kernel], old["weight"])
            assert float(w.detach().abs().sum()) == pytest.approx(float(old["weight"].abs().sum()))
            if o % 2 == 0:  # the offset is a multiple of the stride 2: the output is the old one, cropped
                with torch.no_grad():
                    new_pre = net.convs[1](hidden)
                h, c = new_pre.shape[-1], o // 2
                assert torch.allclose(new_pre, old_pre[..., c : c + h, c : c + h], atol=1e-6)
        else:  # cropped: the centre is kept
            o = (start_kernel - k) // 2
            assert torch.equal(w, old["weight"][..., o : o + k, o : o + k])
        with torch.no_grad():
            assert net(frames()).shape == (2, net.out_features)
    assert seen == {3, 4, 5} - {start_kernel}


def test_change_kernel_grown_at_stride_1_shifts_the_old_output():
    for seed in range(10):
        net = EvolvableCNN(FRAMES, HW, (16, 16, 16), (8, 4, 3), (4, 2, 1), generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            hidden = torch.relu(net.convs[1](torch.relu(net.convs[0](frames()))))
            old_pre = net.convs[2](hidden)
        if net.change_kernel(np.random.default_rng(seed), layer=2)["kernel"] == [3, 5]:
            break
    else:
        pytest.fail("no seed grew the kernel 3 -> 5")
    with torch.no_grad():
        new_pre = net.convs[2](hidden)
    h = new_pre.shape[-1]
    assert h == old_pre.shape[-1] - 2
    assert torch.allclose(new_pre, old_pre[..., 1 : 1 + h, 1 : 1 + h], atol=1e-6)


def test_change_kernel_refuses_without_a_changeable_layer():
    net = EvolvableCNN(FRAMES, HW, channels=[16], kernels=[8], strides=[8])
    assert net.change_kernel(np.random.default_rng(0))["change"] == "none"
    tight = EvolvableCNN(FRAMES, (24, 24), kernels=(8, 3))  # 24 -> 5 -> 2: only a kernel 4 or 5 fits
    record = tight.change_kernel(np.random.default_rng(0))
    assert record["change"] == "change_kernel" and record["kernel"][1] in (4, 5)
    smallest = EvolvableCNN(FRAMES, (20, 20), kernels=(8, 4))  # 20 -> 4: kernel 3 fits, 5 does not
    assert smallest.change_kernel(np.random.default_rng(0))["kernel"] == [4, 3]


def test_set_activation():
    net = make_net()
    x = frames()
    with torch.no_grad():
        relu = net(x)
        net.set_activation("tanh")
        assert not torch.equal(net(x), relu) and net.activation == "tanh"
    with pytest.raises(ValueError, match="invalid activation='gelu'"):
        net.set_activation("gelu")


# ---------------------------------------------------------- seeding, rebuild
def run_sequence(seed: int, steps: int = 12) -> tuple[list[dict], dict[str, torch.Tensor]]:
    rng = np.random.default_rng(seed)
    net = make_net(7, max_channels=64)
    records = [mutate_randomly(net, rng) for _ in range(steps)]
    return records, params(net)


def test_same_seed_same_mutations_and_weights():
    records_a, state_a = run_sequence(5)
    records_b, state_b = run_sequence(5)
    assert records_a == records_b
    assert state_a.keys() == state_b.keys() and all(torch.equal(state_a[k], state_b[k]) for k in state_a)
    records_c, _ = run_sequence(6)
    assert records_c != records_a


def test_arch_round_trip_rebuilds_the_shape_and_loads_the_state():
    rng = np.random.default_rng(11)
    net = make_net(max_channels=64)
    for _ in range(10):
        mutate_randomly(net, rng)
    arch = net.arch()
    assert json.loads(json.dumps(arch)) == arch  # plain data
    rebuilt = EvolvableCNN(**arch)
    assert rebuilt.arch() == arch and rebuilt.out_features == net.out_features
    rebuilt.load_state_dict(net.state_dict())
    x = frames(n=1)
    with torch.no_grad():
        assert torch.equal(rebuilt(x), net(x))


# ------------------------------------------------------- the architecture operator on a pixel DQN
def pixel_agent(channels, kernels, strides, hidden=(32,), max_channels=64, max_units=64, max_layers=3):
    from autorl_gym.algorithms.dqn import DQNAgent

    torso = {"in_channels": FRAMES, "input_hw": list(HW), "channels": channels, "kernels": kernels,
             "strides": strides, "max_conv_layers": 6, "max_channels": max_channels}  # fmt: skip
    return DQNAgent(0, 3, list(hidden), max_units=max_units, max_layers=max_layers, pixels=torso,
                    generator=torch.Generator().manual_seed(0))  # fmt: skip


def test_architecture_on_a_six_layer_torso_always_changes_something():
    """Regression: at max_conv_layers a drawn new conv layer returned "none" with no fallback (12 % of draws were
    no-ops) although the head and the channels had room. Now it falls back (more channels first, as the
    original), names what it refused, and only every cap at once gives "none"."""
    from autorl_gym.config import MutationConfig
    from autorl_gym.mutation import mutate_architecture

    six = dict(channels=[16] * 6, kernels=[3] * 6, strides=list(STRIDE_TABLE[6]))
    rng = np.random.default_rng(0)
    changes, fallbacks = [], 0
    for _ in range(300):
        agent = pixel_agent(**six)
        record = mutate_architecture(agent, rng, MutationConfig())["argument"]
        changes.append(record["change"])
        if record.get("refused"):
            fallbacks += 1
            assert record["refused"][0]["change"] == "cnn_add_layer" and record["change"] == "cnn_add_channels"
    assert "none" not in changes and fallbacks > 10
    # the original code's split: 10 % MLP layer, 10 % conv layer, 10 % kernel, 35 % channels, 35 % MLP nodes
    counts = {c: changes.count(c) / len(changes) for c in set(changes)}
    assert 0.35 < counts["cnn_add_channels"] < 0.6 and 0.25 < counts["add_nodes"] < 0.45, counts
    assert set(counts) == {"add_layer", "cnn_change_kernel", "cnn_add_channels", "add_nodes"}

    full = pixel_agent([8], [8], [8], hidden=(8, 8), max_channels=8, max_units=8, max_layers=2)
    full.torso.max_conv_layers = 1
    record = mutate_architecture(full, np.random.default_rng(1), MutationConfig())["argument"]
    assert record["change"] == "none" and len(record["refused"]) == 5


def test_no_mutation_makes_a_kernel_smaller_than_its_stride():
    """change_kernel skips sizes below the layer's stride, and add_layer refuses strides that would outgrow an
    old kernel: a kernel smaller than its stride leaves pixels between its windows unseen."""
    net = make_net(channels=[8, 8, 8], kernels=[4, 3, 4], strides=[1, 2, 4])
    for seed in range(20):
        record = net.change_kernel(np.random.default_rng(seed), layer=2)
        assert all(k >= s for k, s in zip(net.kernels, net.strides)), record
    small = make_net(channels=[8, 8], kernels=[3, 3], strides=[2, 4])
    record = small.add_layer(np.random.default_rng(0))
    assert record["change"] == "none" and "below the strides" in record["reason"]
