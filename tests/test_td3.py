"""TD3: the update, the target, action bounds, determinism and the per-phase learner."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from autorl_gym.algorithms.td3 import TD3Agent, TD3Config, TD3Learner, td3_update
from autorl_gym.algorithms.td3.sequential import train_td3
from autorl_gym.replay import ReplayMemory
from autorl_gym.trainers.phase import batch_to_torch

OBS_DIM = 3
LOW, HIGH = np.array([-1.0, 0.0]), np.array([3.0, 2.0])  # asymmetric bounds
CFG = TD3Config()


def make_agent(hidden=(32,), seed=0, **kwargs) -> TD3Agent:
    return TD3Agent(OBS_DIM, LOW, HIGH, list(hidden), generator=torch.Generator().manual_seed(seed), **kwargs)


def random_batch(n=100, seed=0, terminated=None) -> dict[str, np.ndarray]:
    g = np.random.default_rng(seed)
    term = g.integers(0, 2, n) if terminated is None else np.full(n, terminated)
    return {
        "obs": g.normal(size=(n, OBS_DIM)).astype(np.float32),
        "actions": g.uniform(LOW, HIGH, size=(n, 2)).astype(np.float32),
        "rewards": g.normal(size=n).astype(np.float32),
        "next_obs": g.normal(size=(n, OBS_DIM)).astype(np.float32),
        "terminated": term.astype(np.float32),
    }


def filled_replay(n=500, seed=0) -> ReplayMemory:
    replay = ReplayMemory(1000, (OBS_DIM,), (2,))
    b = random_batch(n, seed)
    replay.add(b["obs"], b["actions"], b["rewards"], b["next_obs"], b["terminated"])
    return replay


def to_torch(batch):
    return batch_to_torch(batch, torch.device("cpu"))


def draw_noise(batch: dict[str, torch.Tensor], seed: int) -> torch.Tensor:
    """Raw N(0, 1) target-policy noise shaped like the batch's actions, from ``seed``."""
    return torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(seed))


def states(agent: TD3Agent) -> dict[str, dict[str, torch.Tensor]]:
    return {n: {k: v.detach().clone() for k, v in net.state_dict().items()} for n, net in agent.networks.items()}


def assert_states_equal(a, b) -> None:
    assert a.keys() == b.keys()
    for net in a:
        assert a[net].keys() == b[net].keys()
        for k in a[net]:
            assert torch.equal(a[net][k], b[net][k]), (net, k)


# ----------------------------------------------------------------- the update
def test_repeated_updates_on_fixed_batch_reduce_critic_loss():
    agent = make_agent()
    learner = TD3Learner(agent)
    batch = to_torch(random_batch(100, seed=1))
    losses = [float(td3_update(learner, batch, CFG, (i + 1) % 2 == 0, draw_noise(batch, i))[0]) for i in range(300)]
    assert np.mean(losses[-10:]) < 0.7 * np.mean(losses[:10]), (losses[:3], losses[-3:])
    assert np.mean(losses[-10:]) < np.mean(losses[140:150]) < np.mean(losses[:10])


def test_update_returns_actor_loss_only_on_delayed_steps_and_moves_targets_by_tau():
    agent = make_agent()
    learner = TD3Learner(agent)
    batch = to_torch(random_batch(100, seed=2))
    actor_before = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    targets_before = [p.detach().clone() for p in learner.target_params]

    critic_loss, actor_loss = td3_update(learner, batch, CFG, update_actor=False, noise=draw_noise(batch, 0))
    assert actor_loss is None and torch.isfinite(critic_loss)
    for k, v in agent.actor.state_dict().items():
        assert torch.equal(v, actor_before[k]), k  # the actor waits for the delayed step
    for p, q in zip(learner.target_params, targets_before):
        assert torch.equal(p, q)  # targets too

    critic_loss, actor_loss = td3_update(learner, batch, CFG, update_actor=True, noise=draw_noise(batch, 1))
    assert actor_loss is not None and torch.isfinite(actor_loss)
    assert any(not torch.equal(v, actor_before[k]) for k, v in agent.actor.state_dict().items())
    for target, old, online in zip(learner.target_params, targets_before, learner.online_params):
        expected = old + CFG.tau * (online.detach() - old)
        torch.testing.assert_close(target, expected, atol=1e-6, rtol=1e-5)


