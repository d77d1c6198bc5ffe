"""Every mutation operator changes what it claims, and nothing else."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from autorl_gym.algorithms.td3 import TD3Agent, TD3Learner
from autorl_gym.config import ACTIVATIONS, MutationConfig, SEARLConfig
from autorl_gym.mutation import (
    OPERATOR_CODES,
    OPERATORS,
    mutate,
    mutate_activation,
    mutate_architecture,
    mutate_gaussian,
    mutate_hyperparameter,
    mutate_noop,
)

OBS_DIM = 3
LOW, HIGH = np.array([-2.0, 0.0]), np.array([2.0, 1.0])
CFG = MutationConfig()


def make_agent(hidden=(16,), seed=0, **kwargs) -> TD3Agent:
    return TD3Agent(OBS_DIM, LOW, HIGH, list(hidden), generator=torch.Generator().manual_seed(seed), **kwargs)


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def snapshot(agent: TD3Agent) -> dict:
    return {
        "state": {
            name: {k: v.detach().clone() for k, v in net.state_dict().items()} for name, net in agent.networks.items()
        },
        "activation": {name: net.activation for name, net in agent.networks.items()},
        "hidden_sizes": {name: net.hidden_sizes for name, net in agent.networks.items()},
        "actor_lr": agent.actor_lr,
        "critic_lr": agent.critic_lr,
    }


def assert_state_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def assert_unchanged(agent: TD3Agent, before: dict) -> None:
    after = snapshot(agent)
    for name in before["state"]:
        assert_state_equal(after["state"][name], before["state"][name])
    assert after["activation"] == before["activation"]
    assert after["hidden_sizes"] == before["hidden_sizes"]
    assert after["actor_lr"] == before["actor_lr"]
    assert after["critic_lr"] == before["critic_lr"]


def assert_old_block_kept(new_state: dict, old_state: dict) -> None:
    """Every old tensor is the top-left block of the same-named new tensor (growth keeps weights)."""
    for key, old in old_state.items():
        assert key in new_state, key
        block = new_state[key][tuple(slice(0, s) for s in old.shape)]
        assert torch.equal(block, old), key


# ----------------------------------------------------------------------- noop
def test_noop_changes_nothing():
    agent = make_agent()
    before = snapshot(agent)
    record = mutate_noop(agent, rng(0), CFG)
    assert record == {"operator": "noop", "code": 0, "argument": {}}
    assert_unchanged(agent, before)


# ------------------------------------------------------------------- gaussian
def weight_matrix_keys(state: dict) -> list[str]:
    return [k for k in state if k.endswith("weight") and not k.startswith("norms")]


@pytest.mark.parametrize("layer_norm", [True, False])
def test_gaussian_only_touches_actor_weight_matrices(layer_norm):
    total_changed = total_recorded = 0
    matrix_counts = set()
    for seed in range(30):
        agent = make_agent((16, 16), seed=seed, layer_norm=layer_norm)
        before = snapshot(agent)
        record = mutate_gaussian(agent, rng(seed), CFG)
        after = snapshot(agent)
        assert record["operator"] == "gaussian" and record["code"] == 1

        # critics, learning rates, activations, shapes: identical
        assert_state_equal(after["state"]["critic_1"], before["state"]["critic_1"])
        assert_state_equal(after["state"]["critic_2"], before["state"]["critic_2"])
        assert after["activation"] == before["activation"]
        assert after["hidden_sizes"] == before["hidden_sizes"]
        assert (after["actor_lr"], after["critic_lr"]) == (before["actor_lr"], before["critic_lr"])

        new, old = after["state"]["actor"], before["state"]["actor"]
        matrices = weight_matrix_keys(old)
        assert matrices == ["hidden.0.weight", "hidden.1.weight", "out.weight"]
        for key in old:
            if key not in matrices:  # biases and LayerNorm gain/shift
                assert torch.equal(new[key], old[key]), key
        changed = [i for i, key in enumerate(matrices) if bool((new[key] != old[key]).any())]
        changed_entries = 0
        for key in matrices:
            n_changed = int((new[key] != old[key]).sum())
            assert n_changed <= math.ceil(CFG.gaussian_fraction * old[key].numel()), (seed, key, n_changed)
            changed_entries += n_changed
        # 1 to L matrices, without replacement, each with at least one changed entry (the original
        # code's count of entries could be 0, and ours once picked each matrix with p = min(1, 2u))
        assert changed == record["argument"]["matrices"], seed
        assert 1 <= len(changed) <= len(matrices)
        assert changed_entries == record["argument"]["entries"] >= len(changed), seed
        matrix_counts.add(len(changed))
        total_changed += changed_entries
        total_recorded += record["argument"]["entries"]
    assert total_changed > 0
    assert total_changed == total_recorded
    assert matrix_counts == {1, 2, 3}  # a random number of matrices, not always all of them


def test_gaussian_always_changes_the_actor_even_on_tiny_layers():
    """A controller that pays for choosing the operator always gets a change: 300 draws on [2] networks."""
    for seed in range(300):
        agent = TD3Agent(1, np.array([-1.0]), np.array([1.0]), [2], generator=torch.Generator().manual_seed(seed))
        before = [p.detach().clone() for p in agent.actor.parameters()]
        record = mutate_gaussian(agent, rng(seed), CFG)
        assert record["argument"]["entries"] >= 1
        assert any(not torch.equal(b, p) for b, p in zip(before, agent.actor.parameters())), seed


def test_gaussian_noise_magnitudes_follow_erl_constants():
    """Regular noise is ~0.1 x |w|; about 10 % of entries (5 % super, 5 % reset) jump by more than |w|."""
    rel = []
    for seed in range(60):
        agent = make_agent((32,), seed=seed)
        old = [p.detach().clone() for p in (agent.actor.hidden[0].weight, agent.actor.out.weight)]
        mutate_gaussian(agent, rng(seed), CFG)
        new = [agent.actor.hidden[0].weight, agent.actor.out.weight]
        for o, n in zip(old, new):
            mask = o != n
            rel.append(((n[mask] - o[mask]).abs() / o[mask].abs()).detach().numpy())
    rel = np.concatenate(rel)
    assert rel.size > 200
    big = np.mean(rel > 1.0)
    assert 0.03 < big < 0.2, big
    small = rel[rel <= 1.0]
    # |N(0, 0.1^2)| has median 0.0674
    assert 0.045 < np.median(small) < 0.09, np.median(small)


def test_gaussian_respects_weight_clip():
    cfg = dataclasses.replace(CFG, weight_clip=0.05, gaussian_fraction=1.0)
    agent = make_agent((16,), seed=1)
    old = agent.actor.hidden[0].weight.detach().clone()
    record = mutate_gaussian(agent, rng(4), cfg)
    assert record["argument"]["entries"] > 0
    new = agent.actor.hidden[0].weight.detach()
    changed = new != old
    assert changed.any()
    assert new[changed].abs().max() <= 0.05 + 1e-7


def test_gaussian_with_zero_noise_changes_nothing():
    cfg = dataclasses.replace(CFG, gaussian_std=0.0, super_mutation_prob=0.0, reset_prob=0.0)
    agent = make_agent((16,), seed=2)
    before = snapshot(agent)
    mutate_gaussian(agent, rng(0), cfg)
    assert_unchanged(agent, before)


def test_gaussian_is_seeded():
    a, b = make_agent(seed=3), make_agent(seed=3)
    ra = mutate_gaussian(a, rng(8), CFG)
    rb = mutate_gaussian(b, rng(8), CFG)
    assert ra == rb
    assert_state_equal(a.actor.state_dict(), b.actor.state_dict())


# ----------------------------------------------------------------- activation
def test_activation_changes_every_network_and_keeps_weights():
    pairs = set()
    for seed in range(20):
        agent = make_agent((16,), seed=seed, activation=ACTIVATIONS[seed % 3])
        before = snapshot(agent)
        record = mutate_activation(agent, rng(seed), CFG)
        after = snapshot(agent)
        assert record["operator"] == "activation" and record["code"] == 2
        for name, net in agent.networks.items():
            assert net.activation != before["activation"][name], (seed, name)
            assert net.activation in ACTIVATIONS
            assert record["argument"][name] == net.activation
            assert_state_equal(after["state"][name], before["state"][name])
        assert after["hidden_sizes"] == before["hidden_sizes"]
        assert (after["actor_lr"], after["critic_lr"]) == (before["actor_lr"], before["critic_lr"])
        pairs.add((record["argument"]["actor"], record["argument"]["critic_1"], record["argument"]["critic_2"]))
    # drawn independently per network: not always the same for all three
    assert any(len(set(p)) > 1 for p in pairs)


# --------------------------------------------------------------- architecture
def test_architecture_new_layer_same_on_all_networks_and_keeps_weights():
    cfg = dataclasses.replace(CFG, new_layer_prob=1.0)
    agent = make_agent((16, 8))
    before = snapshot(agent)
    record = mutate_architecture(agent, rng(0), cfg)
    assert record["operator"] == "architecture" and record["code"] == 3
    assert record["argument"]["change"] == "add_layer"
    assert record["argument"]["layer"] == 2 and record["argument"]["size"] == 8
    for name, net in agent.networks.items():
        assert net.hidden_sizes == [16, 8, 8], name
        state = net.state_dict()
        for key in ("hidden.0.weight", "hidden.0.bias", "hidden.1.weight", "hidden.1.bias", "out.weight", "out.bias"):
            assert torch.equal(state[key], before["state"][name][key]), (name, key)
        assert net.activation == before["activation"][name]
    assert (agent.actor_lr, agent.critic_lr) == (before["actor_lr"], before["critic_lr"])


def test_architecture_add_nodes_same_on_all_networks_and_keeps_weights():
    cfg = dataclasses.replace(CFG, new_layer_prob=0.0)
    layers_seen, nodes_seen = set(), set()
    for seed in range(12):
        agent = make_agent((16, 8), seed=seed)
        before = snapshot(agent)
        record = mutate_architecture(agent, rng(seed), cfg)
        arg = record["argument"]
        assert arg["change"] == "add_nodes"
        assert arg["nodes"] in cfg.new_node_choices
        expected = [16, 8]
        expected[arg["layer"]] += arg["nodes"]
        for name, net in agent.networks.items():
            assert net.hidden_sizes == expected, (seed, name)
            assert_old_block_kept(net.state_dict(), before["state"][name])
        layers_seen.add(arg["layer"])
        nodes_seen.add(arg["nodes"])
    assert layers_seen == {0, 1}
    assert nodes_seen == set(cfg.new_node_choices)


def test_architecture_default_mix_of_layers_and_nodes():
    changes = []
    for seed in range(60):
        agent = make_agent((16,), seed=seed)
        changes.append(mutate_architecture(agent, rng(seed), CFG)["argument"]["change"])
    frac_layer = changes.count("add_layer") / len(changes)
    assert set(changes) == {"add_layer", "add_nodes"}
    assert 0.05 < frac_layer < 0.4  # p = 0.2


def test_architecture_identity_layer_option_keeps_the_function():
    cfg = dataclasses.replace(CFG, new_layer_prob=1.0, new_layer_init="identity")
    agent = make_agent((16,), layer_norm=False)
    obs = torch.randn(64, OBS_DIM, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        before = agent.policy(obs).clone()
    mutate_architecture(agent, rng(0), cfg)
    assert agent.hidden_sizes == [16, 16]
    with torch.no_grad():
        torch.testing.assert_close(agent.policy(obs), before, atol=1e-6, rtol=0)


def test_architecture_at_max_layers_adds_nodes():
    cfg = dataclasses.replace(CFG, new_layer_prob=1.0)
    agent = make_agent((16, 16), max_layers=2)
    before = snapshot(agent)
    record = mutate_architecture(agent, rng(0), cfg)
    assert record["argument"]["change"] == "add_nodes"
    for name, net in agent.networks.items():
        assert len(net.hidden_sizes) == 2
        assert sum(net.hidden_sizes) == 32 + record["argument"]["nodes"]
        assert_old_block_kept(net.state_dict(), before["state"][name])


def test_architecture_node_count_limited_by_max_units():
    cfg = dataclasses.replace(CFG, new_layer_prob=0.0)
    agent = make_agent((16,), max_layers=1, max_units=20)
    record = mutate_architecture(agent, rng(0), cfg)
    assert record["argument"] == {"change": "add_nodes", "layer": 0, "nodes": 4}
    for net in agent.networks.values():
        assert net.hidden_sizes == [20]


def test_architecture_full_layers_are_skipped():
    """Only layers with room under max_units gain nodes."""
    cfg = dataclasses.replace(CFG, new_layer_prob=0.0)
    for seed in range(10):
        agent = make_agent((40, 8), max_layers=2, max_units=40)
        record = mutate_architecture(agent, rng(seed), cfg)
        assert record["argument"]["layer"] == 1
        for net in agent.networks.values():
            assert net.hidden_sizes[0] == 40 and net.hidden_sizes[1] <= 40


def test_architecture_at_every_cap_changes_nothing():
    agent = make_agent((16, 16), max_layers=2, max_units=16)
    before = snapshot(agent)
    for seed in range(5):
        record = mutate_architecture(agent, rng(seed), CFG)
        assert record["argument"]["change"] == "none"
    assert_unchanged(agent, before)


def test_architecture_when_no_layer_has_room_adds_a_layer():
    cfg = dataclasses.replace(CFG, new_layer_prob=0.0)
    agent = make_agent((16,), max_layers=2, max_units=16)
    record = mutate_architecture(agent, rng(0), cfg)
    assert record["argument"]["change"] == "add_layer"
    for net in agent.networks.values():
        assert net.hidden_sizes == [16, 16]


# ------------------------------------------------------------- hyperparameter
def test_hyperparameter_changes_exactly_one_learning_rate():
    seen = set()
    for seed in range(40):
        agent = make_agent((16,), seed=seed, actor_lr=1e-3, critic_lr=2e-3)
        before = snapshot(agent)
        record = mutate_hyperparameter(agent, rng(seed), CFG)
        arg = record["argument"]
        assert record["operator"] == "hyperparameter" and record["code"] == 4
        assert arg["name"] in ("actor_lr", "critic_lr")
        assert arg["factor"] in (0.8, 1.2)
        other = "critic_lr" if arg["name"] == "actor_lr" else "actor_lr"
        assert getattr(agent, other) == before[other]
        assert arg["old"] == before[arg["name"]]
        assert getattr(agent, arg["name"]) == arg["new"]
        assert arg["new"] == pytest.approx(before[arg["name"]] * arg["factor"], rel=1e-12)
        for name in before["state"]:
            assert_state_equal(agent.networks[name].state_dict(), before["state"][name])
        assert snapshot(agent)["activation"] == before["activation"]
        assert snapshot(agent)["hidden_sizes"] == before["hidden_sizes"]
        seen.add((arg["name"], arg["factor"]))
    assert seen == {("actor_lr", 0.8), ("actor_lr", 1.2), ("critic_lr", 0.8), ("critic_lr", 1.2)}


@pytest.mark.parametrize(
    "start,factor,expected",
    [
        (5e-3, 1.2, 5e-3),  # at the upper bound
        (4.5e-3, 1.2, 5e-3),  # crosses the upper bound
        (1e-5, 0.8, 1e-5),  # at the lower bound
        (1.1e-5, 0.8, 1e-5),  # crosses the lower bound
        (5e-3, 0.8, 4e-3),  # at a bound, moving inwards is not clipped
        (1e-5, 1.2, 1.2e-5),
    ],
)
def test_hyperparameter_clips_to_bounds(start, factor, expected):
    cfg = dataclasses.replace(CFG, lr_factors=(factor,))
    for seed in range(6):  # both learning rates get picked over these seeds
        agent = make_agent(actor_lr=start, critic_lr=start)
        record = mutate_hyperparameter(agent, rng(seed), cfg)
        name = record["argument"]["name"]
        assert getattr(agent, name) == pytest.approx(expected, rel=1e-12)
        assert cfg.lr_min <= getattr(agent, name) <= cfg.lr_max
        assert record["argument"]["new"] == getattr(agent, name)


def test_mutated_learning_rate_is_used_by_next_training_phase():
    for seed in range(8):
        agent = make_agent(actor_lr=1e-3, critic_lr=3e-4)
        record = mutate_hyperparameter(agent, rng(seed), CFG)
        learner = TD3Learner(agent)
        assert learner.actor_optimizer.param_groups[0]["lr"] == agent.actor_lr
        assert learner.critic_optimizer.param_groups[0]["lr"] == agent.critic_lr
        if record["argument"]["name"] == "actor_lr":
            assert learner.actor_optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * record["argument"]["factor"])
        else:
            assert learner.critic_optimizer.param_groups[0]["lr"] == pytest.approx(3e-4 * record["argument"]["factor"])


@pytest.mark.parametrize("trainer", [None, "sequential"])  # None: the config's default backend
def test_searl_training_phase_uses_mutated_learning_rates(trainer):
    """End to end through SEARL.mutate -> SEARL.train, for any trainer backend: each member ends up
    exactly where the reference train_td3 takes it with the MUTATED learning rate (and measurably
    elsewhere than with the old one)."""
    from autorl_gym.algorithms.td3.sequential import train_td3
    from autorl_gym.searl import SEARL

    class Recorder:
        def __init__(self, inner):
            self.inner, self.calls = inner, []

        def train(self, agents, replay, steps, seeds):
            self.calls.append(([a.clone() for a in agents], steps, list(seeds)))
            return self.inner.train(agents, replay, steps, seeds)

    kwargs = dict(
        task="Pendulum-v1",
        population_size=2,
        budget=2000,
        min_eval_steps=200,
        hidden_sizes=[16],
        min_train_steps=6,
        train_fraction=0.0,
    )
    if trainer is not None:
        kwargs["trainer"] = trainer
    cfg = SEARLConfig.from_kwargs(**kwargs)
    searl = SEARL(cfg, seed=0)
    try:
        searl.start()
        records = searl.mutate([4, 4])
        searl.trainer = Recorder(searl.trainer)
        searl.train(searl.train_steps(searl.last_frames))
    finally:
        searl.close()
    ((before, steps, seeds),) = searl.trainer.calls
    assert steps == 6
    for pre, seed, record, member in zip(before, seeds, records, searl.population):
        arg = record["argument"]
        assert getattr(pre, arg["name"]) == arg["new"] == pytest.approx(1e-3 * arg["factor"])
        reference, old_lr = pre.clone(), pre.clone()
        setattr(old_lr, arg["name"], arg["old"])
        train_td3(reference, searl.replay, steps, cfg.td3, seed)
        train_td3(old_lr, searl.replay, steps, cfg.td3, seed)
        net = "actor" if arg["name"] == "actor_lr" else "critic_1"
        got = member.agent.networks[net].state_dict()
        ref = reference.networks[net].state_dict()
        old = old_lr.networks[net].state_dict()
        for key in got:
            torch.testing.assert_close(got[key], ref[key], atol=1e-5, rtol=1e-4)
        assert max(float((got[k] - old[k]).abs().max()) for k in got) > 1e-4


# ------------------------------------------------------------------ dispatch
@pytest.mark.parametrize("code", range(5))
def test_mutate_dispatches_by_code(code):
    agent = make_agent()
    record = mutate(agent, code, rng(0), CFG)
    assert record["code"] == code
    assert record["operator"] == OPERATORS[code]
    assert OPERATOR_CODES[OPERATORS[code]] == code


def test_operator_codes_are_fixed():
    assert OPERATORS == ("noop", "gaussian", "activation", "architecture", "hyperparameter")


@pytest.mark.parametrize("code", [5, -1, 17])
def test_bad_operator_code_raises_naming_it(code):
    agent = make_agent()
    before = snapshot(agent)
    with pytest.raises(ValueError) as err:
        mutate(agent, code, rng(0), CFG)
    assert str(code) in str(err.value)
    assert_unchanged(agent, before)
