"""A newcomer's first hour: the default run directory, the grouped help, --version, one-line errors for missing
extras, what Ctrl-C and a finished run say, the progress bar, the logs (TensorBoard, W&B offline), the video."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from tiny import TINY_DQN

import autorl_gym
from autorl_gym.app import runner
from autorl_gym.app.cli import HELP_GROUPS, main
from autorl_gym.app.runner import RunProgress

TINY = ["--task", "Pendulum-v1", "--population-size", "2", "--min-eval-steps", "50", "--hidden-sizes", "8",
        "--min-train-steps", "20", "--train-fraction", "0.05", "--torch-threads", "1", "--verbosity", "quiet",
        "--test-episodes", "1"]  # fmt: skip


def invoke(*args: str, **kwargs):
    return CliRunner().invoke(main, list(args), catch_exceptions=False, **kwargs)


def test_a_run_without_out_gets_a_new_directory_of_its_own_printed_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = invoke("run", *TINY, "--budget", "800")
    second = invoke("run", *TINY, "--budget", "800")
    assert first.exit_code == 0 and second.exit_code == 0, first.output
    made = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(made) == 2 and all(re.fullmatch(r"Pendulum-v1-searl-\d{8}-\d{6}(-\d+)?", name) for name in made)
    assert first.output.splitlines()[0] == f"run directory: runs/{made[0]}"
    assert all((tmp_path / "runs" / name / "best_agent.pt").is_file() for name in made)


def test_run_help_is_grouped_under_headings_with_the_common_options_first():
    text = invoke("run", "--help").output
    titles = [title for title, _ in HELP_GROUPS]
    positions = [text.index(f"\n{title}:\n") for title in titles]
    assert positions == sorted(positions)
    for flag in ("--task", "--budget", "--population-size", "--out"):
        assert text.index(flag) < positions[1]  # in the first group, "Run"
    assert text.index("--trainer") > text.index("\nExecution:\n") > text.index("--batch-size")
    assert "in whole generations" in " ".join(text.split())  # how the budget is counted


def test_version():
    result = invoke("--version")
    assert result.exit_code == 0 and result.output.strip() == f"autorl-gym, version {autorl_gym.__version__}"


@pytest.mark.parametrize("flag, module", [("--tensorboard", "tensorboard"), ("--wandb", "wandb")])
def test_a_missing_extra_is_one_line_and_nothing_is_written(tmp_path, monkeypatch, flag, module):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else real(name, *a))
    result = CliRunner().invoke(main, ["run", *TINY, "--budget", "800", flag, "--out", str(tmp_path / "run")])
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    assert result.output.strip().splitlines()[-1] == (
        f"Error: ValueError: {flag[2:]}=True needs the {module} package: pip install 'autorl-gym[{module}]'"
    )


def test_ctrl_c_says_how_to_resume(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_experiment", interrupted)
    out = tmp_path / "run"
    result = CliRunner().invoke(main, ["run", *TINY, "--budget", "800", "--out", str(out)])
    assert result.exit_code == 130
    assert f"continue with `autorl-gym resume {out}`" in result.output


def test_resuming_a_finished_run_says_so_and_how_to_extend_it(tmp_path):
    out = tmp_path / "run"
    assert invoke("run", *TINY, "--budget", "800", "--out", str(out)).exit_code == 0
    done = subprocess.run([sys.executable, "-m", "autorl_gym", "resume", str(out)], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "is finished" in done.stderr and "larger --budget" in done.stderr
    assert "nan" not in done.stdout and "done:" in done.stdout


def test_the_bar_ends_at_the_budget_when_the_last_generation_overshoots():
    bar = RunProgress(budget=1000, initial=0, desc="test", disable=False)
    bar.on_phase("train")
    bar.advance(600, 1, -100.0, -90.0)
    assert bar.bar.total == 1000 and bar.n == 600
    bar.advance(1200, 2, -80.0, -70.0)  # whole generations: past the budget
    assert bar.bar.total == bar.n == 1200  # 100 %, not a bar without a total
    bar.close()


def test_tensorboard_gets_the_progress_columns_and_the_hyperparameters(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "tb"
    assert invoke("run", *TINY, "--budget", "700", "--tensorboard", "--out", str(out)).exit_code == 0
    acc = EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    assert {
        "progress/best_fitness",
        "progress/mean_fitness",
        "progress/median_fitness",
        "progress/time_train",
        "progress/interactions",
        "progress/elite_test_return",
        "elite/log10_actor_lr",
        "elite/units",
    } <= scalars
    assert {"population/log10_critic_lr", "population/layers"} <= set(acc.Tags()["histograms"])
    steps = [e.step for e in acc.Scalars("progress/best_fitness")]
    assert steps == sorted(steps) and steps[-1] >= 700  # x-axis: all interactions


def test_wandb_offline_logs_the_run_in_its_directory(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "wb"
    assert invoke("run", *TINY, "--budget", "800", "--wandb", "--out", str(out)).exit_code == 0
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb"))


def test_evaluate_records_a_video_where_the_task_renders(tmp_path):
    pytest.importorskip("moviepy")
    pytest.importorskip("pygame")
    run = tmp_path / "run"
    args = ["run", "--task", "CartPole-v1", "--budget", "600", "--out", str(run), "--verbosity", "quiet"]
    settings = {k: v for k, v in TINY_DQN.items() if k not in ("task", "budget")}
    for key, value in settings.items():
        args += ["--" + key.replace("_", "-"), ",".join(map(str, value)) if isinstance(value, list) else str(value)]
    assert invoke(*args).exit_code == 0
    videos = tmp_path / "videos"
    result = invoke("evaluate", str(run), "--episodes", "2", "--video", str(videos))
    assert result.exit_code == 0, result.output
    made = sorted(videos.glob("*.mp4"))
    assert len(made) == 2 and all(p.stat().st_size > 0 for p in made) and str(made[0]) in result.output


def test_mujoco_tasks_are_made_without_mujocos_deprecation_noise():
    code = "from autorl_gym.tasks import make_task\nfor _ in range(3): make_task('HalfCheetah-v5').close()"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "default"})  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "settotalmass" not in done.stderr


def test_the_readme_shows_how_to_load_the_agent():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert 'agent = autorl_gym.load_agent("runs/pendulum")' in readme
    assert "agent.predict(observation, deterministic=True)" in readme


def test_each_distinct_warning_of_the_cli_shows_once():
    import logging

    from autorl_gym.app.cli import OnceFilter

    once = OnceFilter()
    records = [logging.LogRecord("autorl_gym.searl", logging.WARNING, "", 0, msg, (), None)
               for msg in ("member 3 diverged", "member 3 diverged", "member 4 diverged")]  # fmt: skip
    info = logging.LogRecord("autorl_gym.searl", logging.INFO, "", 0, "generation 1", (), None)
    assert [once.filter(r) for r in records] == [True, False, True] and once.filter(info) and once.filter(info)