def test_given_noise_fixes_the_update_and_enters_the_target():
    batch = to_torch(random_batch(100, seed=3))
    a, b, c = make_agent(seed=4), make_agent(seed=4), make_agent(seed=4)
    noise = draw_noise(batch, 9)
    td3_update(TD3Learner(a), batch, CFG, True, noise)
    td3_update(TD3Learner(b), batch, CFG, True, noise.clone())
    td3_update(TD3Learner(c), batch, CFG, True, noise + 1.0)
    assert_states_equal(states(a), states(b))
    assert not torch.equal(a.critic_1.out.weight, c.critic_1.out.weight)  # the noise really enters the target


def test_target_is_clipped_double_q_with_smoothing_and_terminal_mask():
    """Recompute the TD3 target by hand and compare the critic loss of the first update."""
    cfg = dataclasses.replace(CFG, gamma=0.9)
    agent = make_agent()
    learner = TD3Learner(agent)
    batch = to_torch(random_batch(64, seed=3))
    with torch.no_grad():
        noise = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(11))
        noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip) * agent.action_scale
        next_a = learner.actor_target(batch["next_obs"]) * agent.action_scale + agent.action_bias
        next_a = torch.max(torch.min(next_a + noise, agent.action_high), agent.action_low)
        x = torch.cat([batch["next_obs"], next_a], -1)
        next_q = torch.min(learner.critic_1_target(x), learner.critic_2_target(x)).squeeze(-1)
        target = batch["rewards"] + cfg.gamma * (1 - batch["terminated"]) * next_q
        q_in = torch.cat([batch["obs"], batch["actions"]], -1)
        expected = nn.functional.mse_loss(agent.critic_1(q_in).squeeze(-1), target) + nn.functional.mse_loss(
            agent.critic_2(q_in).squeeze(-1), target
        )
    loss, _ = td3_update(learner, batch, cfg, False, draw_noise(batch, 11))
    torch.testing.assert_close(loss, expected, atol=1e-6, rtol=1e-6)


def first_critic_loss(batch, gamma: float, seed: int = 0) -> float:
    agent = make_agent(seed=seed)
    learner = TD3Learner(agent)
    batch = to_torch(batch)
    loss, _ = td3_update(learner, batch, dataclasses.replace(CFG, gamma=gamma), False, draw_noise(batch, 5))
    return float(loss)


def test_terminated_transitions_do_not_bootstrap():
    terminal = random_batch(50, seed=4, terminated=1.0)
    # target == reward when terminated: gamma does not matter at all
    assert first_critic_loss(terminal, 0.0) == first_critic_loss(terminal, 0.99)
    # ... and the loss is the plain regression onto the reward
    agent = make_agent(seed=0)
    with torch.no_grad():
        q_in = torch.cat([torch.from_numpy(terminal["obs"]), torch.from_numpy(terminal["actions"])], -1)
        r = torch.from_numpy(terminal["rewards"])
        manual = nn.functional.mse_loss(agent.critic_1(q_in).squeeze(-1), r) + nn.functional.mse_loss(
            agent.critic_2(q_in).squeeze(-1), r
        )
    assert first_critic_loss(terminal, 0.99) == pytest.approx(float(manual), rel=1e-6)
    # non-terminal transitions do bootstrap
    ongoing = random_batch(50, seed=4, terminated=0.0)
    assert first_critic_loss(ongoing, 0.0) != first_critic_loss(ongoing, 0.99)


# -------------------------------------------------------------------- actions
def test_actor_output_within_asymmetric_bounds():
    agent = make_agent()
    assert torch.equal(agent.action_scale, torch.tensor([2.0, 1.0]))
    assert torch.equal(agent.action_bias, torch.tensor([1.0, 1.0]))
    obs = torch.randn(2000, OBS_DIM, generator=torch.Generator().manual_seed(0)) * 10
    low, high = LOW.astype(np.float32), HIGH.astype(np.float32)
    with torch.no_grad():
        a = agent.policy(obs).numpy()
        assert np.all(a >= low) and np.all(a <= high)
        # saturate the output tanh in both directions: the actions land exactly on the bounds
        agent.actor.out.weight.zero_()
        agent.actor.out.bias.fill_(50.0)
        np.testing.assert_array_equal(agent.policy(obs[:4]).numpy(), np.tile(high, (4, 1)))
        agent.actor.out.bias.fill_(-50.0)
        np.testing.assert_array_equal(agent.policy(obs[:4]).numpy(), np.tile(low, (4, 1)))
        agent.actor.out.bias.zero_()  # tanh(0) = 0: the middle of the box
        np.testing.assert_array_equal(agent.policy(obs[:4]).numpy(), np.tile((low + high) / 2, (4, 1)))


