"""SEARL with DQN populations on a discrete task (CartPole-v1): the same meta-environment, runs and resume."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from gymnasium.utils.env_checker import check_env
from tiny import TINY_DQN, max_weight_diff

from agents import ARGUMENT_CONTROLLERS, CONTROLLERS, LearnedMutationPolicy, make_controller
from autorl_gym import SEARLEnv
from autorl_gym.algorithms.dqn import CLIPPED_SUPPORT, c51_support
from autorl_gym.app.cli import main
from autorl_gym.app.runner import RunDirectory, load_best_agent
from autorl_gym.config import SEARLConfig
from autorl_gym.mutation import mutate_activation, mutate_architecture, mutate_gaussian
from autorl_gym.searl import SEARL


def weights(env: SEARLEnv) -> list[torch.Tensor]:
    return [
        p.detach().clone() for m in env.searl.population for net in m.agent.networks.values() for p in net.parameters()
    ]


def test_a_discrete_task_gets_dqn_members_and_the_same_meta_env():
    env = SEARLEnv(**TINY_DQN)
    assert env.config.run.algorithm == "dqn" and env.trainer_backend == "sequential"  # both "auto"s, resolved
    obs, info = env.reset(seed=0)
    assert env.searl.algorithm.reward_clip == 0.0  # reward_clip=None: off on a task that is not Atari
    assert set(obs) == set(env.observation_space.spaces) and env.observation_space.contains(obs)
    assert env.action_space == SEARLEnv(task="Pendulum-v1", population_size=3).action_space  # the same five codes
    agent = env.searl.population[0].agent
    assert type(agent).__name__ == "DQNAgent" and list(agent.networks) == ["value", "advantage"]
    assert env.searl.replay.discrete and env.searl.replay.actions.dtype == np.int64
    actions = env.searl.replay.actions[: len(env.searl.replay)]
    assert set(np.unique(actions).tolist()) <= {0, 1}
    while True:
        obs, _, terminated, _, info = env.step(np.arange(3) % 5)
        assert env.observation_space.contains(obs)
        if terminated:
            break
    assert info["generation"] >= 2 and all(np.isfinite(r["fitness"]) for r in info["records"])


def test_check_env_passes_on_a_dqn_searl():
    check_env(SEARLEnv(**TINY_DQN), skip_render_check=True)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_shipped_controller_runs_on_a_dqn_population(name, tmp_path):
    env = SEARLEnv(**{**TINY_DQN, "budget": 900, "argument_actions": name in ARGUMENT_CONTROLLERS})  # pb2 needs it
    learned = None
    if name == "learned":  # a controller of this env's spaces, saved (untrained: acting is what is tested)
        LearnedMutationPolicy(env.observation_space, env.action_space, hidden_sizes=(8,), seed=0).save(tmp_path / "c")
        learned = str(tmp_path / "c")
    if name == "ppo":  # the packaged PPO policy acts on 4-member TD3 populations only: one line says so
        with pytest.raises(ValueError, match="the packaged ppo controller does not fit this meta-env"):
            make_controller(name, env, seed=0)
        return
    policy = make_controller(name, env, seed=0, learned=learned)
    obs, info = env.reset(seed=1)
    for _ in range(2):
        action = policy(obs, info)
        assert env.action_space.contains(np.asarray(action))
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            break


def test_every_operator_acts_on_a_dqn_member():
    searl = SEARL(SEARLConfig.from_kwargs(**TINY_DQN), seed=0)
    searl.start()
    before = [m.agent.clone() for m in searl.population]
    records = searl.mutate([1, 2, 3])  # gaussian, activation, architecture
    assert records[0]["operator"] == "gaussian" and max_weight_diff(searl.population[0].agent, before[0]) > 0
    assert records[1]["operator"] == "activation"
    assert all(net.activation != "relu" for net in searl.population[1].agent.networks.values())
    grown = searl.population[2].agent
    assert records[2]["operator"] == "architecture" and grown.hidden_sizes != before[2].hidden_sizes
    assert len({tuple(net.hidden_sizes) for net in grown.networks.values()}) == 1  # value and advantage alike
    lr = searl.population[0].agent.lr
    record = searl.mutate([4, 0, 0])[0]
    assert record["argument"]["name"] == "lr"
    assert searl.population[0].agent.lr == pytest.approx(lr * record["argument"]["factor"])
    searl.train(25)  # every mutated member still trains
    assert all(m.agent.parameters_finite() for m in searl.population)


def test_dqn_run_resumes_exactly(tmp_path):
    actions = np.random.default_rng(0).integers(0, 5, size=(3, 3))
    settings = {**TINY_DQN, "budget": 50_000}
    straight = SEARLEnv(**settings)
    straight.reset(seed=4)
    for a in actions:
        straight.step(a)
    env = SEARLEnv(**settings)
    env.reset(seed=4)
    env.step(actions[0])
    resumed = SEARLEnv.load(env.save(tmp_path / "c.pt"))
    assert resumed.searl.replay.actions.dtype == np.int64
    for a in actions[1:]:
        resumed.step(a)
    for a, b in zip(weights(straight), weights(resumed)):
        assert torch.equal(a, b)
    replay_a, replay_b = straight.searl.replay, resumed.searl.replay
    for name in replay_a.fields:
        np.testing.assert_array_equal(
            getattr(replay_a, name)[: len(replay_a)], getattr(replay_b, name)[: len(replay_b)]
        )


def test_a_td3_checkpoint_does_not_load_into_a_dqn_run(tmp_path):
    env = SEARLEnv(task="Pendulum-v1", population_size=3, hidden_sizes=[8], min_eval_steps=50, budget=5000)
    env.reset(seed=0)
    state = env.searl.state()
    dqn = SEARL(SEARLConfig.from_kwargs(**TINY_DQN), seed=0)
    with pytest.raises(ValueError, match="a TD3 agent, the run's algorithm is 'dqn'"):
        dqn.load_state(state)


@pytest.mark.parametrize(
    "settings, needle",
    [
        (dict(algorithm="td3"), "invalid algorithm='td3' for task 'CartPole-v1': TD3 needs a continuous"),
        (dict(trainer="fused"), "invalid trainer='fused' for algorithm='dqn'"),
        (dict(noisy=False), "invalid epsilon=0.0: must be > 0 when noisy=false"),
        (dict(atoms=1), "invalid atoms=1"),
        (dict(v_min=5.0, v_max=-5.0), "invalid v_min=5.0"),
        (dict(n_step=0), "invalid n_step=0"),
    ],
)
def test_bad_dqn_settings_get_one_clear_error(settings, needle):
    with pytest.raises(ValueError) as info:
        SEARLEnv(**{**TINY_DQN, **settings})
    assert needle in str(info.value)


@pytest.mark.parametrize(
    "flags",
    [dict(), dict(dueling=False, distributional=False, noisy=False, epsilon=0.1, n_step=1, double_q=False)],
    ids=["rainbow", "plain-dqn"],
)
def test_cli_run_of_searl_dqn_on_cartpole_then_evaluate_and_show(tmp_path, flags):
    args = ["run", "--task", "CartPole-v1", "--population-size", "3", "--hidden-sizes", "16", "--min-eval-steps", "50",
            "--budget", "1500", "--train-fraction", "0.1", "--min-train-steps", "20", "--dqn-batch-size", "32",
            "--atoms", "11", "--test-episodes", "2", "--torch-threads", "1", "--verbosity", "quiet",
            "--out", str(tmp_path / "run")]  # fmt: skip
    for key, value in flags.items():
        flag = "--" + key.replace("_", "-")
        args += [flag if value is True else f"--no-{flag[2:]}"] if isinstance(value, bool) else [flag, str(value)]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    run_dir = RunDirectory(tmp_path / "run")
    cfg = SEARLConfig.from_yaml(str(run_dir.config))
    assert cfg.run.algorithm == "dqn" and cfg.run.trainer == "sequential"
    agent, meta = load_best_agent(run_dir.best_agent)
    assert type(agent).__name__ == "DQNAgent" and meta["task"] == "CartPole-v1"
    result = CliRunner().invoke(main, ["evaluate", str(tmp_path / "run"), "--episodes", "2"], catch_exceptions=False)
    assert result.exit_code == 0 and "CartPole-v1" in result.output
    result = CliRunner().invoke(main, ["show", str(tmp_path / "run")], catch_exceptions=False)
    assert result.exit_code == 0 and "hidden sizes" in result.output
    run = str(tmp_path / "run")
    result = CliRunner().invoke(main, ["show", run, run, "--json"], catch_exceptions=False)  # across runs
    rows = json.loads(result.output)
    assert result.exit_code == 0 and all(r["activation"] in ("relu", "elu", "tanh") for r in rows)  # not None
    result = CliRunner().invoke(main, ["resume", str(tmp_path / "run"), "--budget", "2200", "--verbosity", "quiet"])
    assert result.exit_code == 0, result.output


def test_dqn_mutations_follow_the_paper_and_the_original_code():
    """DQN's operators where they differ from TD3's: nodes from the paper's {8, 16, 32} (appendix I); one new
    activation for the whole Q-function (the original code's); the gaussian operator's matrices drawn from every
    stream (the original perturbs every matrix of the network), means only."""
    env = SEARLEnv(task="CartPole-v1", population_size=2, hidden_sizes=[16], min_eval_steps=20, budget=400)
    env.reset(seed=0)
    searl = env.unwrapped.searl
    agent = searl.population[0].agent
    rng = np.random.default_rng(0)
    nodes = set()
    for _ in range(40):
        record = mutate_architecture(agent.clone(), rng, searl.mutation_cfg)["argument"]
        if record["change"] == "add_nodes":
            nodes.add(record["nodes"])
    assert nodes == {8, 16, 32}
    for seed in range(5):
        record = mutate_activation(agent.clone(), np.random.default_rng(seed), searl.mutation_cfg)["argument"]
        assert len(set(record.values())) == 1 and set(record) == {"value", "advantage"}
    sigmas = {name: [p.detach().clone() for n, p in net.named_parameters() if "sigma" in n]
              for name, net in agent.networks.items()}  # fmt: skip
    touched = set()
    for seed in range(30):
        copy = agent.clone()
        mutate_gaussian(copy, np.random.default_rng(seed), searl.mutation_cfg)
        for name, net in copy.networks.items():
            if any(not torch.equal(a, b) for a, b in zip(net.parameters(), agent.networks[name].parameters())):
                touched.add(name)
            assert all(torch.equal(a, b) for a, b in
                       zip([p for n, p in net.named_parameters() if "sigma" in n], sigmas[name]))  # fmt: skip
    assert touched == {"value", "advantage"}


# ------------------------------------------------------------------ the C51 support
def test_c51_support_bounds_every_return_of_the_task():
    """Per-step rewards in [lo, hi] and episodes of at most H steps: every discounted return (and so every n-step
    target) lies in [min(lo, 0), max(hi, 0)] x sum_{k<H} gamma^k; no information (no reward but 0, or gamma 1
    without a limit) falls back to Rainbow's [-10, 10]."""
    (low, high), line = c51_support(1.0, 1.0, 0.99, 500)
    assert low == 0.0 and high == pytest.approx((1 - 0.99**500) / 0.01) and "[0, 99.34]" in line
    assert sum(0.99**k for k in range(500)) <= high + 1e-9  # CartPole's best return fits
    assert c51_support(-1.0, 0.5, 0.9, None)[0] == pytest.approx((-10.0, 5.0))  # no time limit: 1 / (1 - gamma)
    assert c51_support(0.0, 0.0, 0.99, 200)[0] == CLIPPED_SUPPORT
    assert c51_support(1.0, 1.0, 1.0, None)[0] == CLIPPED_SUPPORT


def test_cartpole_gets_a_support_its_returns_fit_and_explicit_ones_are_kept(caplog):
    """Regression: with the fixed [-10, 10] on CartPole (reward 1 per step) the 3-step target of any state more
    than ~11 steps from failure was clamped at v_max for every action. Now the start evaluation's rewards choose
    [0, 99.3] for every member, before anything trains; explicit bounds, and clipped rewards, are kept."""
    env = SEARLEnv(**TINY_DQN)
    with caplog.at_level("INFO", logger="autorl_gym.algorithms.dqn"):
        env.reset(seed=0)
    assert "C51 support [0, 99.34]" in caplog.text
    for member in env.searl.population:
        agent = member.agent
        assert (agent.v_min, agent.v_max) == pytest.approx((0.0, 99.343), abs=1e-3)
        assert agent.support[0] == 0.0 and agent.support[-1] == pytest.approx(99.343, abs=1e-3)
    env.step(np.zeros(TINY_DQN["population_size"], dtype=np.int64))  # trains on it; the clone keeps it
    assert env.searl.population[0].agent.v_max == pytest.approx(99.343, abs=1e-3)
    explicit = SEARLEnv(**TINY_DQN, v_min=-5.0, v_max=5.0)
    explicit.reset(seed=0)
    assert {(m.agent.v_min, m.agent.v_max) for m in explicit.searl.population} == {(-5.0, 5.0)}
    clipped = SEARLEnv(**TINY_DQN, reward_clip=2.0)
    clipped.reset(seed=0)
    assert {(m.agent.v_min, m.agent.v_max) for m in clipped.searl.population} == {(-20.0, 20.0)}
    with pytest.raises(ValueError, match="invalid v_min=-5.0: must be set together with v_max"):
        SEARLEnv(**TINY_DQN, v_min=-5.0)


def test_rewards_past_the_chosen_support_are_warned_about_once(caplog):
    env = SEARLEnv(**TINY_DQN)
    env.reset(seed=0)
    searl = env.searl
    searl.algorithm.c51_range = (0.0, 10.0)  # as if the start evaluation had seen rewards of at most ~0.1
    with caplog.at_level("WARNING", logger="autorl_gym.algorithms.dqn"):
        env.step(np.zeros(TINY_DQN["population_size"], dtype=np.int64))
        env.step(np.zeros(TINY_DQN["population_size"], dtype=np.int64))
    assert caplog.text.count("reach past the C51 support [0, 10]") == 1


def test_optional_float_options_parse_as_numbers():
    """Regression: --v-min, --v-max and --reward-clip (float or none) reached the config as strings."""
    result = CliRunner().invoke(main, ["config", "--task", "CartPole-v1", "--v-min", "-10", "--v-max", "10.5",
                                       "--reward-clip", "none"])  # fmt: skip
    assert result.exit_code == 0, result.output
    cfg = SEARLConfig.from_yaml(result.output)
    assert (cfg.dqn.v_min, cfg.dqn.v_max, cfg.dqn.reward_clip) == (-10.0, 10.5, None)
    bad = CliRunner().invoke(main, ["config", "--v-min", "ten"])
    assert bad.exit_code != 0 and "'ten' is not a number or 'none'" in bad.output


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda a: a.update(atoms=10**8), "atoms 100000000: must be an integer in 2..10,000"),
        (lambda a: a.update(n_actions=60_000, atoms=5_000), "do not match the networks' outputs"),
        (lambda a: a.update(hidden_sizes=[65_536] * 3), "are not the networks' own"),
        (lambda a: a.update(obs_dim=10**5), "obs_dim 100000"),
        (lambda a: [net.update(max_units=10**9) for net in a["arch"].values()], "max_units 1000000000"),
        (lambda a: a.update(actor_lr=a.pop("lr")), "no 'lr' (its one learning rate, once saved as 'actor_lr')"),
    ],
    ids=["atoms", "actions", "hidden", "obs", "own-caps", "old-lr-name"],
)
def test_a_dqn_checkpoint_is_checked_against_the_code_limits_before_building(tmp_path, damage, needle):
    """Regression: DQN's top-level sizes (atoms, actions, input width, hidden sizes) and the caps a file names for
    itself were unchecked (4.1 GB loaded, then a shape error after 22 s). Now one CheckpointError, at once."""
    from autorl_gym.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

    env = SEARLEnv(**TINY_DQN)
    env.reset(seed=0)
    data = load_checkpoint(env.save(tmp_path / "good.pt"))
    damage(data["searl"]["population"][1]["agent"])
    save_checkpoint(tmp_path / "bad.pt", {k: v for k, v in data.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match=re.escape(needle)):
        SEARLEnv.load(tmp_path / "bad.pt")
