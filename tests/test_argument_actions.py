"""Argument actions (``argument_actions=True``): each slot's action names its operator and, optionally, the
operator's argument. Bin 0 keeps SEARL's random draw, so SEARL and every operator-only controller are unchanged;
a named argument is applied as it is and recorded."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from autorl_gym import SEARLEnv, SEARLParallelEnv
from autorl_gym.algorithms.dqn import DQNAgent
from autorl_gym.algorithms.sac import SACAgent
from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.app.cli import main
from autorl_gym.config import SEARLConfig
from autorl_gym.mutation import GAUSSIAN_STRENGTHS, OPERATOR_CODES, mutate, operator_arguments
from tests.tiny import TINY_META_EPISODE

RECORDS = Path(__file__).parent / "data" / "mutation_records.json"
"""What SEARL's operators drew on fixed agents before argument actions existed (the code of 2026-12-24,
``669ffb4``): 40 mutations each of a TD3, a SAC and a DQN agent from one seeded generator."""


def fixed_agents():
    low, high = np.array([-2.0], dtype=np.float32), np.array([2.0], dtype=np.float32)
    g = torch.Generator().manual_seed(0)
    yield "td3", TD3Agent(3, low, high, [16], generator=g)
    yield "sac", SACAgent(3, low, high, [16], generator=g)
    yield "dqn", DQNAgent(4, 2, [16], generator=g)


@pytest.mark.parametrize("choice", [None, 0])
def test_the_default_draws_reproduce_the_records_from_before_argument_actions(choice):
    want = json.loads(RECORDS.read_text())
    cfg = SEARLConfig().mutation
    for name, agent in fixed_agents():
        rng = np.random.default_rng(0)
        codes = np.random.default_rng(1).integers(0, 5, size=40)
        extra = {} if choice is None else {"choice": choice}
        got = [mutate(agent, int(c), rng, cfg, **extra) for c in codes]
        assert json.loads(json.dumps(got, sort_keys=True)) == want[name], name


def test_the_action_space_is_unchanged_by_default_and_pairs_with_argument_actions():
    env = SEARLEnv(**TINY_META_EPISODE)
    assert env.action_space == gym.spaces.MultiDiscrete([5, 5])
    paired = SEARLEnv(**TINY_META_EPISODE, argument_actions=True)
    assert paired.action_space == gym.spaces.MultiDiscrete([5, 6, 5, 6])  # TD3: 5 gaussian strengths are the most
    assert paired.operator_space == env.action_space
    assert paired.arguments["hyperparameter"] == (
        ("actor_lr", 0.8),
        ("actor_lr", 1.2),
        ("critic_lr", 0.8),
        ("critic_lr", 1.2),
    )
    sac = SEARLEnv(**{**TINY_META_EPISODE, "algorithm": "sac"}, argument_actions=True)
    assert sac.argument_bins == 7 and len(sac.arguments["hyperparameter"]) == 6  # alpha_lr too
    dqn = SEARLEnv(task="CartPole-v1", population_size=2, argument_actions=True)
    assert dqn.arguments["architecture"] == ("add_layer", 8, 16, 32) and dqn.arguments["hyperparameter"] == (
        ("lr", 0.8),
        ("lr", 1.2),
    )


def run(env: SEARLEnv, actions) -> list:
    obs, info = env.reset(seed=3)
    out = []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(np.asarray(action))
        out.append((obs, reward, info["records"]))
    env.close()
    return out


def test_bin_zero_everywhere_is_the_run_without_argument_actions():
    codes = [[4, 3], [2, 1], [3, 4]]
    plain = run(SEARLEnv(**{**TINY_META_EPISODE, "budget": 2500}), codes)
    paired = run(
        SEARLEnv(**{**TINY_META_EPISODE, "budget": 2500}, argument_actions=True), [[c[0], 0, c[1], 0] for c in codes]
    )
    for (obs, reward, records), (obs2, reward2, records2) in zip(plain, paired):
        assert reward == reward2 and records == records2
        for key in obs:
            np.testing.assert_array_equal(obs[key], obs2[key])


@pytest.mark.parametrize(
    "operator, argument",
    [
        ("hyperparameter", ("critic_lr", 1.2)),
        ("hyperparameter", ("actor_lr", 0.8)),
        ("architecture", "add_layer"),
        ("architecture", 32),
        ("activation", "tanh"),
        ("gaussian", 2.0),
    ],
)
def test_a_named_argument_is_applied_and_recorded(operator, argument):
    cfg = SEARLConfig().mutation
    agent = next(a for name, a in fixed_agents() if name == "td3")
    values = operator_arguments(agent.LEARNING_RATES, cfg)[operator]
    choice = values.index(argument) + 1
    before = agent.clone()
    record = mutate(agent, OPERATOR_CODES[operator], np.random.default_rng(0), cfg, choice)
    assert record["operator"] == operator and record["argument"]["chosen"] is True
    if operator == "hyperparameter":
        rate, factor = argument
        assert getattr(agent, rate) == pytest.approx(getattr(before, rate) * factor)
        other = next(r for r in agent.LEARNING_RATES if r != rate)
        assert getattr(agent, other) == getattr(before, other)
    elif argument == "add_layer":
        assert len(agent.hidden_sizes) == len(before.hidden_sizes) + 1 and record["argument"]["change"] == "add_layer"
    elif operator == "architecture":
        assert sum(agent.hidden_sizes) == sum(before.hidden_sizes) + argument and record["argument"]["nodes"] == 32
        assert all(net.hidden_sizes == agent.hidden_sizes for net in agent.networks.values())
    elif operator == "activation":
        assert all(net.activation == "tanh" for net in agent.networks.values())
    else:
        assert record["argument"]["strength"] == 2.0


def test_the_gaussian_strength_scales_the_noise():
    """The same draws at strengths 1 and 4: every perturbed weight moves 4 times as far (none clipped here)."""
    cfg = SEARLConfig().mutation
    moved = {}
    for strength in (1.0, 4.0):
        agent = next(a for name, a in fixed_agents() if name == "td3")
        before = [p.detach().clone() for p in agent.actor.parameters()]
        mutate(agent, OPERATOR_CODES["gaussian"], np.random.default_rng(5), cfg, GAUSSIAN_STRENGTHS.index(strength) + 1)
        moved[strength] = torch.cat([(p - q).reshape(-1) for p, q in zip(agent.actor.parameters(), before)])
    changed = moved[1.0] != 0
    assert changed.any() and torch.equal(changed, moved[4.0] != 0)
    ratio = moved[4.0][changed] / moved[1.0][changed]
    resets = (ratio - 1).abs() < 1e-6  # a reset entry is set to its draw whatever the strength
    torch.testing.assert_close(ratio[~resets], torch.full_like(ratio[~resets], 4.0), rtol=1e-4, atol=1e-4)


def test_a_bin_past_an_operators_arguments_wraps_around():
    cfg = SEARLConfig().mutation
    a = next(agent for name, agent in fixed_agents() if name == "td3")
    b = a.clone()
    wrapped = mutate(a, OPERATOR_CODES["activation"], np.random.default_rng(0), cfg, 4)  # 3 activations: bin 4 = 1
    first = mutate(b, OPERATOR_CODES["activation"], np.random.default_rng(0), cfg, 1)
    assert wrapped == first and wrapped["argument"]["actor"] == "relu"
    assert mutate(a, OPERATOR_CODES["noop"], np.random.default_rng(0), cfg, 5)["argument"] == {}


def test_a_bad_argument_action_is_one_clear_error():
    env = SEARLEnv(**TINY_META_EPISODE, argument_actions=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"must be \(4,\), an operator code and an argument bin per slot"):
        env.step(np.array([4, 3]))
    with pytest.raises(ValueError, match=r"invalid argument bin\(s\) \[6\]"):
        env.step(np.array([4, 6, 3, 0]))
    with pytest.raises(ValueError, match=r"invalid operator code\(s\) \[5\]"):
        env.step(np.array([5, 0, 3, 0]))
    env.close()


def test_argument_actions_through_make_vec_and_the_pettingzoo_view():
    vec = gym.make_vec("autorl_gym/SEARL-v0", num_envs=2, **TINY_META_EPISODE, argument_actions=True)
    assert vec.single_action_space == gym.spaces.MultiDiscrete([5, 6, 5, 6])
    vec.reset(seed=0)
    obs, reward, terminated, truncated, info = vec.step(np.array([[4, 2, 3, 1], [4, 0, 3, 0]]))
    assert reward.shape == (2,)
    vec.close()

    par = SEARLParallelEnv(**TINY_META_EPISODE, argument_actions=True)
    assert par.action_space("slot_0") == gym.spaces.MultiDiscrete([5, 6])
    par.reset(seed=0)
    obs, rewards, terms, truncs, infos = par.step({"slot_0": np.array([4, 2]), "slot_1": np.array([3, 1])})
    records = par.last_info["records"]
    assert len(records) == 2 and set(rewards) == {"slot_0", "slot_1"}
    with pytest.raises(ValueError, match="must be an operator code and an argument bin"):
        par.step({"slot_0": 4, "slot_1": 3})
    par.close()


def test_flatten_observation_is_unchanged_by_argument_actions():
    flat = gym.wrappers.FlattenObservation(SEARLEnv(**TINY_META_EPISODE, argument_actions=True))
    plain = gym.wrappers.FlattenObservation(SEARLEnv(**TINY_META_EPISODE))
    assert flat.observation_space == plain.observation_space
    obs, _ = flat.reset(seed=0)
    obs, *_ = flat.step(np.array([4, 1, 0, 0]))
    assert flat.observation_space.contains(obs)
    flat.close()
    plain.close()


def test_the_cli_with_argument_actions_and_an_operator_controller_is_searl_unchanged(tmp_path):
    """``--argument-actions`` with SEARL's uniform controller: every argument bin 0, the same run."""
    args = ["run", "--task", "Pendulum-v1", "--population-size", "2", "--hidden-sizes", "8", "--min-eval-steps", "50"]
    args += ["--budget", "1500", "--train-fraction", "0.05", "--min-train-steps", "10", "--torch-threads", "1"]
    args += ["--verbosity", "quiet", "--test-episodes", "0"]
    for name, extra in (("plain", []), ("paired", ["--argument-actions"])):
        result = CliRunner().invoke(main, [*args, *extra, "--out", str(tmp_path / name)], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    plain = (tmp_path / "plain" / "lineage.jsonl").read_text()
    assert plain == (tmp_path / "paired" / "lineage.jsonl").read_text() and plain
