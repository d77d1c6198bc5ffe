"""The examples a new user runs first still run (tiny settings)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import autorl_gym
from autorl_gym.config import ExperimentConfig

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_run_searl_keeps_the_best_validated_agent_where_load_agent_finds_it(tmp_path):
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "run_searl.py"), "--budget", "1200", "--population-size", "2",
         "--hidden-sizes", "8", "--min-eval-steps", "50"],
        capture_output=True, text=True, timeout=300, check=True, cwd=tmp_path,
    )  # fmt: skip
    lines = result.stdout.splitlines()
    tests = [float(line.split("elite test")[1].split()[0]) for line in lines if "elite test" in line]
    assert len(tests) >= 2  # the start and at least one generation, each validated
    best = [line for line in lines if line.startswith("best validated agent")]
    assert len(best) == 1 and f"{max(tests):.1f}" in best[0]  # the best of the validations, not the last elite
    assert f"over {ExperimentConfig.test_episodes} episodes" in best[0]  # as many as autorl-gym run tests
    assert 'autorl_gym.load_agent("runs/quickstart")' in result.stdout
    assert "autorl-gym evaluate runs/quickstart" in result.stdout
    agent = autorl_gym.load_agent(tmp_path / "runs" / "quickstart")  # the default --out
    assert agent.task == "Pendulum-v1" and agent.info["test_return"] == pytest.approx(max(tests), abs=0.051)
    assert agent.info["test_episodes"] == ExperimentConfig.test_episodes
    env = gym.make(agent.task)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs, deterministic=True)
    assert env.action_space.contains(action) and np.array_equal(action, agent.predict(obs, deterministic=True)[0])
    env.close()