def test_act_with_noise_is_clipped_to_bounds_and_seeded():
    agent = make_agent()
    obs = np.random.default_rng(0).normal(size=(500, OBS_DIM)).astype(np.float32)
    a = agent.act(obs, noise=5.0, rng=np.random.default_rng(1))
    assert a.shape == (500, 2) and a.dtype == np.float32
    assert np.all(a >= LOW) and np.all(a <= HIGH)
    assert np.any(a == LOW) and np.any(a == HIGH)  # large noise hits the clip on both sides
    np.testing.assert_array_equal(a, agent.act(obs, noise=5.0, rng=np.random.default_rng(1)))
    clean = agent.act(obs, noise=0.0, rng=np.random.default_rng(1))
    with torch.no_grad():
        np.testing.assert_allclose(clean, agent.policy(torch.from_numpy(obs)).numpy(), atol=1e-6)


def test_target_policy_smoothing_stays_in_bounds():
    """Next actions with smoothing noise are clamped into [low, high] (checked via huge policy noise)."""
    cfg = dataclasses.replace(CFG, policy_noise=100.0, noise_clip=100.0, gamma=1.0)
    agent = make_agent()
    learner = TD3Learner(agent)
    seen = []
    original = learner.critic_1_target.forward

    def spy(x):
        seen.append(x[:, OBS_DIM:].detach().clone())
        return original(x)

    learner.critic_1_target.forward = spy
    batch = to_torch(random_batch(200, seed=6))
    td3_update(learner, batch, cfg, False, draw_noise(batch, 0))
    actions = torch.cat(seen).numpy()
    assert np.all(actions >= LOW - 1e-6) and np.all(actions <= HIGH + 1e-6)
    assert np.any(np.isclose(actions, LOW)) and np.any(np.isclose(actions, HIGH))


# ---------------------------------------------------------------- train phase
def test_train_td3_same_seed_is_deterministic():
    replay = filled_replay()
    a, b, c = make_agent(seed=1), make_agent(seed=1), make_agent(seed=1)
    sa = train_td3(a, replay, 20, CFG, seed=7)
    sb = train_td3(b, replay, 20, CFG, seed=7)
    train_td3(c, replay, 20, CFG, seed=8)
    assert_states_equal(states(a), states(b))
    assert sa == sb
    assert sa.steps == 20 and not sa.diverged
    assert np.isfinite(sa.value_loss) and np.isfinite(sa.actor_loss)
    assert not torch.equal(a.actor.out.weight, c.actor.out.weight)


def test_train_td3_changes_weights_and_keeps_learning_rates():
    replay = filled_replay()
    agent = make_agent(seed=2, actor_lr=3e-4, critic_lr=2e-3)
    before = states(agent)
    train_td3(agent, replay, 4, CFG, seed=0)
    after = states(agent)
    for net in before:
        assert any(not torch.equal(after[net][k], before[net][k]) for k in before[net]), net
    assert (agent.actor_lr, agent.critic_lr) == (3e-4, 2e-3)


def test_train_td3_reports_divergence_without_crashing():
    replay = ReplayMemory(200, (OBS_DIM,), (2,))
    b = random_batch(200, seed=0)
    b["rewards"][:] = np.float32(1e38)  # squared error overflows to inf
    replay.add(b["obs"], b["actions"], b["rewards"], b["next_obs"], b["terminated"])
    stats = train_td3(make_agent(), replay, 4, CFG, seed=0)
    assert stats.diverged


