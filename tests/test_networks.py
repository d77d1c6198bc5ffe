"""EvolvableMLP: growth keeps old weights and (nearly) the function; caps; activation; clone; seeding."""

from __future__ import annotations

import copy as copy_module

import pytest
import torch

from autorl_gym.networks import EvolvableMLP

IN_DIM, OUT_DIM = 5, 3


def make_net(hidden=(16,), seed=0, **kwargs) -> EvolvableMLP:
    return EvolvableMLP(IN_DIM, OUT_DIM, list(hidden), generator=torch.Generator().manual_seed(seed), **kwargs)


def inputs(seed=123, n=512) -> torch.Tensor:
    return torch.randn(n, IN_DIM, generator=torch.Generator().manual_seed(seed))


def params(net: EvolvableMLP) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


@torch.no_grad()
def output(net: EvolvableMLP, x: torch.Tensor) -> torch.Tensor:
    return net(x).detach().clone()


# ------------------------------------------------------------------ add_nodes
@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("hidden,layer", [((16,), 0), ((16, 8), 0), ((16, 8), 1)])
def test_add_nodes_keeps_every_old_weight(hidden, layer, layer_norm):
    net = make_net(hidden, layer_norm=layer_norm)
    before = params(net)
    old_sizes = net.hidden_sizes
    net.add_nodes(layer, 16, generator=torch.Generator().manual_seed(1))
    after = net.state_dict()

    expected_sizes = list(old_sizes)
    expected_sizes[layer] += 16
    assert net.hidden_sizes == expected_sizes
    assert set(after) == set(before)
    for name, old in before.items():
        new = after[name]
        # every old entry sits in the top-left block of the grown tensor, bit-identical
        block = new[tuple(slice(0, s) for s in old.shape)]
        assert torch.equal(block, old), name
    # the grown layer's new biases are zero; the consumer's new columns are small
    grown = net.hidden[layer]
    assert torch.equal(grown.bias[old_sizes[layer] :], torch.zeros(16))
    consumer = net.hidden[layer + 1] if layer + 1 < len(net.hidden) else net.out
    assert consumer.in_features == expected_sizes[layer]
    assert consumer.weight[:, old_sizes[layer] :].abs().max() < 0.1
    if layer_norm:
        norm = net.norms[layer]
        assert torch.equal(norm.weight[old_sizes[layer] :], torch.ones(16))
        assert torch.equal(norm.bias[old_sizes[layer] :], torch.zeros(16))


@pytest.mark.parametrize("hidden,layer", [((16,), 0), ((32,), 0), ((16, 16), 0), ((16, 16), 1)])
@pytest.mark.parametrize("n", [16, 64])
def test_add_nodes_without_layer_norm_changes_output_little(hidden, layer, n):
    net = make_net(hidden, layer_norm=False)
    x = inputs()
    y = output(net, x)
    net.add_nodes(layer, n, generator=torch.Generator().manual_seed(7))
    dy = (output(net, x) - y).abs().mean()
    assert dy < 0.05 * y.std(), (float(dy), float(y.std()))
    assert dy > 0  # the new units do contribute (new weights are not all zero)


def test_add_nodes_with_layer_norm_has_looser_documented_bound():
    """With LayerNorm the grown layer's normalisation statistics include the new (near-zero) units,
    so the old units' normalised values shift: the output moves noticeably, though still well below
    its own scale for n=16 added to a 32-unit layer (measured ~0.16-0.21 x std over seeds 0-4).
    Documented bound: mean |dy| < 0.5 x std(y)."""
    net = make_net((32,), layer_norm=True)
    x = inputs()
    y = output(net, x)
    net.add_nodes(0, 16, generator=torch.Generator().manual_seed(7))
    dy = (output(net, x) - y).abs().mean()
    assert dy < 0.5 * y.std(), (float(dy), float(y.std()))


def test_add_nodes_scale_controls_new_weights():
    small, big = make_net((16,), layer_norm=False), make_net((16,), layer_norm=False)
    x = inputs()
    y = output(small, x)
    small.add_nodes(0, 16, scale=0.01, generator=torch.Generator().manual_seed(3))
    big.add_nodes(0, 16, scale=1.0, generator=torch.Generator().manual_seed(3))
    assert (output(small, x) - y).abs().mean() < (output(big, x) - y).abs().mean()


def test_add_nodes_rejects_bad_layer_and_counts():
    net = make_net((16,), max_units=40)
    with pytest.raises(ValueError, match="layer=3"):
        net.add_nodes(3, 8)
    with pytest.raises(ValueError, match="n=0"):
        net.add_nodes(0, 0)
    with pytest.raises(ValueError, match="n=25"):  # 16 + 25 > 40
        net.add_nodes(0, 25)
    net.add_nodes(0, 24)  # exactly to the cap is fine
    assert net.hidden_sizes == [40]
    with pytest.raises(ValueError, match="max_units=40"):
        net.add_nodes(0, 1)
    assert net.hidden_sizes == [40]


# ------------------------------------------------------------------ add_layer
@pytest.mark.parametrize("hidden", [(16,), (16, 8)])
def test_add_layer_identity_keeps_outputs_for_relu_without_layer_norm(hidden):
    net = make_net(hidden, activation="relu", layer_norm=False)
    x = inputs()
    y = output(net, x)
    net.add_layer(init="identity")
    assert len(net.hidden) == len(hidden) + 1
    torch.testing.assert_close(output(net, x), y, atol=1e-6, rtol=0)


def test_add_layer_fresh_changes_outputs():
    net = make_net((16,), activation="relu", layer_norm=False)
    x = inputs()
    y = output(net, x)
    net.add_layer(init="fresh", generator=torch.Generator().manual_seed(5))
    assert (output(net, x) - y).abs().max() > 1e-3


