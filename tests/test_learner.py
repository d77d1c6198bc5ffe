"""reset_learner=False: a member's target networks and Adam moments kept from one training phase to the next."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny import TINY_META_EPISODE, agents_from_specs, make_replay, max_weight_diff

from autorl_gym import SEARLEnv
from autorl_gym.algorithms import agent_from_state
from autorl_gym.algorithms.learner import after_mutation, load_learner_state
from autorl_gym.algorithms.td3 import TD3Config, make_trainer, td3_update
from autorl_gym.checkpoint import CheckpointError
from autorl_gym.config import SEARLConfig
from autorl_gym.mutation import mutate
from autorl_gym.trainers.phase import batch_to_torch, phase_draws

SPEC = [([16], "relu", "relu", 1e-3, 2e-3)]


def moments(learner) -> list[torch.Tensor]:
    return [t.clone() for opt in learner.optimizers for s in opt.state.values() for t in (s["exp_avg"], s["step"])]


def test_two_kept_phases_are_one_learner_trained_on():
    """Two phases with the learner kept equal the same updates on one learner made once (the reference loop of
    td3_update, by hand); two phases without equal two fresh learners, and leave none on the agent."""
    cfg, replay = TD3Config(), make_replay()
    (kept,) = agents_from_specs(SPEC)
    (by_hand,) = agents_from_specs(SPEC)
    (fresh,) = agents_from_specs(SPEC)
    trainer = make_trainer("sequential", cfg, keep_learner=True)
    for seed in (3, 4):
        trainer.train([kept], replay, 30, [seed])
    learner = by_hand.make_learner()
    for seed in (3, 4):
        for start, indices, noises in phase_draws(replay, seed, 30, cfg.batch_size, 2, by_hand.device):
            for k in range(len(indices)):
                batch = batch_to_torch(replay.gather(indices[k]), by_hand.device)
                td3_update(learner, batch, cfg, (start + k + 1) % cfg.policy_delay == 0, noises[k])
    assert max_weight_diff(kept, by_hand) == 0.0
    assert kept.learner is not None and all(torch.equal(a, b) for a, b in zip(moments(kept.learner), moments(learner)))
    reset = make_trainer("sequential", cfg)
    for seed in (3, 4):
        reset.train([fresh], replay, 30, [seed])
    assert fresh.learner is None and max_weight_diff(fresh, kept) > 0


def test_auto_keeps_with_the_reference_and_other_backends_are_refused():
    env = SEARLEnv(**TINY_META_EPISODE, reset_learner=False)
    assert env.unwrapped.trainer_backend == "sequential"
    with pytest.raises(ValueError, match=r"invalid trainer='stacked' with reset_learner=False: only 'sequential'"):
        SEARLEnv(**TINY_META_EPISODE, reset_learner=False, trainer="stacked")


def test_only_a_mutation_that_leaves_the_networks_keeps_the_learner():
    """noop keeps it; hyperparameter keeps it and the next phase's optimiser takes the new rate; gaussian,
    activation and architecture drop it (the next phase starts fresh)."""
    cfg, replay = SEARLConfig(), make_replay()
    trainer = make_trainer("sequential", cfg.td3, keep_learner=True)
    for code, kept in ((0, True), (4, True), (1, False), (2, False), (3, False)):
        (agent,) = agents_from_specs(SPEC)
        trainer.train([agent], replay, 10, [0])
        learner = agent.learner
        record = mutate(agent, code, np.random.default_rng(code), cfg.mutation)
        after_mutation(agent, record["operator"])  # what SEARL.mutate does after each operator
        assert (agent.learner is learner) is kept, record
        trainer.train([agent], replay, 10, [1])
        if code == 4:
            rates = [g["lr"] for opt in agent.learner.optimizers for g in opt.param_groups]
            assert rates == [agent.actor_lr, agent.critic_lr] and rates != [1e-3, 2e-3]


@pytest.mark.parametrize("task", ["Pendulum-v1", "CartPole-v1"])
def test_kept_learners_resume_exactly(tmp_path, task):
    """A checkpoint holds each member's kept learner: a resumed run equals the uninterrupted one (TD3 and DQN)."""
    settings = dict(TINY_META_EPISODE, task=task, reset_learner=False, min_eval_steps=60, budget=3000)
    actions = np.array([[0, 4], [4, 0], [0, 0]])
    straight = SEARLEnv(**settings)
    straight.reset(seed=2)
    for a in actions:
        straight.step(a)
    env = SEARLEnv(**settings)
    env.reset(seed=2)
    env.step(actions[0])
    path = env.save(tmp_path / "c.pt")
    resumed = SEARLEnv.load(path)
    assert all(m.agent.learner is not None for m in resumed.searl.population)
    for a in actions[1:]:
        resumed.step(a)
    for a, b in zip(straight.searl.population, resumed.searl.population):
        assert max_weight_diff(a.agent, b.agent) == 0.0
        assert all(torch.equal(x, y) for x, y in zip(moments(a.agent.learner), moments(b.agent.learner)))


