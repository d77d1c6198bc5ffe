"""The algorithm contract: one suite run over every registered algorithm (as Optuna's sampler contract suite runs
over every sampler), through the registry and the protocol only. A new algorithm passes it or is not done.

For each: its agents act in the task's action space; a clone is independent; ``state`` round-trips exactly; every
mutation operator applies and keeps the agent acting; each trainer backend equals the reference; a run resumes
exactly from its checkpoint; a saved run's agent loads and predicts (``load_agent``)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny import tiny

import autorl_gym
from autorl_gym import SEARLEnv
from autorl_gym.algorithms import agent_from_state, get_algorithm
from autorl_gym.app.runner import run_experiment
from autorl_gym.config import SEARLConfig
from autorl_gym.mutation import OPERATORS, mutate
from autorl_gym.registry import registered
from autorl_gym.searl import SEARL
from autorl_gym.trainers.phase import TrainStats

TASKS = ("Pendulum-v1", "CartPole-v1")
"""A cheap task of each action space; an algorithm runs on the first it handles."""


def task_of(name: str) -> str:
    algorithm = get_algorithm(name)
    for task in TASKS:
        env = gym.make(task)
        handles = algorithm.handles(env.action_space)
        env.close()
        if handles:
            return task
    pytest.skip(f"{name} handles none of {TASKS}")


def settings(name: str, **overrides) -> dict:
    """A tiny run of ``name``: 2 members of one 8-unit layer, short evaluations, a few gradient steps with small
    batches."""
    section = get_algorithm(name).settings
    fields = [f.name for f in dataclasses.fields(section)] if section is not None else []
    small_batch = {f: 16 for f in fields if f.endswith("batch_size")}  # its own batch size, made small
    base = tiny(task=task_of(name), algorithm=name, population_size=2, budget=1000, min_train_steps=10)
    return {**base, **small_batch, **overrides}


@pytest.fixture(params=registered())
def algorithm(request) -> str:
    return request.param


@pytest.fixture
def started(algorithm):
    """A SEARL run of ``algorithm`` after its start evaluation (agents built, a replay to train from)."""
    searl = SEARL(SEARLConfig.from_kwargs(**settings(algorithm)), seed=0)
    searl.start()
    yield searl
    searl.close()


def observations(searl: SEARL, n: int = 4) -> np.ndarray:
    return searl.replay.observations(np.arange(n))


def weights(agent) -> dict[str, torch.Tensor]:
    return {
        f"{net}.{k}": v.detach().clone()
        for net, module in agent.networks.items()
        for k, v in module.state_dict().items()
    }


def test_the_algorithm_names_itself_and_its_networks(algorithm, started):
    cls = get_algorithm(algorithm)
    assert cls.name == algorithm == cls.agent_class.KIND
    assert tuple(cls.learning_rates) == tuple(cls.agent_class.LEARNING_RATES)
    agent = started.population[0].agent
    declared = started.algorithm.networks()
    assert frozenset(agent.networks) == frozenset(declared) and frozenset(declared) in cls.agent_networks
    for name, (inputs, outputs) in declared.items():
        net = agent.networks[name]
        assert net.out_dim == outputs and (inputs is None or net.in_dim == inputs)
    widths, _, batch = started.algorithm.network_widths([8])
    assert len(widths) == len(declared) and batch == started.algorithm.batch_size


def test_agents_act_in_the_tasks_action_space(started):
    env = started.envs[0]
    obs = observations(started)
    for member in started.population:
        for noise in (None, started.algorithm.exploration):
            actions = member.agent.act(obs, noise, np.random.default_rng(0))
            assert len(actions) == len(obs)
            assert all(env.action_space.contains(np.asarray(a, dtype=env.action_space.dtype)) for a in actions)


def test_a_clone_is_independent(started):
    agent = started.population[0].agent
    clone = agent.clone()
    before = weights(agent)
    for net in clone.networks.values():
        with torch.no_grad():
            for p in net.parameters():
                p.add_(1.0)
    assert all(torch.equal(before[k], v) for k, v in weights(agent).items())
    assert any(not torch.equal(before[k], v) for k, v in weights(clone).items())


def test_state_round_trips_exactly(started):
    agent = started.population[1].agent
    again = agent_from_state(agent.state())
    assert type(again) is type(agent) and again.state()["kind"] == agent.KIND
    assert weights(again).keys() == weights(agent).keys()
    assert all(torch.equal(weights(again)[k], v) for k, v in weights(agent).items())
    for rate in agent.LEARNING_RATES:
        assert getattr(again, rate) == getattr(agent, rate)
    obs = observations(started)
    np.testing.assert_array_equal(
        again.act(obs, None, np.random.default_rng(1)), agent.act(obs, None, np.random.default_rng(1))
    )


@pytest.mark.parametrize("operator", OPERATORS)
def test_every_operator_applies_and_the_agent_still_acts(started, operator):
    cfg = started.algorithm.mutation_cfg
    rng = np.random.default_rng(3)
    for member in started.population:
        record = mutate(member.agent, OPERATORS.index(operator), rng, cfg)
        assert record["operator"] == operator
        assert member.agent.parameters_finite()
        assert len(member.agent.act(observations(started), None, rng)) == 4
    if operator == "hyperparameter":
        rates = [getattr(m.agent, r) for m in started.population for r in m.agent.LEARNING_RATES]
        assert all(cfg.lr_min <= r <= cfg.lr_max for r in rates)


def test_each_backend_equals_the_reference(algorithm):
    cls = get_algorithm(algorithm)
    results = {}
    for backend in cls.backends:
        searl = SEARL(SEARLConfig.from_kwargs(**settings(algorithm, trainer=backend)), seed=0)
        searl.start()
        stats = searl.train(12)
        results[backend] = ([weights(m.agent) for m in searl.population], stats)
        searl.close()
    reference, reference_stats = results["sequential"]
    for backend, (trained, stats) in results.items():
        for got, want in zip(trained, reference):
            for key, tensor in want.items():
                torch.testing.assert_close(got[key], tensor, atol=5e-5, rtol=1e-4, msg=f"{backend} {key}")
        for got, want in zip(stats, reference_stats):
            assert isinstance(got, TrainStats) and got.steps == want.steps
            assert got.value_loss == pytest.approx(want.value_loss, rel=1e-3, abs=1e-5)


def test_a_run_resumes_exactly(algorithm, tmp_path):
    actions = np.random.default_rng(0).integers(0, len(OPERATORS), size=(3, 2))
    straight = SEARLEnv(**settings(algorithm, budget=2500))
    straight.reset(seed=1)
    straight.step(actions[0])
    path = straight.save(tmp_path / "ck.pt")
    for a in actions[1:]:
        obs, *_ = straight.step(a)
    resumed = SEARLEnv.load(path)
    for a in actions[1:]:
        again, *_ = resumed.step(a)
    for key in obs:
        np.testing.assert_array_equal(obs[key], again[key], err_msg=key)
    for m, n in zip(straight.searl.population, resumed.searl.population):
        assert all(torch.equal(v, weights(n.agent)[k]) for k, v in weights(m.agent).items())
        assert settings_of(m.agent) == settings_of(n.agent)  # learning rates, SAC's log_alpha...
    straight.close()
    resumed.close()


def settings_of(agent) -> dict:
    """An agent's saved state but its tensors: architecture, learning rates, an algorithm's own values."""
    return {k: v for k, v in agent.state().items() if k not in ("weights", "learner")}


def test_a_saved_runs_agent_loads_and_predicts(algorithm, tmp_path):
    cfg = SEARLConfig.from_kwargs(**settings(algorithm), out=str(tmp_path / "run"), test_episodes=1, verbosity="quiet")
    run_experiment(cfg)
    trained = autorl_gym.load_agent(tmp_path / "run")
    assert trained.agent.KIND == algorithm
    env = gym.make(cfg.run.task)
    obs, _ = env.reset(seed=0)
    action, _ = trained.predict(obs, deterministic=True)
    assert env.action_space.contains(np.asarray(action, dtype=env.action_space.dtype).reshape(env.action_space.shape))
    env.close()