@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("init", ["fresh", "identity"])
def test_add_layer_appends_after_last_hidden_with_its_size(init, layer_norm):
    net = make_net((16, 8), layer_norm=layer_norm)
    before = params(net)
    old_hidden = [(layer.weight.detach().clone(), layer.bias.detach().clone()) for layer in net.hidden]
    net.add_layer(init=init, generator=torch.Generator().manual_seed(2))
    assert net.hidden_sizes == [16, 8, 8]
    assert len(net.norms) == 3
    assert isinstance(net.norms[2], torch.nn.LayerNorm) == layer_norm
    # the first two layers and the output layer are the old ones, untouched
    for (w, b), layer in zip(old_hidden, net.hidden[:2]):
        assert torch.equal(layer.weight, w) and torch.equal(layer.bias, b)
    assert torch.equal(net.out.weight, before["out.weight"])
    assert torch.equal(net.out.bias, before["out.bias"])
    assert net.hidden[2].weight.shape == (8, 8)
    if init == "identity":
        assert torch.equal(net.hidden[2].weight, torch.eye(8))
        assert torch.equal(net.hidden[2].bias, torch.zeros(8))


def test_add_layer_respects_max_layers():
    net = make_net((16,), max_layers=2)
    assert net.can_add_layer()
    net.add_layer()
    assert not net.can_add_layer()
    with pytest.raises(ValueError, match="max_layers=2"):
        net.add_layer()
    assert net.hidden_sizes == [16, 16]


def test_add_layer_rejects_unknown_init():
    net = make_net((16,))
    with pytest.raises(ValueError, match="'zeros'"):
        net.add_layer(init="zeros")
    assert net.hidden_sizes == [16]


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        (dict(hidden_sizes=[16, 16, 16, 16], max_layers=3), "[16, 16, 16, 16]"),
        (dict(hidden_sizes=[600], max_units=500), "[600]"),
        (dict(hidden_sizes=[], max_layers=3), "[]"),
        (dict(hidden_sizes=[16], activation="sigmoid"), "'sigmoid'"),
        (dict(hidden_sizes=[16], output_activation="relu"), "'relu'"),
    ],
)
def test_constructor_caps_and_names_raise_value_error_with_value(kwargs, needle):
    with pytest.raises(ValueError) as err:
        EvolvableMLP(IN_DIM, OUT_DIM, **kwargs)
    assert needle in str(err.value)


# ------------------------------------------------------------- set_activation
@pytest.mark.parametrize("new", ["elu", "tanh"])
def test_set_activation_changes_only_the_activation(new):
    net = make_net((16, 16), activation="relu", layer_norm=False)
    x = inputs()
    before, y = params(net), output(net, x)
    net.set_activation(new)
    assert net.activation == new
    assert net.arch()["activation"] == new
    after = net.state_dict()
    assert set(after) == set(before)
    for name, value in before.items():
        assert torch.equal(after[name], value), name
    assert not torch.allclose(output(net, x), y)  # the function did change


def test_set_activation_rejects_unknown_name():
    net = make_net((16,))
    with pytest.raises(ValueError, match="'gelu'"):
        net.set_activation("gelu")
    assert net.activation == "relu"


# ---------------------------------------------------------------------- clone
def test_clone_is_deep_and_independent():
    net = make_net((16,), layer_norm=True)
    x = inputs()
    before, y = params(net), output(net, x)
    copy = copy_module.deepcopy(net)  # what TD3Agent.clone does to each network
    assert copy is not net
    for (name, p), (_, q) in zip(net.named_parameters(), copy.named_parameters()):
        assert torch.equal(p, q), name
        assert p.data_ptr() != q.data_ptr(), name
    torch.testing.assert_close(output(copy, x), y, atol=0, rtol=0)

    # mutate the clone in every way: weights, activation, shape
    with torch.no_grad():
        for p in copy.parameters():
            p.add_(1.0)
    copy.set_activation("tanh")
    copy.add_nodes(0, 16)
    copy.add_layer()

    assert net.activation == "relu"
    assert net.hidden_sizes == [16]
    after = net.state_dict()
    assert set(after) == set(before)
    for name, value in before.items():
        assert torch.equal(after[name], value), name
    torch.testing.assert_close(output(net, x), y, atol=0, rtol=0)


# -------------------------------------------------------------------- seeding
def test_seeded_construction_is_reproducible():
    a, b = make_net((16, 8), seed=42), make_net((16, 8), seed=42)
    for (name, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(p, q), name
    c = make_net((16, 8), seed=43)
    assert not torch.equal(a.hidden[0].weight, c.hidden[0].weight)


def test_seeded_construction_ignores_global_torch_rng():
    torch.manual_seed(0)
    a = make_net((16,), seed=7)
    torch.manual_seed(999)
    b = make_net((16,), seed=7)
    assert torch.equal(a.hidden[0].weight, b.hidden[0].weight)
    assert torch.equal(a.out.weight, b.out.weight)


def test_seeded_growth_is_reproducible():
    a, b = make_net((16,), seed=1), make_net((16,), seed=1)
    for net in (a, b):
        gen = torch.Generator().manual_seed(9)
        net.add_nodes(0, 16, generator=gen)
        net.add_layer(init="fresh", generator=gen)
    for (name, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(p, q), name


def test_forward_shapes_and_tanh_output_bounds():
    net = EvolvableMLP(IN_DIM, OUT_DIM, [16], output_activation="tanh", generator=torch.Generator().manual_seed(0))
    y = output(net, inputs() * 100)
    assert y.shape == (512, OUT_DIM)
    assert y.abs().max() <= 1.0