def test_a_bad_learner_in_a_checkpoint_is_one_clear_error(tmp_path):
    """Shapes, names, counts and values of a stored learner are checked before it is loaded."""
    cfg, replay = TD3Config(), make_replay()
    (agent,) = agents_from_specs(SPEC)
    make_trainer("sequential", cfg, keep_learner=True).train([agent], replay, 10, [0])
    good = agent.state()
    agent_from_state(good)  # loads
    bad_cases = []
    first, second = good["learner"]["optimizers"]
    shape = {**good["learner"], "optimizers": [{0: {**first[0], "exp_avg": torch.zeros(3, 3)}}, second]}
    bad_cases.append((shape, "exp_avg has shape"))
    bad_cases.append(({**good["learner"], "targets": good["learner"]["targets"][:2]}, "2 target networks"))
    nan = [dict(t) for t in good["learner"]["targets"]]
    key = next(iter(nan[0]))
    nan[0][key] = torch.full_like(nan[0][key], float("nan"))
    bad_cases.append(({**good["learner"], "targets": nan}, "is not finite"))
    bad_cases.append(({**good["learner"], "optimizers": [{99: {}}, {}]}, "name parameters it does not have"))
    bad_cases.append(({"targets": []}, "exactly 'targets' and 'optimizers'"))
    for learner, match in bad_cases:
        with pytest.raises(ValueError, match=match):
            load_learner_state(agent.make_learner(), learner)
    env = SEARLEnv(**TINY_META_EPISODE, reset_learner=False)
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.int64))
    state = env.unwrapped.searl.population[0].agent.state()
    assert state["learner"] is not None
    path = env.save(tmp_path / "c.pt")
    data = torch.load(path, weights_only=True)
    member = data["searl"]["population"][0]["agent"]
    first = member["learner"]["targets"][0]
    first[next(iter(first))] = torch.zeros(1)
    torch.save(data, path)
    with pytest.raises(CheckpointError, match="target network 0"):
        SEARLEnv.load(path)


def test_a_run_keeps_learners_in_its_checkpoints_not_in_the_agent_to_take_home(tmp_path):
    """`autorl-gym run --no-reset-learner`: the checkpoints carry the learners (for an exact resume), while
    best_agent.pt is the agent alone (it acts; nothing trains on it)."""
    from click.testing import CliRunner

    from autorl_gym.app.cli import main
    from autorl_gym.app.runner import RunDirectory, load_best_agent

    out = tmp_path / "run"
    args = ["run", "--task", "Pendulum-v1", "--population-size", "2", "--min-eval-steps", "50", "--hidden-sizes",
            "8", "--min-train-steps", "10", "--train-fraction", "0.05", "--budget", "500", "--test-episodes", "1",
            "--no-reset-learner", "--verbosity", "quiet", "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    checkpoint = RunDirectory(out).checkpoint_files()[0]
    env = SEARLEnv.load(checkpoint)
    assert env.config.run.reset_learner is False and env.trainer_backend == "sequential"
    assert all(m.agent.learner is not None for m in env.searl.population)
    agent, _ = load_best_agent(out / "best_agent.pt")
    assert agent.learner is None
