"""DDPG (``algorithm="ddpg"``): TD3 with the policy updated every step, no target smoothing and one critic, as
Stable-Baselines3 writes it. Its update is checked against DDPG's by hand; it trains through every method and the
CLI. The contract suite (``test_algorithm_contract.py``) covers the rest."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from tiny import tiny

import autorl_gym
from autorl_gym.algorithms import get_algorithm
from autorl_gym.algorithms.ddpg import DDPGAgent
from autorl_gym.algorithms.td3 import TD3Learner, td3_update
from autorl_gym.app.cli import main
from autorl_gym.app.runner import run_experiment
from autorl_gym.config import SEARLConfig
from autorl_gym.tasks import TaskSpec

TINY_DDPG = tiny(algorithm="ddpg", population_size=2, budget=1500, min_train_steps=10, ddpg_batch_size=16)


def test_ddpg_is_one_folder_and_one_registry_entry():
    ddpg = get_algorithm("ddpg")
    assert ddpg.name == "ddpg" and ddpg.n_critics == 1 and not ddpg.auto and ddpg.backends == ("sequential",)
    assert ddpg.agent_networks == (frozenset({"actor", "critic_1"}),)


def test_one_update_is_ddpgs():
    """The critic regresses on ``r + gamma (1 - done) Q'(s', mu'(s'))`` with no smoothing noise, the actor ascends
    ``Q(s, mu(s))`` after every critic step, and the targets move by ``tau``."""
    g = torch.Generator().manual_seed(0)
    low, high = np.array([-2.0], dtype=np.float32), np.array([2.0], dtype=np.float32)
    agent = DDPGAgent(3, low, high, [8], generator=g, actor_lr=1e-3, critic_lr=1e-3)
    cfg = SEARLConfig.from_kwargs(**TINY_DDPG)
    env = gym.make("Pendulum-v1")
    update = get_algorithm("ddpg")(cfg, TaskSpec.from_env("Pendulum-v1", env)).update_settings
    env.close()
    assert update.policy_delay == 1 and update.policy_noise == 0 and update.noise_clip == 0
    batch = {
        "obs": torch.randn(16, 3, generator=g),
        "actions": torch.rand(16, 1, generator=g) * 4 - 2,
        "rewards": torch.randn(16, generator=g),
        "next_obs": torch.randn(16, 3, generator=g),
        "terminated": (torch.rand(16, generator=g) < 0.2).float(),
    }
    by_hand = copy.deepcopy(agent)
    learner = TD3Learner(agent)
    critic_loss, actor_loss = td3_update(learner, batch, update, True, torch.randn(16, 1, generator=g))
    assert actor_loss is not None  # the policy is updated at every step

    with torch.no_grad():
        next_a = by_hand.actor(batch["next_obs"]) * by_hand.action_scale + by_hand.action_bias
        next_q = by_hand.critic_1(torch.cat([batch["next_obs"], next_a], -1)).squeeze(-1)
        target = batch["rewards"] + update.gamma * (1 - batch["terminated"]) * next_q
    q = by_hand.critic_1(torch.cat([batch["obs"], batch["actions"]], -1)).squeeze(-1)
    want = torch.nn.functional.mse_loss(q, target)
    assert float(critic_loss) == pytest.approx(float(want.detach()), rel=1e-6)
    assert len(learner.targets) == 2 and len(agent.critics) == 1


@pytest.mark.parametrize(
    "method, settings",
    [
        ("searl", {}),
        ("single", {}),
        ("pbt", {"min_eval_steps": 100}),
        ("random-search", {"trials": 2}),
        ("tpe", {"trials": 2}),
    ],
)
def test_every_method_trains_ddpg_and_keeps_an_agent_that_predicts(tmp_path, method, settings):
    pytest.importorskip("optuna") if method == "tpe" else None
    base = {k: v for k, v in TINY_DDPG.items() if k != "population_size" or method in ("searl", "pbt")}
    cfg = SEARLConfig.from_kwargs(
        **{**base, "method": method, **settings}, out=str(tmp_path / "run"), test_episodes=1, verbosity="quiet"
    )
    run_experiment(cfg)
    trained = autorl_gym.load_agent(tmp_path / "run")
    assert trained.agent.KIND == "ddpg" and len(trained.agent.critics) == 1
    action, _ = trained.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.shape == (1,) and -2 <= action[0] <= 2


def test_the_cli_trains_ddpg(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--task", "Pendulum-v1", "--algorithm", "ddpg", "--population-size", "2", "--hidden-sizes", "8"]
    args += ["--min-eval-steps", "50", "--budget", "1200", "--train-fraction", "0.05", "--min-train-steps", "10"]
    args += ["--ddpg-batch-size", "16", "--torch-threads", "1", "--verbosity", "quiet", "--out", str(out)]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert autorl_gym.load_agent(out).agent.KIND == "ddpg"
    assert "ddpg" in CliRunner().invoke(main, ["run", "--help-all"]).output.lower()


def test_a_ddpg_trainer_other_than_the_reference_is_refused():
    with pytest.raises(ValueError, match="DDPG trains with 'sequential'"):
        autorl_gym.SEARLEnv(**TINY_DDPG, trainer="fused").reset(seed=0)
