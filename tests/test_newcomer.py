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
from tiny import TINY_DQN, tiny

import autorl_gym
from autorl_gym.app import runner
from autorl_gym.app.cli import main
from autorl_gym.app.options import HELP_GROUPS
from autorl_gym.app.runner import RecentRate, RunProgress
from autorl_gym.config import SEARLConfig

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
    text = invoke("run", "--help-all").output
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
    for verbosity in ("quiet", "normal"):  # said either way, and no bar is drawn for nothing
        done = subprocess.run([sys.executable, "-m", "autorl_gym", "resume", str(out), "--verbosity", verbosity],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert done.stderr.splitlines() == [
            f"{out} is finished at generation 1 (800 interactions): its budget of 800 interactions is spent, nothing "
            "to do; resume with a larger --budget to extend it"
        ]  # one line: no bar, no timestamped warning
        assert "nan" not in done.stdout and "done:" in done.stdout


def test_a_resume_says_where_it_resumed_from(tmp_path):
    out = tmp_path / "run"
    assert invoke("run", *TINY, "--budget", "800", "--out", str(out)).exit_code == 0
    done = CliRunner().invoke(main, ["resume", str(out), "--budget", "1200", "--verbosity", "normal"])
    assert done.exit_code == 0, done.output
    said = [line for line in done.stderr.replace("\r", "\n").splitlines() if line.startswith("resumed")]
    assert said == [f"resumed {out} at generation 1 (800 interactions) from {out}/checkpoints/gen_000001.pt; "
                    "budget 1,200"]  # fmt: skip
    assert "800/1200 [" in done.stderr  # the bar counts against the budget the resume raised
    quiet = CliRunner().invoke(main, ["resume", str(out), "--budget", "1600", "--verbosity", "quiet"])
    assert quiet.exit_code == 0 and "resumed" not in quiet.stderr  # quiet is quiet


@pytest.mark.parametrize("method", ["random-search", "tpe"])
def test_a_search_labels_each_trials_bar_with_the_search_and_the_trial(tmp_path, monkeypatch, method):
    if method == "tpe":
        pytest.importorskip("optuna")
    labels = []

    class Recorded(RunProgress):
        def __init__(self, budget, initial, desc, disable, **kwargs):
            labels.append(desc)
            super().__init__(budget, initial, desc, True, **kwargs)

    monkeypatch.setattr(runner, "RunProgress", Recorded)
    settings = dict(method=method, trials=2, budget=1200, max_units=16, test_episodes=1, verbosity="quiet")
    cfg = SEARLConfig.from_kwargs(**tiny(**settings), out=str(tmp_path / "search"))
    runner.run_experiment(cfg)
    assert labels[:2] == [f"{method} trial 0 Pendulum-v1", f"{method} trial 1 Pendulum-v1"]  # not "single"


def test_the_eta_comes_from_the_last_generations_and_from_a_slow_one_still_running():
    now = [0.0]
    rate = RecentRate(window=3, clock=lambda: now[0])
    assert rate() is None  # nothing timed yet
    rate.generation_done(0)  # the start population: nothing to time
    for seconds in (1, 1, 1, 1, 2, 4, 8):  # the networks grow: each generation of 1,000 interactions slower
        now[0] += seconds
        rate.generation_done(1000)
    assert rate() == pytest.approx(3000 / (2 + 4 + 8))  # the last three, not the whole run's 7000 / 18
    now[0] += 4  # the next generation is still within what the recent ones took
    assert rate() == pytest.approx(3000 / 14)
    now[0] += 12  # ... and now slower than any of them: it counts as it runs
    assert rate() == pytest.approx(3000 / (4 + 8 + 16))

    clock = [0.0]
    bar = RunProgress(budget=10_000, initial=1000, desc="test", disable=False, clock=lambda: clock[0])
    bar.advance(1000, 0, -100.0, -90.0)  # the start population, evaluated before the bar
    for generation in range(1, 4):
        clock[0] += 10.0 * generation  # 10 s, 20 s, 30 s per 1,000 interactions
        bar.advance(1000 * (generation + 1), generation, -100.0, -90.0)
    shown = bar.bar.format_dict["rate"]
    assert shown == pytest.approx(3000 / 60)  # what the ETA is computed from: 6,000 left at 20 s per 1,000
    assert "02:00" in str(bar.bar)  # (10,000 - 4,000) / 50 per second
    bar.close()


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
