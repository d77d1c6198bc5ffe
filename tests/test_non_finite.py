"""One bad member, or a task that returns NaN, must not end the run: non-finite transitions never enter a replay."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny import TINY_META_EPISODE

from autorl_gym import SEARLEnv
from autorl_gym.evaluation import Rollout, without_non_finite


class NaNReward(gym.Wrapper):
    """Pendulum whose reward is NaN at step 3 of every ``every``-th episode (``every=1``: of every episode)."""

    def __init__(self, env: gym.Env, every: int) -> None:
        super().__init__(env)
        self.every, self.episodes, self.t = every, 0, 0

    def reset(self, **kwargs):
        self.episodes += 1
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.episodes % self.every == 0 and self.t == 3:
            reward = float("nan")
        return obs, reward, terminated, truncated, info


for every in (1, 2):
    gym.register(
        f"NaNRewardPendulum{every}-v0",
        entry_point=lambda every=every, **kwargs: NaNReward(gym.make("Pendulum-v1", **kwargs), every),
        max_episode_steps=200,
    )


def replay_is_finite(env) -> bool:
    replay = env.unwrapped.searl.replay
    n = len(replay)
    return all(np.isfinite(a[:n]).all() for a in (replay.obs, replay.next_obs, replay.actions, replay.rewards))


def test_without_non_finite_drops_whole_episodes_and_keeps_the_steps():
    rows = 6  # two 3-step episodes; a NaN action in the second
    t = {
        "obs": np.zeros((rows, 2), np.float32),
        "actions": np.zeros((rows, 1), np.float32),
        "rewards": np.ones(rows, np.float32),
        "next_obs": np.zeros((rows, 2), np.float32),
        "terminated": np.array([0, 0, 1, 0, 0, 0], np.float32),
        "truncated": np.array([0, 0, 0, 0, 0, 1], np.float32),
    }
    clean = Rollout(returns=[3.0, 3.0], steps=rows, transitions=t)
    assert without_non_finite(clean) == (clean, None)
    t["actions"][4] = np.nan
    kept, line = without_non_finite(Rollout(returns=[3.0, 3.0], steps=rows, transitions=t))
    assert kept.returns == [3.0] and kept.steps == rows and len(kept.transitions["rewards"]) == 3
    assert line == "non-finite actions in 1 of 6 steps: 1 of 2 episodes left out of the replay and of the fitness"
    t["obs"][0, 1] = np.inf
    t["rewards"][1] = np.nan
    none_left, line = without_non_finite(Rollout(returns=[3.0, 3.0], steps=rows, transitions=t))
    assert none_left.fitness == float("-inf") and len(none_left.transitions["obs"]) == 0
    assert "non-finite observations, actions, rewards in 3 of 6 steps: 2 of 2 episodes" in line


def test_a_member_with_finite_weights_and_nan_actions_pays_alone(caplog):
    """Regression: its NaN transitions went into the shared replay and next generation every member diverged
    ("generation 2 spent no interactions"). Now its episodes stay out, it gets -inf with a warning naming it, and
    the others train and act on."""
    env = SEARLEnv(**{**TINY_META_EPISODE, "population_size": 3, "budget": 4000})
    env.reset(seed=0)
    searl = env.unwrapped.searl
    bad = searl.population[1]
    with torch.no_grad():  # finite, but the pre-activations overflow: LayerNorm of inf is NaN
        bad.agent.actor.hidden[0].weight.fill_(3e38)
    assert bad.agent.parameters_finite()
    with caplog.at_level("WARNING", logger="autorl_gym.searl"):
        searl.evaluate()
    assert f"member {bad.id}: non-finite observations, actions, rewards" in caplog.text  # NaN acts, NaN states
    assert "fitness -inf" in caplog.text
    assert bad.fitness == float("-inf") and np.isfinite(searl.fitness[[0, 2]]).all()
    assert replay_is_finite(env)
    searl.last_frames = 400
    for _ in range(2):
        obs, _, terminated, _, info = env.step(np.zeros(3, dtype=np.int64))
        assert replay_is_finite(env)
        assert sum(np.isfinite(r["fitness"]) for r in info["records"]) >= 2  # the others go on
        assert not any(r["diverged"] for r in info["records"] if r["id"] != bad.id)


def test_a_task_with_occasional_nan_rewards_costs_those_episodes_only():
    env = SEARLEnv(**{**TINY_META_EPISODE, "task": "NaNRewardPendulum2-v0", "min_eval_steps": 400, "budget": 5000})
    obs, info = env.reset(seed=0)
    assert replay_is_finite(env)
    terminated = False
    while not terminated:
        obs, _, terminated, _, info = env.step(np.zeros(2, dtype=np.int64))
        assert replay_is_finite(env)
        for record in info["records"]:  # every member ran two episodes, one of them with a NaN reward
            assert np.isfinite(record["fitness"]) and "1 of 2 episodes" in record["non_finite"]
    assert len(env.unwrapped.searl.replay) > 0


def test_a_task_that_is_nan_in_every_episode_is_said_once_and_the_budget_is_spent(caplog):
    env = SEARLEnv(**{**TINY_META_EPISODE, "task": "NaNRewardPendulum1-v0", "budget": 1500})
    with caplog.at_level("WARNING", logger="autorl_gym.searl"):
        env.reset(seed=0)
        terminated, generations = False, 0
        while not terminated:
            _, _, terminated, _, info = env.step(np.zeros(2, dtype=np.int64))
            generations += 1
    assert info["interactions"] >= 1500 and generations >= 2  # no dead end: the budget was spent
    assert caplog.text.count("every episode of every member held non-finite values") == 1
    assert "have no transitions to learn from yet" in caplog.text
    assert len(env.unwrapped.searl.replay) == 0
    assert all(r["fitness"] == float("-inf") and r["train_steps"] >= 0 for r in info["records"])


@pytest.mark.parametrize("shared_replay", [True, False])
def test_members_without_transitions_skip_training_and_the_rest_train(shared_replay):
    env = SEARLEnv(**TINY_META_EPISODE, shared_replay=shared_replay)
    env.reset(seed=0)
    searl = env.unwrapped.searl
    if not shared_replay:
        searl.replays[1] = searl.replays[1].__class__(searl.cfg.run.replay_capacity, (3,), (1,))  # emptied
    stats = searl.train(20)
    if shared_replay:
        assert all(s.steps == 20 for s in stats)
    else:
        assert stats[0].steps == 20 and stats[1].steps == 0 and np.isnan(stats[1].value_loss)
        assert searl.population[0].age == 1 and searl.population[1].age == 0
