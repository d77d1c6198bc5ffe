"""Controllers: valid actions, the bandit's credit assignment, the learned controller's training and save/load."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation
from tiny import TINY_META_EPISODE as TINY

from agents import (
    ARGUMENT_CONTROLLERS,
    CONTROLLERS,
    BanditMutationPolicy,
    FixedOperatorPolicy,
    LearnedMutationPolicy,
    MutationPolicy,
    SlotPolicy,
    UniformMutationPolicy,
    make_controller,
    run_meta_episode,
    train_learned_controller,
    trained_tasks,
)
from agents.bandit import offspring_gain
from agents.training.reinforce import ReturnBaseline, returns_to_go
from autorl_gym import OPERATOR_CODES, OPERATORS, SEARLEnv


@pytest.fixture(scope="module")
def spaces_env():
    """A 4-slot env for space checks only (never reset: building it is cheap)."""
    env = SEARLEnv(task="Pendulum-v1", population_size=4, hidden_sizes=[8])
    yield env
    env.close()


def controllers(env):
    space = env.action_space
    return [
        UniformMutationPolicy(space, seed=0),
        FixedOperatorPolicy(space, "noop"),
        FixedOperatorPolicy(space, 3),
        BanditMutationPolicy(space, method="ucb", seed=0),
        BanditMutationPolicy(space, method="softmax", per_slot=True, seed=0),
        LearnedMutationPolicy(env.observation_space, space, hidden_sizes=(16,), seed=0),
        LearnedMutationPolicy(env.observation_space, space, hidden_sizes=(16,), greedy=True, seed=0),
    ]


def record(slot, code, fitness, parent_fitness, id_=None, parent_id=None):
    return {
        "slot": slot,
        "id": 100 + slot if id_ is None else id_,
        "parent_id": parent_id,
        "operator": "init" if code < 0 else list(OPERATOR_CODES)[code],
        "code": code,
        "fitness": fitness,
        "parent_fitness": parent_fitness,
    }


# ------------------------------------------------------------------ all controllers
def test_every_controller_returns_valid_actions_for_random_observations(spaces_env):
    spaces_env.observation_space.seed(0)
    for policy in controllers(spaces_env):
        assert isinstance(policy, MutationPolicy)
        for _ in range(5):
            obs = spaces_env.observation_space.sample()
            action = np.asarray(policy(obs, {"records": []}))
            assert spaces_env.action_space.contains(action), (policy, action)


def test_fixed_operator_policy_accepts_names_and_codes_and_rejects_others(spaces_env):
    space = spaces_env.action_space
    obs = spaces_env.observation_space.sample()
    assert FixedOperatorPolicy(space, "hyperparameter")(obs, {}).tolist() == [4] * 4
    assert FixedOperatorPolicy(space, np.int64(1))(obs, {}).tolist() == [1] * 4
    for bad in ("grow", 5, -1):
        with pytest.raises(ValueError, match="noop"):
            FixedOperatorPolicy(space, bad)
    for bad in (True, 1.0, None):
        with pytest.raises(TypeError):
            FixedOperatorPolicy(space, bad)
    with pytest.raises(ValueError, match="outside the action space"):
        FixedOperatorPolicy(spaces.MultiDiscrete([3, 3]), "architecture")


def test_controllers_are_reproducible_from_their_seed(spaces_env):
    obs = spaces_env.observation_space.sample()
    for make in (
        lambda: UniformMutationPolicy(spaces_env.action_space, seed=7),
        lambda: BanditMutationPolicy(spaces_env.action_space, method="softmax", seed=7),
        lambda: LearnedMutationPolicy(spaces_env.observation_space, spaces_env.action_space, hidden_sizes=(8,), seed=7),
    ):
        a, b = make(), make()
        assert [a(obs, {}).tolist() for _ in range(5)] == [b(obs, {}).tolist() for _ in range(5)]


# ------------------------------------------------------------------ bandit
def test_bandit_credits_each_offspring_against_its_own_parent():
    bandit = BanditMutationPolicy(spaces.MultiDiscrete([5] * 4), seed=0)
    obs = {}
    # Start evaluation: slot fitness 1, 5, 4, 9 (no credit: there is no parent yet).
    start = {"generation": 0, "records": [record(s, -1, f, None, id_=s) for s, f in enumerate([1.0, 5.0, 4.0, 9.0])]}
    bandit(obs, start)
    assert bandit.counts.sum() == 0
    # Selection copied old slots 3, 3, 1, 2 into the new slots, so the parents' fitness is
    # 9, 9, 5, 4 -- not the start fitness of the same slot index.
    step = {
        "generation": 1,
        "records": [
            record(0, 0, 15.0, 9.0, parent_id=3),  # noop: +6
            record(1, 3, -1.0, 9.0, parent_id=3),  # architecture: -10
            record(2, 3, 11.0, 5.0, parent_id=1),  # architecture: +6
            record(3, 1, float("nan"), 4.0, parent_id=2),  # gaussian diverged: ignored
        ],
    }
    bandit(obs, step)
    np.testing.assert_array_equal(bandit.counts, [[1, 0, 0, 2, 0]])
    np.testing.assert_allclose(bandit.means, [[6.0, 0.0, 0.0, -2.0, 0.0]])
    assert bandit.scale == pytest.approx(np.std([6.0, -10.0, 6.0], ddof=1))
    # The same info again (e.g. the policy called twice) is not counted twice.
    bandit(obs, step)
    np.testing.assert_array_equal(bandit.counts, [[1, 0, 0, 2, 0]])
    bandit.reset()
    assert bandit.counts.sum() == 0 and bandit.sums.sum() == 0


def test_bandit_finds_the_parent_by_id_when_a_record_lacks_parent_fitness():
    bandit = BanditMutationPolicy(spaces.MultiDiscrete([5] * 2), per_slot=True, seed=0)
    bandit({}, {"generation": 0, "records": [record(0, -1, 3.0, None, id_=10), record(1, -1, 8.0, None, id_=11)]})
    step = {
        "generation": 1,
        "records": [record(0, 4, 10.0, None, id_=12, parent_id=11), record(1, 2, 1.0, None, id_=13, parent_id=10)],
    }
    bandit({}, step)
    expected = np.zeros((2, 5))
    expected[0, 4] = 10.0 - 8.0  # slot 0 was copied from id 11
    expected[1, 2] = 1.0 - 3.0  # slot 1 from id 10
    np.testing.assert_allclose(bandit.means, expected)
    np.testing.assert_array_equal(bandit.counts, expected != 0)


def test_offspring_gain_ignores_start_records_and_non_finite_values():
    assert offspring_gain(record(0, 1, 5.0, 2.0)) == 3.0
    assert offspring_gain(record(0, -1, 5.0, None)) is None
    assert offspring_gain(record(0, 1, float("-inf"), 2.0)) is None
    assert offspring_gain(record(0, 1, 5.0, float("nan"))) is None


def test_bandit_learns_before_acting_and_tries_every_operator_first():
    bandit = BanditMutationPolicy(spaces.MultiDiscrete([5] * 4), method="ucb", seed=1)
    first = bandit({}, {"generation": 0, "records": []})
    assert len(set(first.tolist())) == 4  # provisional pulls spread one call over operators
    step = {"generation": 1, "records": [record(s, code, 1.0, 0.0) for s, code in enumerate([0, 1, 1, 3])]}
    second = bandit({}, step)  # credit for 0, 1, 3 arrives with this call; 2 and 4 are untried
    assert {2, 4} <= set(second.tolist())


def test_bandit_exploits_the_best_operator_once_explored():
    space = spaces.MultiDiscrete([5] * 3)
    gains = {0: -1.0, 1: -1.0, 2: 5.0, 3: -1.0, 4: -1.0}
    for method, kwargs in (("ucb", {"exploration": 0.1}), ("softmax", {"temperature": 0.05})):
        bandit = BanditMutationPolicy(space, method=method, seed=0, **kwargs)
        for generation in range(1, 21):
            codes = [(generation + s) % 5 for s in range(3)]
            bandit(
                {},
                {
                    "generation": generation,
                    "records": [record(s, c, gains[c], 0.0, id_=10 * generation + s) for s, c in enumerate(codes)],
                },
            )
        picks = np.concatenate([bandit({}, {"generation": 99, "records": []}) for _ in range(10)])
        assert np.mean(picks == 2) > 0.6, (method, picks)


def test_bandit_discount_forgets_old_credit():
    bandit = BanditMutationPolicy(spaces.MultiDiscrete([5] * 2), discount=0.5, seed=0)
    bandit({}, {"generation": 1, "records": [record(0, 1, 4.0, 0.0)]})
    bandit({}, {"generation": 2, "records": [record(0, 1, 1.0, 0.0, id_=7)]})
    assert bandit.counts[0, 1] == pytest.approx(1.5)
    assert bandit.means[0, 1] == pytest.approx((0.5 * 4.0 + 1.0) / 1.5)


def test_bandit_statistics_match_the_records_of_a_real_meta_episode():
    env = SEARLEnv(**TINY)
    bandit = BanditMutationPolicy(env.action_space, seed=0)
    obs, info = env.reset(seed=0)
    infos, terminated = [], False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(bandit(obs, info))
        infos.append(info)
    bandit.update(info)  # the last info was not acted on
    env.close()
    sums, counts = np.zeros(5), np.zeros(5)
    for step_info in infos:
        for r in step_info["records"]:
            if math.isfinite(r["fitness"] - r["parent_fitness"]):
                sums[r["code"]] += r["fitness"] - r["parent_fitness"]
                counts[r["code"]] += 1
    assert counts.sum() >= 2
    np.testing.assert_array_equal(bandit.counts[0], counts)
    np.testing.assert_allclose(bandit.sums[0], sums)


def test_run_meta_episode_summarises_a_run_and_resets_the_policy():
    env = SEARLEnv(**TINY)
    bandit = BanditMutationPolicy(env.action_space, seed=0)
    bandit.counts += 1
    summary = run_meta_episode(env, bandit, seed=0)
    fixed = run_meta_episode(env, FixedOperatorPolicy(env.action_space, "noop"), seed=0)
    env.close()
    assert summary["interactions"] >= TINY["budget"] and summary["task"] == "Pendulum-v1"
    assert bandit.counts.sum() == 2 * (summary["generations"] - 1)  # reset() ran; the last info is never acted on
    assert summary["return"] == pytest.approx(summary["final_best"] - summary["initial_best"])
    assert fixed["operators"] == {
        "noop": 2 * fixed["generations"],
        "gaussian": 0,
        "activation": 0,
        "architecture": 0,
        "hyperparameter": 0,
    }


# ------------------------------------------------------------------ learned
def test_learned_policy_flattens_like_flatten_observation(spaces_env):
    policy = LearnedMutationPolicy(spaces_env.observation_space, spaces_env.action_space, hidden_sizes=(8,), seed=0)
    obs = spaces_env.observation_space.sample()
    flat = spaces.flatten(spaces_env.observation_space, obs)
    np.testing.assert_array_equal(policy.flatten(obs), flat)
    np.testing.assert_array_equal(policy.logits(obs), policy.logits(flat))
    # An untrained policy is close to uniform (SEARL's default).
    probs = torch.softmax(policy.logits(obs), dim=-1)
    assert torch.allclose(probs, torch.full_like(probs, 0.2), atol=0.02)
    with pytest.raises(ValueError, match="expects"):
        policy.flatten(flat[:-1])


def test_learned_policy_trains_and_round_trips_through_save_and_load(tmp_path):
    env = SEARLEnv(**TINY)
    policy = LearnedMutationPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    before = [p.detach().clone() for p in policy.net.parameters()]
    history = policy.train(env, episodes=2, tasks=["Pendulum-v1"], episodes_per_update=1, lr=0.05)
    assert [h["episode"] for h in history] == [0, 1] and all("loss" in h for h in history)
    assert all(h["task"] == "Pendulum-v1" and h["generations"] >= 1 for h in history)
    changed = [not torch.equal(a, b) for a, b in zip(before, policy.net.parameters())]
    assert any(changed)
    # The learned controller acts on the FlattenObservation-wrapped env too.
    flat_env = FlattenObservation(env)
    flat_obs, info = flat_env.reset(seed=3)
    dict_obs = spaces.unflatten(env.observation_space, flat_obs)
    policy.save(tmp_path / "ctrl")
    state = torch.load(tmp_path / "ctrl" / "policy.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    assert json.loads((tmp_path / "ctrl" / "policy.json").read_text())["trained_episodes"] == 2
    loaded = LearnedMutationPolicy.load(tmp_path / "ctrl", seed=11)
    assert loaded.trained_episodes == 2 and loaded.observation_space == env.observation_space
    np.testing.assert_array_equal(loaded.act(dict_obs, greedy=True), policy.act(flat_obs, greedy=True))
    again = LearnedMutationPolicy.load(tmp_path / "ctrl", seed=11)
    assert [loaded(flat_obs, info).tolist() for _ in range(8)] == [again(dict_obs, info).tolist() for _ in range(8)]
    torch.testing.assert_close(loaded.logits(flat_obs), policy.logits(flat_obs), rtol=0, atol=0)
    env.close()


class ToyMetaEnv(gym.Env):
    """Same kind of spaces as the meta-env; reward = how many slots chose ``architecture``; 4 steps."""

    task = "toy"

    def __init__(self):
        box = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"fitness": box, "budget_spent": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)}
        )
        self.action_space = spaces.MultiDiscrete([5, 5])
        self.t = 0

    def _obs(self):
        return {
            "fitness": self.np_random.uniform(-1, 1, 2).astype(np.float32),
            "budget_spent": np.array([self.t / 4], np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"best_fitness": 0.0, "interactions": 0}

    def step(self, action):
        self.t += 1
        reward = float(np.sum(np.asarray(action) == OPERATOR_CODES["architecture"]))
        return self._obs(), reward, self.t >= 4, False, {"best_fitness": reward, "interactions": self.t}


def test_reinforce_learns_the_rewarded_operator_on_a_toy_meta_env():
    env = ToyMetaEnv()
    policy = LearnedMutationPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    obs, _ = env.reset(seed=0)
    before = torch.softmax(policy.logits(obs), -1)[:, OPERATOR_CODES["architecture"]]
    history = policy.train(env, episodes=60, lr=0.03, episodes_per_update=2)
    after = torch.softmax(policy.logits(obs), -1)[:, OPERATOR_CODES["architecture"]]
    assert torch.all(before < 0.25) and torch.all(after > 0.6), (before, after)
    assert np.mean([h["return"] for h in history[-10:]]) > np.mean([h["return"] for h in history[:10]])


def test_learned_policy_rejects_a_mismatched_env_and_a_bad_directory(tmp_path, spaces_env):
    policy = LearnedMutationPolicy(spaces_env.observation_space, spaces_env.action_space, hidden_sizes=(8,), seed=0)
    small = SEARLEnv(**TINY)
    with pytest.raises(ValueError, match="does not fit"):
        policy.train(small, episodes=1)
    small.close()
    with pytest.raises(ValueError, match="does not hold"):
        LearnedMutationPolicy.load(tmp_path / "nothing")


def test_make_controller_builds_every_named_controller(tmp_path):
    env = SEARLEnv(**TINY)
    settings = {k: v for k, v in TINY.items() if k != "task"}
    train_learned_controller(
        tmp_path / "ctrl", tasks=["Pendulum-v1"], episodes=1, settings=settings, policy_hidden_sizes=(8,)
    )
    assert trained_tasks(tmp_path / "ctrl") == ["Pendulum-v1"] and trained_tasks(tmp_path) is None
    named = SEARLEnv(**TINY, argument_actions=True)  # every controller acts on it; pb2 only on it
    obs = env.observation_space.sample()
    for name in set(CONTROLLERS) - {"ppo"}:  # the packaged PPO fits the benchmark's shapes only (test_sb3.py)
        for e in (env, named) if name not in ARGUMENT_CONTROLLERS else (named,):
            policy = make_controller(name, e, seed=0, learned=str(tmp_path / "ctrl"))
            assert e.action_space.contains(np.asarray(policy(obs, {"records": []}))), name
    named.close()
    assert isinstance(make_controller("noop", env), FixedOperatorPolicy)
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("random-search", env)
    assert isinstance(make_controller("learned", env), SlotPolicy)  # no directory: the packaged controller
    with pytest.raises(ValueError, match="does not hold"):
        make_controller("learned", env, learned=str(tmp_path / "nothing"))
    env.close()


def test_returns_to_go_and_the_per_task_baseline():
    np.testing.assert_allclose(returns_to_go([1.0, 2.0, 3.0], gamma=1.0), [6.0, 5.0, 3.0])
    np.testing.assert_allclose(returns_to_go([1.0, 2.0], gamma=0.5), [2.0, 2.0])
    baseline = ReturnBaseline(rate=0.5)
    np.testing.assert_array_equal(baseline.advantages("A", np.array([4.0, 2.0])), [0.0, 0.0])  # first visit
    advantage = baseline.advantages("A", np.array([8.0, 2.0]))
    assert advantage[0] > 0 and advantage[1] == 0
    # A task with rewards 1000x larger gets advantages of the same size.
    baseline.advantages("B", np.array([4000.0, 2000.0]))
    np.testing.assert_allclose(baseline.advantages("B", np.array([8000.0, 2000.0])), advantage)


def test_uniform_policy_draws_only_from_an_operator_subset():
    from gymnasium import spaces as gym_spaces

    space = gym_spaces.MultiDiscrete([5] * 6)
    policy = UniformMutationPolicy(space, seed=0, operators=["noop", "architecture", "hyperparameter"])
    drawn = np.concatenate([policy({}, {}) for _ in range(200)])
    assert set(drawn.tolist()) == {0, 3, 4}
    full = UniformMutationPolicy(space, seed=3, operators=list(OPERATORS))  # all five: SEARL's exact stream
    assert np.array_equal(
        np.stack([full({}, {}) for _ in range(5)]),
        np.stack([p({}, {}) for p in [UniformMutationPolicy(space, seed=3)] for _ in range(5)]),
    )
    for bad in ([], ["mutate_everything"]):
        with pytest.raises(ValueError, match="non-empty subset"):
            UniformMutationPolicy(space, seed=0, operators=bad)
