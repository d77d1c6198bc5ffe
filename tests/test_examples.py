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


TINY_RUNS = {
    "step_by_hand.py": [],  # three generations of a small population as it is
    "custom_policy.py": ["--budget", "1000"],
    "train_controller.py": ["--tasks", "Pendulum-v1", "--episodes", "2", "--budget", "1000", "--out", "controller"],
    "compare_controllers.py": ["--tasks", "Pendulum-v1", "--seeds", "2", "--budget", "1000", "--controllers",
                               "uniform", "noop", "learned", "--learned", "controller", "--train-episodes", "1",
                               "--plot", "compare.png"],
    "custom_algorithm.py": ["--tiny"],
}  # fmt: skip
"""Each example's command line at tiny settings (``run_searl.py`` has its own test above), with the user's flags."""


def test_every_example_runs_in_the_tests():
    assert {p.name for p in EXAMPLES.glob("*.py")} == {*TINY_RUNS, "run_searl.py"}


def run_example(name: str, cwd: Path) -> str:
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *TINY_RUNS[name]], capture_output=True, text=True, timeout=300, cwd=cwd
    )
    assert result.returncode == 0, f"{name} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result.stdout


def test_step_by_hand_steps_three_generations(tmp_path):
    out = run_example("step_by_hand.py", tmp_path)
    assert "observation keys:" in out and out.count("next population copies slots") == 3


def test_custom_policy_runs_its_controller_and_uniform_searl(tmp_path):
    lines = run_example("custom_policy.py", tmp_path).splitlines()
    assert [line.split()[0] for line in lines] == ["custom", "uniform"]
    assert all("Pendulum-v1: best fitness" in line for line in lines)


def test_train_controller_saves_a_controller_that_loads(tmp_path):
    from agents import LearnedMutationPolicy, trained_tasks

    out = run_example("train_controller.py", tmp_path)
    assert out.count("episode ") == 2 and "saved the controller to controller/" in out
    policy = LearnedMutationPolicy.load(tmp_path / "controller")
    assert policy.trained_episodes == 2 and trained_tasks(tmp_path / "controller") == ["Pendulum-v1"]


def test_compare_controllers_trains_the_missing_controller_then_compares(tmp_path):
    out = run_example("compare_controllers.py", tmp_path)
    assert "no controller in controller: training one for 1 meta-episodes" in out
    table = out.split("final best fitness, mean +- std over 2 seeds, 1,000 interactions per run")[1].splitlines()
    assert [row.split()[0] for row in table[2:5]] == ["uniform", "noop", "learned"]
    assert (tmp_path / "compare.png").is_file() and (tmp_path / "controller" / "policy.pt").is_file()


def test_custom_algorithm_trains_its_registered_algorithm(tmp_path):
    run_example("custom_algorithm.py", tmp_path)