def test_learner_recreates_targets_and_fresh_optimisers():
    agent = make_agent((16,), seed=3, actor_lr=4e-4, critic_lr=2e-3)
    replay = filled_replay()
    train_td3(agent, replay, 6, CFG, seed=0)  # a previous phase: the agent's weights moved
    agent.actor.add_nodes(0, 16, generator=torch.Generator().manual_seed(0))  # and the shape changed
    for net in (agent.critic_1, agent.critic_2):
        net.add_nodes(0, 16, generator=torch.Generator().manual_seed(0))

    learner = TD3Learner(agent)
    for online, target in zip(learner.online, learner.targets):
        assert target is not online
        assert target.hidden_sizes == online.hidden_sizes == [32]
        for (k, p), (_, q) in zip(online.state_dict().items(), target.state_dict().items()):
            assert torch.equal(p, q), k
            assert p.data_ptr() != q.data_ptr(), k
        assert all(not p.requires_grad for p in target.parameters())
    # fresh optimisers: no Adam moments yet, the agent's learning rates, every current parameter
    for opt, lr, nets in (
        (learner.actor_optimizer, 4e-4, [agent.actor]),
        (learner.critic_optimizer, 2e-3, [agent.critic_1, agent.critic_2]),
    ):
        assert len(opt.state) == 0
        assert opt.param_groups[0]["lr"] == lr
        ids = {id(p) for g in opt.param_groups for p in g["params"]}
        assert ids == {id(p) for net in nets for p in net.parameters()}

    # one update fills the state, a new learner starts empty again
    batch = to_torch(random_batch(100))
    td3_update(learner, batch, CFG, True, draw_noise(batch, 0))
    assert len(learner.actor_optimizer.state) > 0 and len(learner.critic_optimizer.state) > 0
    fresh = TD3Learner(agent)
    assert len(fresh.actor_optimizer.state) == 0 and len(fresh.critic_optimizer.state) == 0
    for online, target in zip(fresh.online, fresh.targets):
        for (k, p), (_, q) in zip(online.state_dict().items(), target.state_dict().items()):
            assert torch.equal(p, q), k


def test_target_networks_are_independent_of_the_agent():
    agent = make_agent()
    learner = TD3Learner(agent)
    target_before = {k: v.clone() for k, v in learner.actor_target.state_dict().items()}
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(1.0)
    for k, v in learner.actor_target.state_dict().items():
        assert torch.equal(v, target_before[k]), k


def test_agent_clone_is_deep():
    agent = make_agent()
    copy = agent.clone()
    before = states(agent)
    with torch.no_grad():
        for net in copy.networks.values():
            for p in net.parameters():
                p.mul_(2.0)
    copy.actor_lr = 5e-3
    copy.actor.set_activation("tanh")
    assert_states_equal(states(agent), before)
    assert agent.actor_lr == 1e-3 and agent.actor.activation == "relu"


@pytest.mark.parametrize(
    "hidden, caps",
    [((600,), dict(max_units=1000)), ((16, 16, 16, 16), dict(max_layers=4)), ((8,), dict(layer_norm=False))],
)
def test_agent_state_round_trip_keeps_caps_past_the_defaults(hidden, caps):
    agent = make_agent(hidden, **caps)
    copy = TD3Agent.from_state(agent.state())
    assert copy.hidden_sizes == list(hidden)
    for name, net in copy.networks.items():
        assert net.arch() == agent.networks[name].arch()
    assert_states_equal(states(agent), states(copy))
    obs = torch.randn(5, OBS_DIM)
    assert torch.equal(agent.policy(obs), copy.policy(obs))


@pytest.mark.parametrize("backend", ["sequential", "stacked", "fused"])
def test_preactivation_penalty_gives_a_saturated_actor_its_gradient_back(backend):
    """Past |x| ~ 9 float32 tanh is exactly flat: a saturated actor gets a zero gradient and Adam never moves it
    (docs/algorithms.md, "Results behind the deviations": such members stay collapsed). The penalty pulls it back."""
    from autorl_gym.algorithms.td3 import make_trainer

    replay = filled_replay()
    moved = {}
    for penalty in (0.0, 0.01):
        agents = [make_agent(seed=s) for s in range(2)]
        for agent in agents:
            with torch.no_grad():
                agent.actor.out.bias.fill_(50.0)  # tanh(50 + small) == 1.0 in float32 on every state
        before = [agent.actor.out.bias.detach().clone() for agent in agents]
        cfg = dataclasses.replace(CFG, preactivation_penalty=penalty, batch_size=32)
        make_trainer(backend, cfg).train(agents, replay, 20, [1, 2])
        moved[penalty] = [float((b - a.actor.out.bias.detach()).abs().max()) for b, a in zip(before, agents)]
    assert moved[0.0] == [0.0, 0.0]  # no gradient at all: the actor is stuck
    assert all(m > 5e-3 for m in moved[0.01])  # about lr per actor update, back towards tanh's live range
