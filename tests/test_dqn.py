"""DQN: the C51 projection, n-step returns, noisy layers, the agent, the update and the trainer."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn

from autorl_gym.algorithms.dqn import (
    DQNAgent,
    DQNConfig,
    DQNLearner,
    categorical_projection,
    dqn_update,
    n_step_transitions,
)
from autorl_gym.algorithms.dqn.agent import SETTINGS
from autorl_gym.algorithms.dqn.sequential import DQNTrainer, train_dqn
from autorl_gym.config import SEARLConfig
from autorl_gym.networks import EvolvableMLP, NoisyLinear
from autorl_gym.replay import ReplayMemory

OBS_DIM, N_ACTIONS = 4, 3
CFG = DQNConfig()


def make_agent(hidden=(16,), seed=0, **kwargs) -> DQNAgent:
    return DQNAgent(OBS_DIM, N_ACTIONS, list(hidden), generator=torch.Generator().manual_seed(seed), **kwargs)


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def weights(agent: DQNAgent) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.detach().clone() for n, net in agent.networks.items() for k, v in net.state_dict().items()}


def max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max((a[k] - b[k]).abs().max().item() for k in a)


def as_torch(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}


# ----------------------------------------------------------------- C51 projection
def test_categorical_projection_hand_computed():
    """5 atoms on [-2, 2] (spacing 1). Each row: r + bootstrap * z, clamped, split between neighbouring atoms."""
    support = torch.linspace(-2.0, 2.0, 5)
    p = [0.1, 0.2, 0.3, 0.25, 0.15]
    next_probs = torch.tensor([p, [0.2] * 5, p, p, p])
    rewards = torch.tensor([0.5, -1.5, 1.0, 0.25, 5.0])
    bootstrap = torch.tensor([0.9, 0.5, 1.0, 0.0, 0.0])
    expected = torch.tensor(
        [
            # Tz = [-1.3, -0.4, 0.5, 1.4, 2.3 -> 2]: 0.1 -> (0.03, 0.07), 0.2 -> (0.08, 0.12), 0.3 -> (0.15, 0.15),
            # 0.25 -> (0.15, 0.10), 0.15 -> atom 4 (clamped to v_max, an exact hit)
            [0.03, 0.15, 0.27, 0.30, 0.25],
            # Tz = [-2.5 -> -2, -2, -1.5, -1, -0.5]: clamped at v_min and exact hits at -2 and -1
            [0.5, 0.4, 0.1, 0.0, 0.0],
            # Tz = [-1, 0, 1, 2, 3 -> 2]: every atom an exact hit (the original code loses all of this mass)
            [0.0, 0.1, 0.2, 0.3, 0.4],
            # terminal: all mass at r = 0.25, split 0.75 / 0.25 between the atoms 0 and 1
            [0.0, 0.0, 0.75, 0.25, 0.0],
            # terminal with r above v_max: all mass at the top atom
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )
    projected = categorical_projection(next_probs, rewards, bootstrap, support, -2.0, 2.0)
    torch.testing.assert_close(projected, expected, atol=1e-6, rtol=0)
    torch.testing.assert_close(projected.sum(-1), torch.ones(5), atol=1e-6, rtol=0)


def test_categorical_projection_keeps_mass_and_mean_inside_the_support():
    """Without clamping the projection is a linear interpolation: it keeps the mass and the mean r + b * E[Z]."""
    g = gen(0)
    support = torch.linspace(-10.0, 10.0, 51)
    next_probs = torch.softmax(torch.randn(64, 51, generator=g) * 3, dim=-1)
    rewards = torch.rand(64, generator=g) * 2 - 1
    bootstrap = torch.rand(64, generator=g) * 0.9
    bootstrap[:8] = 0.0  # terminal rows
    projected = categorical_projection(next_probs, rewards, bootstrap, support, -10.0, 10.0)
    assert (projected >= 0).all()
    torch.testing.assert_close(projected.sum(-1), torch.ones(64), atol=1e-5, rtol=0)
    mean = rewards + bootstrap * (next_probs * support).sum(-1)
    torch.testing.assert_close((projected * support).sum(-1), mean, atol=1e-4, rtol=0)


# ----------------------------------------------------------------- n-step returns
def rollout() -> dict[str, np.ndarray]:
    """9 steps, rewards 1..9: episode A = steps 0-2 (terminates), B = 3-4 (truncated), C = 5-8 (the arrays end)."""
    t = np.arange(9, dtype=np.float32)
    terminated = np.zeros(9, dtype=np.float32)
    truncated = np.zeros(9, dtype=bool)
    terminated[2] = 1.0
    truncated[4] = True
    return {
        "obs": np.stack([t, -t], axis=1),
        "actions": np.arange(9, dtype=np.int64) % 2,
        "rewards": t + 1,
        "next_obs": np.stack([t + 0.5, -t - 0.5], axis=1),
        "terminated": terminated,
        "truncated": truncated,
    }


def test_n_step_returns_hand_computed_across_termination_truncation_and_the_end():
    data = rollout()
    out = n_step_transitions(data, n=3, gamma=0.5)
    # t: window steps m, return, the step whose next_obs is bootstrapped from, terminated
    expected = [
        (3, 1 + 0.5 * 2 + 0.25 * 3, 2, 1.0),  # A: the full n=3 window, ends where the episode terminates
        (2, 2 + 0.5 * 3, 2, 1.0),
        (1, 3.0, 2, 1.0),
        (2, 4 + 0.5 * 5, 4, 0.0),  # B: truncated after 2 steps: bootstraps with gamma^2 from next_obs[4]
        (1, 5.0, 4, 0.0),
        (3, 6 + 0.5 * 7 + 0.25 * 8, 7, 0.0),  # C: cut by n
        (3, 7 + 0.5 * 8 + 0.25 * 9, 8, 0.0),
        (2, 8 + 0.5 * 9, 8, 0.0),  # cut by the end of the arrays, mid-episode: bootstraps
        (1, 9.0, 8, 0.0),
    ]
    m = np.array([e[0] for e in expected])
    np.testing.assert_allclose(out["rewards"], [e[1] for e in expected], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(out["next_obs"], data["next_obs"][[e[2] for e in expected]])
    np.testing.assert_array_equal(out["terminated"], [e[3] for e in expected])
    np.testing.assert_allclose(out["discounts"], 0.5**m, rtol=0, atol=0)
    np.testing.assert_array_equal(out["obs"], data["obs"])
    np.testing.assert_array_equal(out["actions"], data["actions"])
    assert out["rewards"].dtype == np.float32 and out["discounts"].dtype == np.float32
    assert set(out) == {"obs", "actions", "rewards", "next_obs", "terminated", "discounts"}


def test_n_step_with_n_1_gives_the_transitions_back_and_long_n_the_episode_returns():
    data = rollout()
    out = n_step_transitions(data, n=1, gamma=0.99)
    for name in ("obs", "actions", "rewards", "next_obs", "terminated"):
        np.testing.assert_array_equal(out[name], data[name])
    np.testing.assert_allclose(out["discounts"], np.full(9, 0.99, dtype=np.float32))
    # n longer than every episode: each step's discounted return to its episode's end
    out = n_step_transitions(data, n=50, gamma=1.0)
    np.testing.assert_allclose(out["rewards"], [6, 5, 3, 9, 5, 30, 24, 17, 9])
    np.testing.assert_allclose(out["discounts"], [1.0] * 9)
    with pytest.raises(ValueError, match="n=0"):
        n_step_transitions(data, n=0, gamma=0.99)


def test_store_clips_the_rewards_of_the_replay_only():
    from autorl_gym.algorithms import TaskSpec
    from autorl_gym.algorithms.dqn import DQN
    from autorl_gym.evaluation import Rollout

    spec = TaskSpec.probe("CartPole-v1")
    clipping, raw_rewards = (
        DQN(SEARLConfig.from_kwargs(task="CartPole-v1", n_step=1, dqn_gamma=0.9, reward_clip=clip), spec)
        for clip in (1.0, 0.0)
    )
    data = rollout()
    data["rewards"] = data["rewards"] * 100.0 - 300.0  # -200..600: far outside [-1, 1]
    result = Rollout(returns=[1234.0], steps=9, transitions=data)
    clipped, raw = (ReplayMemory(20, (2,), (), discrete=True) for _ in range(2))
    clipping.store(clipped, result)
    raw_rewards.store(raw, result)
    np.testing.assert_array_equal(clipped.rewards[:9], np.sign(data["rewards"]))
    np.testing.assert_array_equal(raw.rewards[:9], data["rewards"])
    assert result.fitness == 1234.0 and data["rewards"].max() == 600.0  # the rollout itself is untouched


def test_n_step_of_an_empty_rollout_is_empty():
    data = {k: v[:0] for k, v in rollout().items()}
    out = n_step_transitions(data, n=3, gamma=0.9)
    assert all(len(v) == 0 for v in out.values())


# ----------------------------------------------------------------- noisy layers
def make_net(hidden=(16,), seed=0, **kwargs) -> EvolvableMLP:
    return EvolvableMLP(5, 3, list(hidden), generator=gen(seed), **kwargs)


def x_in(n=256, seed=123) -> torch.Tensor:
    return torch.randn(n, 5, generator=gen(seed))


@torch.no_grad()
def test_noisy_linear_forward_is_the_factorised_formula():
    layer = NoisyLinear(5, 3, noisy_std=0.4)
    torch.testing.assert_close(layer.weight_sigma, torch.full((3, 5), 0.4 / math.sqrt(5)))
    torch.testing.assert_close(layer.bias_sigma, torch.full((3,), 0.4 / math.sqrt(5)))
    with torch.no_grad():
        layer.weight_sigma.uniform_(0.1, 0.5, generator=gen(9))  # distinct sigmas: a transposed outer would show
    x = x_in()
    plain = x @ layer.weight.T + layer.bias
    torch.testing.assert_close(layer(x), plain)  # noise off after construction
    layer.sample_noise(gen(4))
    raw = torch.randn(8, generator=gen(4))
    f = raw.sign() * raw.abs().sqrt()
    eps_in, eps_out = f[:5], f[5:]
    weight = layer.weight + layer.weight_sigma * torch.outer(eps_out, eps_in)
    bias = layer.bias + layer.bias_sigma * eps_out
    torch.testing.assert_close(layer(x), x @ weight.T + bias)
    for rows in (1, 3, NoisyLinear.FACTORISED_ROWS):  # few rows (acting) never form the matrix: the same map
        torch.testing.assert_close(layer(x[:rows]), x[:rows] @ weight.T + bias)
    layer.clear_noise()
    assert torch.equal(layer(x), nn.functional.linear(x, layer.weight, layer.bias))


@pytest.mark.parametrize("layer_norm", [False, True])
@torch.no_grad()
def test_noisy_network_noise_is_seeded_and_clear_noise_gives_the_mean_network(layer_norm):
    noisy = make_net((16, 8), noisy=True, layer_norm=layer_norm)
    plain = make_net((16, 8), noisy=False, layer_norm=layer_norm)  # same seed: the same means
    x = x_in()
    assert torch.equal(noisy(x), plain(x))  # noise off after construction
    noisy.sample_noise(gen(1))
    y1 = noisy(x)
    noisy.sample_noise(gen(1))
    assert torch.equal(noisy(x), y1)
    noisy.sample_noise(gen(2))
    assert (noisy(x) - y1).abs().max() > 1e-3
    twin = copy.deepcopy(noisy)  # noise is part of a copy
    assert torch.equal(twin(x), noisy(x))
    noisy.clear_noise()
    assert torch.equal(noisy(x), plain(x))
    noisy.clear_noise()  # idempotent
    assert torch.equal(noisy(x), plain(x))


def test_noisy_layers_learn_their_sigmas_only_with_noise_on():
    net = make_net((8,), noisy=True)
    x = x_in(32)
    net(x).sum().backward()
    assert all(layer.weight_sigma.grad is None for layer in net.linears)
    net.sample_noise(gen(0))
    net(x).sum().backward()
    for layer in net.linears:
        assert layer.weight_sigma.grad.abs().sum() > 0 and layer.bias_sigma.grad.abs().sum() > 0


@pytest.mark.parametrize("hidden,layer", [((16,), 0), ((16, 8), 0), ((16, 8), 1)])
def test_add_nodes_keeps_noisy_means_and_sigmas(hidden, layer):
    net = make_net(hidden, noisy=True, noisy_std=0.3, layer_norm=False)
    x = x_in()
    net.sample_noise(gen(5))
    with torch.no_grad():  # distinct sigmas, so copying is visible
        for l in net.linears:
            l.weight_sigma.mul_(torch.rand(l.weight_sigma.shape, generator=gen(6)) + 0.5)
    before = {k: v.detach().clone() for k, v in net.state_dict().items()}
    net.clear_noise()
    with torch.no_grad():
        y = net(x)
    net.sample_noise(gen(5))
    net.add_nodes(layer, 8, generator=gen(7))
    assert all(isinstance(l, NoisyLinear) for l in net.linears)
    assert not any(l.noise_on for l in net.linears)  # growth switches the noise off
    after = net.state_dict()
    assert set(after) == set(before)
    for name, old in before.items():
        assert torch.equal(after[name][tuple(slice(0, s) for s in old.shape)], old), name
    grown = net.hidden[layer]
    consumer = net.hidden[layer + 1] if layer + 1 < len(net.hidden) else net.out
    old_out = hidden[layer]
    new_rows = grown.weight_sigma[old_out:]
    torch.testing.assert_close(new_rows, torch.full_like(new_rows, 0.3 / grown.in_features**0.5))
    torch.testing.assert_close(grown.bias_sigma[old_out:], torch.full((8,), 0.3 / grown.in_features**0.5))
    new_fan_in = consumer.in_features
    new_cols = consumer.weight_sigma[:, old_out:]
    torch.testing.assert_close(new_cols, torch.full_like(new_cols, 0.3 / new_fan_in**0.5))
    with torch.no_grad():
        dy = (net(x) - y).abs().mean()
    assert 0 < dy < 0.05 * y.std()
    net.sample_noise(gen(8))  # the grown shapes take noise
    with torch.no_grad():
        assert net(x).shape == (256, 3)


@pytest.mark.parametrize("init", ["fresh", "identity"])
def test_add_layer_on_a_noisy_network(init):
    net = make_net((16,), noisy=True, noisy_std=0.3, layer_norm=False)
    x = x_in()
    before = {k: v.detach().clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        y = net(x)
    net.sample_noise(gen(1))
    net.add_layer(init=init, generator=gen(2))
    new = net.hidden[1]
    assert isinstance(new, NoisyLinear) and not any(l.noise_on for l in net.linears)
    torch.testing.assert_close(new.weight_sigma, torch.full((16, 16), 0.3 / 4.0))
    torch.testing.assert_close(new.bias_sigma, torch.full((16,), 0.3 / 4.0))
    after = net.state_dict()
    for name, value in before.items():
        assert torch.equal(after[name], value), name
    with torch.no_grad():
        if init == "identity":  # relu, no LayerNorm, noise off: exactly the old function
            torch.testing.assert_close(net(x), y, atol=1e-6, rtol=0)
        else:
            assert (net(x) - y).abs().max() > 1e-3


def test_plain_network_is_unchanged_by_the_noisy_option():
    net = make_net((16, 8))
    assert [type(l) for l in net.linears] == [nn.Linear] * 3
    assert list(net.state_dict()) == [
        "hidden.0.weight", "hidden.0.bias", "hidden.1.weight", "hidden.1.bias",
        "norms.0.weight", "norms.0.bias", "norms.1.weight", "norms.1.bias", "out.weight", "out.bias",
    ]  # fmt: skip
    x = x_in()
    with torch.no_grad():
        y = net(x)
        net.sample_noise(gen(0))  # no-ops
        assert torch.equal(net(x), y)
        net.clear_noise()
        assert torch.equal(net(x), y)
    arch = net.arch()
    assert arch["noisy"] is False and arch["noisy_std"] == 0.5
    old_arch = {k: v for k, v in arch.items() if k not in ("noisy", "noisy_std")}  # a checkpoint before noisy
    rebuilt = EvolvableMLP(**old_arch)
    rebuilt.load_state_dict(net.state_dict())
    with torch.no_grad():
        assert torch.equal(rebuilt(x), y)
    net.add_nodes(0, 4, generator=gen(1))
    net.add_layer(generator=gen(2))
    assert [type(l) for l in net.linears] == [nn.Linear] * 4


def test_noisy_arch_rebuilds_the_network():
    net = make_net((16, 8), noisy=True, noisy_std=0.2)
    rebuilt = EvolvableMLP(**net.arch())
    rebuilt.load_state_dict(net.state_dict())
    assert rebuilt.noisy and rebuilt.noisy_std == 0.2
    net.sample_noise(gen(3))
    rebuilt.sample_noise(gen(3))
    x = x_in()
    with torch.no_grad():
        assert torch.equal(rebuilt(x), net(x))


# ----------------------------------------------------------------- the agent
BOTH = (True, False)
FLAGS = [dict(dueling=d, noisy=n, distributional=c) for d in BOTH for n in BOTH for c in BOTH]


@pytest.mark.parametrize("flags", FLAGS, ids=lambda f: "-".join(k for k, v in f.items() if v) or "plain")
def test_agent_shapes_and_state_round_trip(flags):
    agent = make_agent((16, 8), lr=3e-4, layer_norm=False, max_units=600, noisy_std=0.3, atoms=11,
                       v_min=-5.0, v_max=7.0, **flags)  # fmt: skip
    agent.networks[next(iter(agent.networks))].set_activation("tanh")
    names = ("value", "advantage") if flags["dueling"] else ("q",)
    assert tuple(agent.networks) == names
    assert agent.policy_net is agent.networks[names[-1]]
    obs = torch.randn(7, OBS_DIM, generator=gen(1))
    logits = agent.logits(obs)
    assert logits.shape == ((7, N_ACTIONS, 11) if flags["distributional"] else (7, N_ACTIONS))
    assert agent.q_values(obs).shape == (7, N_ACTIONS)

    state = agent.state()
    assert state["kind"] == "dqn" and state["n_actions"] == N_ACTIONS
    assert {k: state[k] for k in flags} == flags
    copy_ = DQNAgent.from_state(state)
    assert copy_.settings() == agent.settings() and set(SETTINGS) == set(agent.settings())
    for name, net in copy_.networks.items():
        assert net.arch() == agent.networks[name].arch()
    assert max_diff(weights(copy_), weights(agent)) == 0
    with torch.no_grad():
        assert torch.equal(copy_.q_values(obs), agent.q_values(obs))  # both noise-free
        agent.sample_noise(gen(2))
        copy_.sample_noise(gen(2))
        assert torch.equal(copy_.logits(obs), agent.logits(obs))
    if flags["distributional"]:
        torch.testing.assert_close(copy_.support, torch.linspace(-5.0, 7.0, 11))


def test_agent_rebuild_refuses_a_td3_state():
    with pytest.raises(ValueError, match="kind"):
        DQNAgent.from_state({"arch": {}})


@torch.no_grad()
def test_dueling_combines_value_and_mean_centred_advantage_per_atom():
    agent = make_agent(atoms=5, v_min=-2.0, v_max=2.0, noisy=False)
    obs = torch.randn(6, OBS_DIM, generator=gen(1))
    value = agent.value(obs).reshape(6, 1, 5)
    advantage = agent.advantage(obs).reshape(6, N_ACTIONS, 5)
    logits = value + advantage - advantage.mean(dim=1, keepdim=True)
    torch.testing.assert_close(agent.logits(obs), logits)
    q = (torch.softmax(logits, dim=-1) * torch.linspace(-2, 2, 5)).sum(-1)
    torch.testing.assert_close(agent.q_values(obs), q)
    plain = make_agent(noisy=False, distributional=False)
    v, a = plain.value(obs), plain.advantage(obs)
    torch.testing.assert_close(plain.q_values(obs), v + a - a.mean(dim=1, keepdim=True))


def test_agent_interface_for_the_operators():
    agent = make_agent(lr=2e-4)
    assert DQNAgent.LEARNING_RATES == ("lr",) and agent.lr == 2e-4
    assert not hasattr(agent, "actor_lr") and not hasattr(agent, "critic_lr")  # one rate, under its own name
    assert agent.hidden_sizes == [16]
    twin = agent.clone()
    with torch.no_grad():
        for p in twin.policy_net.parameters():
            p.add_(1.0)
    twin.policy_net.add_nodes(0, 4, generator=gen(0))
    assert agent.hidden_sizes == [16] and twin.hidden_sizes == [20]
    assert agent.parameters_finite()
    with torch.no_grad():
        twin.value.out.weight_sigma[0, 0] = float("nan")
    assert not twin.parameters_finite()


def test_act_greedy_is_deterministic_noise_free_and_draws_nothing():
    agent = make_agent()
    obs = np.random.default_rng(0).normal(size=(50, OBS_DIM)).astype(np.float32)
    rng = np.random.default_rng(1)
    agent.sample_noise(gen(3))
    actions = agent.act(obs, None, rng)
    assert actions.dtype == np.int64 and actions.shape == (50,)
    assert rng.bit_generator.state == np.random.default_rng(1).bit_generator.state
    with torch.no_grad():
        greedy = agent.q_values(torch.from_numpy(obs)).argmax(-1).numpy()  # act switched the noise off
    np.testing.assert_array_equal(actions, greedy)
    np.testing.assert_array_equal(agent.act(obs, None, rng), actions)


@pytest.mark.parametrize("noisy", [True, False])
@pytest.mark.parametrize("eps", [0.0, 0.3, 1.0])
def test_act_exploring_follows_the_documented_draws(noisy, eps):
    agent = make_agent(noisy=noisy)
    obs = np.random.default_rng(0).normal(size=(2000, OBS_DIM)).astype(np.float32)
    actions = agent.act(obs, eps, np.random.default_rng(7))
    np.testing.assert_array_equal(agent.act(obs, eps, np.random.default_rng(7)), actions)  # reproducible

    replay = np.random.default_rng(7)  # the documented order of draws
    reference = agent.clone()
    if noisy:
        reference.sample_noise(gen(int(replay.integers(2**62))))
    else:
        reference.clear_noise()
    with torch.no_grad():
        greedy = reference.q_values(torch.from_numpy(obs)).argmax(-1).numpy()
    explore = replay.random(2000) < eps
    expected = np.where(explore, replay.integers(N_ACTIONS, size=2000), greedy)
    np.testing.assert_array_equal(actions, expected)
    if eps == 1.0:
        counts = np.bincount(actions, minlength=N_ACTIONS) / 2000
        np.testing.assert_allclose(counts, 1 / N_ACTIONS, atol=0.04)
    if eps == 0.0 and not noisy:
        np.testing.assert_array_equal(actions, agent.act(obs, None, np.random.default_rng(0)))
    if eps == 0.0 and noisy:  # the noise alone explores: some greedy actions change
        assert (actions != agent.act(obs, None, np.random.default_rng(0))).any()


# ----------------------------------------------------------------- the update
def bandit_batch(n=128, seed=0) -> dict[str, torch.Tensor]:
    """One-step episodes: reward +1 for the action (obs[0] > 0), -1 otherwise; Q(s, a) = r."""
    g = np.random.default_rng(seed)
    obs = g.normal(size=(n, OBS_DIM)).astype(np.float32)
    actions = g.integers(0, 2, n)
    rewards = np.where(actions == (obs[:, 0] > 0), 1.0, -1.0).astype(np.float32)
    return as_torch(
        dict(obs=obs, actions=actions, rewards=rewards, next_obs=g.normal(size=(n, OBS_DIM)).astype(np.float32),
             terminated=np.ones(n, np.float32), discounts=np.full(n, 0.99, np.float32))
    )  # fmt: skip


@pytest.mark.parametrize("distributional", [True, False])
def test_updates_learn_a_known_one_step_target(distributional):
    agent = DQNAgent(OBS_DIM, 2, [32], lr=3e-3, distributional=distributional, generator=gen(0))
    learner = DQNLearner(agent)
    batch = bandit_batch()
    g = gen(0)
    losses = [float(dqn_update(learner, batch, CFG, g)) for _ in range(200)]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10]), (losses[:3], losses[-3:])
    agent.clear_noise()
    with torch.no_grad():
        q = agent.q_values(batch["obs"])
    taken = q[torch.arange(128), batch["actions"]]
    assert (taken - batch["rewards"]).abs().mean() < 0.35
    assert (q.argmax(-1) == (batch["obs"][:, 0] > 0).long()).float().mean() > 0.9


@pytest.mark.parametrize("distributional", [True, False])
def test_updates_bootstrap_to_the_fixed_point_with_the_discounts(distributional):
    """One state, reward 1 forever, discounts 0.5 (never terminated): Q = 1 / (1 - 0.5) = 2 for every action."""
    agent = DQNAgent(OBS_DIM, 2, [16], lr=3e-3, distributional=distributional, noisy=False, generator=gen(0))
    learner = DQNLearner(agent)
    obs = torch.ones(32, OBS_DIM)
    batch = dict(obs=obs, actions=torch.arange(32) % 2, rewards=torch.ones(32), next_obs=obs,
                 terminated=torch.zeros(32), discounts=torch.full((32,), 0.5))  # fmt: skip
    cfg = dataclasses.replace(CFG, dqn_tau=0.1)
    for _ in range(300):
        dqn_update(learner, batch, cfg, gen(0))
    with torch.no_grad():
        q = agent.q_values(obs[:1])
    torch.testing.assert_close(q, torch.full((1, 2), 2.0), atol=0.15, rtol=0)


def constant_q_agent(online_next, target_next, online_obs, distributional):
    """A single-network agent whose outputs are constants (zero output weights) set through the output bias:
    ``online_obs`` on observations, ``online_next`` / ``target_next`` (online / target) on next observations
    (the online network's bias is switched between them with the input's first feature)."""
    agent = make_agent((8,), noisy=False, dueling=False, distributional=distributional, atoms=5, v_min=-2.0,
                       v_max=2.0, layer_norm=False, lr=1e-12)  # fmt: skip
    learner = DQNLearner(agent)
    net, target = agent.q, learner.target_networks["q"]
    with torch.no_grad():
        for layer in (net.hidden[0], target.hidden[0]):
            layer.weight.zero_()
            layer.weight[0, 0] = 1.0  # unit 0 = relu(first feature)
            layer.bias.zero_()
        net.out.weight.zero_()
        net.out.weight[:, 0] = torch.tensor(online_next).reshape(-1) - torch.tensor(online_obs).reshape(-1)
        net.out.bias.copy_(torch.tensor(online_obs).reshape(-1))
        target.out.weight.zero_()
        target.out.bias.copy_(torch.tensor(target_next).reshape(-1))
    return agent, learner


@pytest.mark.parametrize("double_q", [True, False])
def test_double_q_picks_the_next_action_with_the_online_network(double_q):
    """Online prefers action 0 on the next state, the target action 1; obs (first feature 0) and next obs
    (first feature 1). Huber(Q(s, 0) - (r + 0.9 * Q_target(s', a*)))."""
    agent, learner = constant_q_agent(
        online_next=[1.0, 0.0, 0.0], target_next=[-5.0, 3.0, 0.0], online_obs=[1.0, 0.0, 0.0], distributional=False
    )
    obs = torch.zeros(4, OBS_DIM)
    next_obs = torch.zeros(4, OBS_DIM)
    next_obs[:, 0] = 1.0
    batch = dict(obs=obs, actions=torch.zeros(4, dtype=torch.int64), rewards=torch.zeros(4), next_obs=next_obs,
                 terminated=torch.zeros(4), discounts=torch.full((4,), 0.9))  # fmt: skip
    loss = dqn_update(learner, batch, dataclasses.replace(CFG, double_q=double_q), gen(0))
    # double: a* = 0, target -4.5, error 5.5 -> Huber 5.0; otherwise a* = 1, target 2.7, error 1.7 -> 1.2
    assert float(loss) == pytest.approx(5.0 if double_q else 1.2, abs=1e-5)


@pytest.mark.parametrize("double_q", [True, False])
def test_distributional_loss_is_the_cross_entropy_to_the_projected_target(double_q):
    online_next = [[0.0, 0.0, 0.0, 0.0, 3.0], [3.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 5]  # online: action 0 is best
    target_next = [[3.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 2.0, 0.0], [0.0] * 5]  # target: action 1 is best
    online_obs = [[0.5, 0.0, -0.5, 1.0, 0.0], [0.0] * 5, [0.0] * 5]
    agent, learner = constant_q_agent(online_next, target_next, online_obs, distributional=True)
    obs, next_obs = torch.zeros(2, OBS_DIM), torch.zeros(2, OBS_DIM)
    next_obs[:, 0] = 1.0
    batch = dict(obs=obs, actions=torch.zeros(2, dtype=torch.int64), rewards=torch.tensor([0.5, -0.25]),
                 next_obs=next_obs, terminated=torch.tensor([0.0, 1.0]), discounts=torch.full((2,), 0.9))  # fmt: skip
    loss = dqn_update(learner, batch, dataclasses.replace(CFG, double_q=double_q), gen(0))
    chosen = torch.tensor(target_next[0 if double_q else 1]).softmax(-1).expand(2, 5)
    support = torch.linspace(-2.0, 2.0, 5)
    target = categorical_projection(chosen, batch["rewards"], torch.tensor([0.9, 0.0]), support, -2.0, 2.0)
    expected = -(target * torch.tensor(online_obs[0]).log_softmax(-1)).sum(-1).mean()
    assert float(loss) == pytest.approx(float(expected), abs=1e-5)


def test_update_noise_order_soft_target_and_gradient_clip():
    agent = make_agent()
    learner = DQNLearner(agent)
    batch = bandit_batch(64)
    batch["actions"] = batch["actions"] % N_ACTIONS
    target_before = [p.detach().clone() for p in learner.target_params]
    cfg = dataclasses.replace(CFG, dqn_grad_clip=0.01, dqn_tau=0.25)
    reference = agent.clone()
    dqn_update(learner, batch, cfg, gen(11))
    # the noise: the online networks first, then the targets, one draw per network, from the generator
    g = gen(11)
    reference.sample_noise(g)
    target_copies = {n: copy.deepcopy(net) for n, net in reference.networks.items()}
    for net in target_copies.values():
        net.sample_noise(g)
    for name, net in agent.networks.items():
        for mine, ref in zip(net.linears, reference.networks[name].linears):
            assert mine.noise_on and torch.equal(mine.eps_in, ref.eps_in) and torch.equal(mine.eps_out, ref.eps_out)
        for mine, ref in zip(learner.target_networks[name].linears, target_copies[name].linears):
            assert mine.noise_on and torch.equal(mine.eps_in, ref.eps_in) and torch.equal(mine.eps_out, ref.eps_out)
    # the global gradient norm was clipped before the step (the gradients stay until the next zero_grad)
    norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in learner.online_params]))
    assert float(norm) <= 0.01 + 1e-6
    # soft target update after the step
    for before, target, online in zip(target_before, learner.target_params, learner.online_params):
        torch.testing.assert_close(target, before + 0.25 * (online.detach() - before))
    assert not any(p.requires_grad for p in learner.target_params)


def test_update_is_deterministic_per_generator_seed():
    results = []
    for seed in (0, 0, 1):
        agent = make_agent()
        learner = DQNLearner(agent)
        batch = bandit_batch(64)
        for _ in range(3):
            dqn_update(learner, batch, CFG, gen(seed))
        results.append(weights(agent))
    assert max_diff(results[0], results[1]) == 0
    assert max_diff(results[0], results[2]) > 0


# ----------------------------------------------------------------- the trainer
def dqn_replay(n=300, seed=0) -> ReplayMemory:
    g = np.random.default_rng(seed)
    replay = ReplayMemory(1000, (OBS_DIM,), (), discrete=True)
    replay.add(
        g.normal(size=(n, OBS_DIM)),
        g.integers(0, N_ACTIONS, n),
        g.normal(size=n),
        g.normal(size=(n, OBS_DIM)),
        (g.random(n) < 0.1).astype(np.float32),
        np.full(n, 0.99**3, np.float32),
    )
    return replay


TRAIN_CFG = dataclasses.replace(CFG, dqn_batch_size=32)


def test_trainer_trains_each_member_from_its_own_replay_deterministically():
    base = make_agent()
    replays = [dqn_replay(seed=1), dqn_replay(seed=2)]
    members = [base.clone(), base.clone()]
    stats = DQNTrainer(TRAIN_CFG).train(members, replays, 30, [5, 5])
    assert [s.steps for s in stats] == [30, 30]
    assert all(s.actor_loss == 0.0 and not s.diverged and math.isfinite(s.value_loss) for s in stats)
    assert max_diff(weights(members[0]), weights(members[1])) > 0  # different data, same seed
    for member, replay, stat in zip(members, replays, stats):
        alone = base.clone()
        again = train_dqn(alone, replay, 30, TRAIN_CFG, 5)  # the same member trained on its replay alone
        assert max_diff(weights(alone), weights(member)) == 0
        assert again.value_loss == stat.value_loss
        assert not any(l.noise_on for net in member.networks.values() for l in net.linears)  # left noise-free


def test_train_dqn_is_the_documented_loop_of_updates():
    """``steps`` updates in blocks of 100: batch indices from default_rng(seed), noise from a torch generator."""
    base, replay = make_agent(), dqn_replay()
    cfg = dataclasses.replace(CFG, dqn_batch_size=8)
    trained = base.clone()
    stats = train_dqn(trained, replay, 105, cfg, 9)
    reference = base.clone()
    learner, rng, g = DQNLearner(reference), np.random.default_rng(9), gen(9)
    losses = []
    for block in (100, 5):
        for idx in replay.sample_indices((block, 8), rng):
            losses.append(float(dqn_update(learner, as_torch(replay.gather(idx)), cfg, g)))
    assert max_diff(weights(trained), weights(reference)) == 0
    assert stats.steps == 105 and stats.value_loss == pytest.approx(np.mean(losses), rel=1e-5)


def test_trainer_shared_replay_seeds_and_divergence():
    base = make_agent()
    replay = dqn_replay()
    members = [base.clone(), base.clone(), base.clone()]
    DQNTrainer(TRAIN_CFG).train(members, replay, 20, [3, 3, 4])
    assert max_diff(weights(members[0]), weights(members[1])) == 0
    assert max_diff(weights(members[0]), weights(members[2])) > 0
    assert max_diff(weights(members[0]), weights(base)) > 0
    broken = base.clone()
    with torch.no_grad():
        broken.value.hidden[0].weight[0, 0] = float("nan")
    assert train_dqn(broken, replay, 5, TRAIN_CFG, 0).diverged
    with pytest.raises(ValueError, match="2 replays for 3 members"):
        DQNTrainer(TRAIN_CFG).train(members, [replay, replay], 5, [0, 1, 2])
