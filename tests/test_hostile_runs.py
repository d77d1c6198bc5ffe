"""Hostile files and runs, round three: what a hostile user tried with real files and processes (issue 39) - an
empty action space, unbounded messages, read commands following links that ``resume`` refuses."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
from gymnasium import spaces

from autorl_gym import SEARLEnv
from autorl_gym.checkpoint import load_checkpoint, save_checkpoint

RUN_ARGS = ["--task", "Pendulum-v1", "--population-size", "2", "--budget", "1000", "--min-eval-steps", "50",
            "--hidden-sizes", "8", "--min-train-steps", "150", "--torch-threads", "1", "--verbosity", "quiet",
            "--seed", "5", "--test-episodes", "1"]  # fmt: skip
LONGEST_LINE = 600
"""No line of an error says more than this many characters, whatever the files or options hold."""


def cli(*args: str, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "autorl_gym", *map(str, args)], capture_output=True, text=True, timeout=timeout, **kwargs
    )


def refused_in_bounded_lines(
    done: subprocess.CompletedProcess, needle: str, lines: int = 1, longest: int = LONGEST_LINE
) -> None:
    assert done.returncode != 0 and needle in done.stderr and "Traceback" not in done.stderr, done.stderr[:2000]
    said = done.stderr.strip().splitlines()
    assert len(said) <= lines and all(len(line) <= longest for line in said), [len(line) for line in said]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished tiny run (three checkpoints, a best_agent.pt), copied by each test that damages it."""
    path = tmp_path_factory.mktemp("hostile") / "run"
    done = cli("run", *RUN_ARGS, "--out", path)
    assert done.returncode == 0, done.stderr
    return path


def copy_of(run: Path, tmp_path: Path, name: str = "run") -> Path:
    copy = tmp_path / name
    shutil.copytree(run, copy)
    return copy


# ------------------------------------------------------------------ an empty action space
class Empty(gym.Env):
    """A task whose action or observation space holds no value at all."""

    def __init__(self, action_space: spaces.Box, observation_space: spaces.Box) -> None:
        self.action_space, self.observation_space = action_space, observation_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


EMPTY_TASKS = {
    "EmptyAction-v0": (spaces.Box(-1, 1, (0,)), spaces.Box(-1, 1, (3,)), "action space (shape (0,))"),
    "EmptyActionMatrix-v0": (spaces.Box(-1, 1, (2, 0)), spaces.Box(-1, 1, (3,)), "action space (shape (2, 0))"),
    "EmptyObservation-v0": (spaces.Box(-1, 1, (1,)), spaces.Box(-1, 1, (0,)), "observation space (shape (0,))"),
}
for _name, (_act, _obs, _) in EMPTY_TASKS.items():
    gym.register(_name, entry_point=lambda act=_act, obs=_obs, **kw: Empty(act, obs), max_episode_steps=50)


@pytest.mark.parametrize("task", list(EMPTY_TASKS))
def test_an_empty_action_or_observation_space_is_one_clear_error_before_anything_runs(task):
    """Regression: a task with an empty action space built its agents, played its start evaluation and ended in
    ``cannot reshape array of size 0 into shape (0)`` (an empty observation space: ``float division by zero``
    while building the networks). Now the task is refused where its spaces are checked, in one line."""
    with pytest.raises(ValueError, match=re.escape(f"task '{task}' has an empty {EMPTY_TASKS[task][2]}")) as err:
        SEARLEnv(task=task, population_size=2, hidden_sizes=[8], min_eval_steps=50, budget=1000)
    assert len(str(err.value).splitlines()) == 1


def test_the_cli_refuses_an_empty_action_space_in_one_line(tmp_path):
    (tmp_path / "emptytask.py").write_text(
        "import gymnasium as gym\n"
        "from gymnasium import spaces\n\n\n"
        "class EmptyAction(gym.Env):\n"
        "    action_space = spaces.Box(-1, 1, (0,))\n"
        "    observation_space = spaces.Box(-1, 1, (3,))\n\n"
        "    def reset(self, *, seed=None, options=None):\n"
        "        super().reset(seed=seed)\n"
        "        return self.observation_space.sample(), {}\n\n"
        "    def step(self, action):\n"
        "        return self.observation_space.sample(), 0.0, False, False, {}\n\n\n"
        "gym.register('EmptyAction-v0', entry_point=EmptyAction, max_episode_steps=50)\n"
    )
    args = [a if a != "Pendulum-v1" else "emptytask:EmptyAction-v0" for a in RUN_ARGS]
    done = cli("run", *args, "--out", tmp_path / "run", env={**os.environ, "PYTHONPATH": str(tmp_path)})
    refused_in_bounded_lines(done, "has an empty action space (shape (0,))")


# ------------------------------------------------------------------ messages bounded
def test_a_5_kb_ray_address_is_shown_bounded(tmp_path):
    """Regression: Ray's own "Invalid address format" error printed a 5 KB --ray-address whole."""
    pytest.importorskip("ray")
    address = "x" * 5000
    done = cli("run", *RUN_ARGS, "--executor", "ray", "--ray-address", address, "--out", tmp_path / "run", timeout=120)
    refused_in_bounded_lines(done, "cannot connect to the Ray cluster at ray_address='xxx")
    assert address not in done.stderr


def test_a_100_kb_member_id_is_refused_in_bounded_lines(finished_run, tmp_path):
    """Regression: a 100 KB member id in best_agent.pt or in a checkpoint's population was printed whole by
    ``evaluate`` and ``show`` (rc 0), and ``resume`` carried it on into its lineage. An id is a count drawn from
    the run's next_id: anything else is a damaged file, refused (each checkpoint skipped with a bounded line)."""
    run = copy_of(finished_run, tmp_path)
    huge = "7" * 100_000
    data = load_checkpoint(run / "best_agent.pt")
    save_checkpoint(run / "best_agent.pt", {**data, "member_id": huge})
    refused_in_bounded_lines(cli("evaluate", run, "--episodes", "1"), "member_id '777")
    checkpoints = sorted((run / "checkpoints").glob("gen_*.pt"))
    for path in checkpoints:
        data = load_checkpoint(path)
        data["searl"]["population"][0]["id"] = huge
        save_checkpoint(path, data)
    n = len(checkpoints)  # one line per checkpoint skipped; the last names each one's fault (bounded) again
    for command in (("evaluate", run, "--agent", "elite", "--episodes", "1"), ("show", run)):
        refused_in_bounded_lines(cli(*command), "member id '777", n + 1, n * LONGEST_LINE)
    refused_in_bounded_lines(cli("resume", run, "--budget", "1400"), "no usable checkpoint", n + 1, n * LONGEST_LINE)


# ------------------------------------------------------------------ read commands refuse the links resume refuses
def test_the_read_commands_refuse_the_links_resume_refuses(finished_run, tmp_path):
    """Regression: ``evaluate --agent elite`` read its elite through a checkpoint linked to another run's file, and
    ``evaluate`` a linked best_agent.pt, where ``resume`` refuses both. Now ``evaluate``, ``show``, ``plot`` and
    ``compare`` refuse every link ``resume`` refuses (RunDirectory.check_links), also in a run directory reached
    through a link of the user's."""
    run = copy_of(finished_run, tmp_path)
    other = copy_of(finished_run, tmp_path, "other")
    planted = run / "checkpoints" / "gen_000009.pt"  # newer than the run's own: it would be the one read
    planted.symlink_to(other / "checkpoints" / "gen_000002.pt")
    refused_in_bounded_lines(cli("resume", run, "--budget", "1400"), "gen_000009.pt' is a symbolic link")
    commands = [("evaluate", run, "--agent", "elite", "--episodes", "1"), ("show", run), ("plot", run),
                ("compare", run, "--out", tmp_path / "c.png")]  # fmt: skip
    for command in commands:
        refused_in_bounded_lines(cli(*command), "gen_000009.pt' is a symbolic link")
    assert not (run / "plots").exists() and not (tmp_path / "c.png").exists()
    planted.unlink()
    (run / "best_agent.pt").unlink()
    (run / "best_agent.pt").symlink_to(other / "best_agent.pt")
    refused_in_bounded_lines(cli("evaluate", run, "--episodes", "1"), "best_agent.pt' is a symbolic link")
    (run / "best_agent.pt").unlink()
    shutil.copy(other / "best_agent.pt", run / "best_agent.pt")
    (tmp_path / "users_link").symlink_to(run, target_is_directory=True)  # the user's own link to the run: followed
    assert cli("evaluate", tmp_path / "users_link", "--episodes", "1").returncode == 0
    (run / "config.yaml").rename(run / "config.real")
    (run / "config.yaml").symlink_to(run / "config.real")  # but not the links inside it
    for command in (("evaluate", tmp_path / "users_link", "--episodes", "1"), ("show", tmp_path / "users_link")):
        refused_in_bounded_lines(cli(*command), "config.yaml' is a symbolic link")
