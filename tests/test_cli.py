"""The autorl-gym command line, the run directory it writes, and the README's config reference."""

from __future__ import annotations

import csv
import json
import logging
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from autorl_gym.app.cli import main
from autorl_gym.app.options import config_reference
from autorl_gym.app.runner import RunDirectory
from autorl_gym.config import SEARLConfig
from tests.tiny import progress_rows

CONFIG_REFERENCE_PAGE = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"
TINY = [
    "--task",
    "Pendulum-v1",
    "--population-size",
    "2",
    "--min-eval-steps",
    "50",
    "--hidden-sizes",
    "8",
    "--min-train-steps",
    "30",
    "--train-fraction",
    "0.05",
    "--torch-threads",
    "1",
    "--verbosity",
    "quiet",
]


def invoke(*args: str):
    result = CliRunner().invoke(main, list(args), catch_exceptions=False)
    return result


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cli")
    config = root / "tiny.yaml"
    config.write_text(SEARLConfig.from_kwargs(task="Pendulum-v1", population_size=2, budget=1200).to_yaml())
    out = root / "run"
    result = invoke(
        "run", "--config", str(config), *TINY, "--out", str(out), "--checkpoint-every", "1", "--keep-checkpoints", "2"
    )
    assert result.exit_code == 0, result.output
    assert "done:" in result.output
    return out


@pytest.mark.parametrize(
    "command", [[], ["run"], ["resume"], ["plot"], ["show"], ["evaluate"], ["config"], ["compare"]]
)
def test_help_of_every_command(command):
    result = invoke(*command, "--help")
    assert result.exit_code == 0
    assert "Usage:" in result.output


def test_every_config_field_is_a_run_option():
    help_text = invoke("run", "--help-all").output
    for section in SEARLConfig().to_dict().values():
        for name in section:
            assert "--" + name.replace("_", "-") in help_text


def test_run_writes_every_output(run_dir):
    rd = RunDirectory(run_dir)
    assert rd.config.exists() and rd.progress.exists() and rd.lineage.exists()
    cfg = SEARLConfig.from_yaml(str(rd.config))
    assert cfg.population.population_size == 2 and cfg.run.budget == 1200 and cfg.population.hidden_sizes == (8,)
    assert cfg.experiment.out == str(run_dir)
    rows = list(csv.DictReader(open(rd.progress)))
    assert [int(r["generation"]) for r in rows] == list(range(len(rows)))
    assert int(rows[-1]["interactions"]) >= 1200
    for column in ("best_fitness", "mean_fitness", "median_fitness", "elite_test_return", "time_train", "wall_time"):
        assert rows[-1][column] != ""
    lineage = [json.loads(line) for line in open(rd.lineage)]
    assert len(lineage) == 2 * len(rows)
    later = [r for r in lineage if r["generation"] > 0]
    assert {"id", "parent_id", "operator", "argument", "before", "actor_lr", "hidden_sizes", "fitness"} <= set(later[0])
    checkpoints = rd.checkpoint_files()
    assert len(checkpoints) == 2  # keep-checkpoints
    assert checkpoints[0].name == f"gen_{len(rows) - 1:06d}.pt"


def test_resume_continues_a_finished_run_with_a_larger_budget(run_dir, tmp_path, caplog):
    import shutil

    copy = tmp_path / "continued"
    shutil.copytree(run_dir, copy)
    before = len(list(csv.DictReader(open(copy / "progress.csv"))))
    result = invoke("resume", str(copy), "--budget", "1800", "--verbosity", "quiet")
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(open(copy / "progress.csv")))
    assert len(rows) > before and int(rows[-1]["interactions"]) >= 1800
    # resuming it again, finished: it says so and reports its last validated return, not nan
    with caplog.at_level("WARNING", logger="autorl_gym.app.runner"):
        again = invoke("resume", str(copy), "--verbosity", "quiet")
    said = caplog.text + again.output  # a log warning, or a line on stderr (runner.py's choice)
    assert again.exit_code == 0 and "is finished" in said and "larger --budget" in said
    assert f"elite test return {float(rows[-1]['elite_test_return']):.2f}" in again.output


def test_resumed_bandit_run_equals_an_uninterrupted_one(tmp_path):
    args = [*TINY, "--controller", "bandit", "--seed", "3"]
    assert invoke("run", *args, "--budget", "2000", "--out", str(tmp_path / "straight")).exit_code == 0
    assert invoke("run", *args, "--budget", "1000", "--out", str(tmp_path / "split")).exit_code == 0
    assert invoke("resume", str(tmp_path / "split"), "--budget", "2000").exit_code == 0
    assert progress_rows(tmp_path / "split") == progress_rows(tmp_path / "straight")


def test_run_refuses_an_existing_run_directory(run_dir):
    result = CliRunner().invoke(main, ["run", *TINY, "--budget", "1200", "--out", str(run_dir)])
    assert result.exit_code != 0 and "already holds a run" in result.output


def test_bad_options_are_clear():
    result = CliRunner().invoke(main, ["run", "--popsize", "3"])
    assert result.exit_code != 0 and "--population-size" in result.output
    result = CliRunner().invoke(main, ["run", "--population-size", "1"])
    assert result.exit_code != 0 and "population_size=1" in result.output
    result = CliRunner().invoke(main, ["run", "--hidden-sizes", "a,b"])
    assert result.exit_code != 0 and "a,b" in result.output


def test_plot_writes_pngs(run_dir, tmp_path):
    result = invoke("plot", str(run_dir), "--out-dir", str(tmp_path / "plots"))
    assert result.exit_code == 0, result.output
    paths = [Path(line) for line in result.output.split()]
    assert len(paths) == 4
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000


def test_show_and_evaluate(run_dir):
    result = invoke("show", str(run_dir), "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["task"] == "Pendulum-v1" and summary["elite"]["hidden_sizes"]
    assert summary["lineage"][-1]["generation"] == 0  # the ancestry reaches the start population
    text = invoke("show", str(run_dir)).output
    assert "elite id" in text and "lineage" in text
    result = invoke("evaluate", str(run_dir), "--episodes", "2")
    assert result.exit_code == 0 and "over 2 noise-free episodes" in result.output


def test_config_command_round_trips():
    text = invoke("config", "--task", "Hopper-v5", "--population-size", "6").output
    cfg = SEARLConfig.from_yaml(text)
    assert cfg.run.task == "Hopper-v5" and cfg.population.population_size == 6


def test_docs_config_reference_matches_the_dataclasses():
    text = CONFIG_REFERENCE_PAGE.read_text()
    match = re.search(r"<!-- config-reference:start -->\n(.*?)<!-- config-reference:end -->", text, re.S)
    assert match, "docs/configuration.md lacks the config-reference markers"
    assert match.group(1).strip() == config_reference().strip(), (
        "docs/configuration.md's configuration reference is out of date: paste the output of "
        "`python -m autorl_gym config --reference` between its markers"
    )


# ---------------------------------------------------------------- the agent a user takes home
def test_best_validated_agent_is_kept_reported_and_evaluable(run_dir):
    rows = list(csv.DictReader(open(run_dir / "progress.csv")))
    tests = [float(r["elite_test_return"]) for r in rows]
    best = [float(r["best_test_return"]) for r in rows]
    assert best == [max(tests[: i + 1]) for i in range(len(tests))]  # the best so far, generation by generation
    assert all(float(r["elite_test_std"]) >= 0 for r in rows)
    assert {r["trainer"] for r in rows} <= {"sequential", "stacked", "fused"}

    from autorl_gym.app.runner import load_best_agent

    agent, meta = load_best_agent(run_dir / "best_agent.pt")
    assert meta["test_return"] == pytest.approx(max(tests))
    assert meta["test_episodes"] == 10 and meta["task"] == "Pendulum-v1"
    assert agent.hidden_sizes == meta["hyperparameters"]["hidden_sizes"]

    shown = invoke("show", str(run_dir))
    assert shown.exit_code == 0 and "best validated agent" in shown.output, shown.output
    for which, needle in (("best", "best validated agent"), ("elite", "elite id")):
        result = invoke("evaluate", str(run_dir), "--agent", which, "--episodes", "2")
        assert result.exit_code == 0 and needle in result.output, result.output


def test_validation_every_k_generations_and_off(tmp_path):
    out = tmp_path / "run"
    result = invoke("run", *TINY, "--budget", "1000", "--test-episodes", "2", "--test-every", "2", "--out", str(out))
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(open(out / "progress.csv")))
    tested = [r["generation"] for r in rows if r["elite_test_return"] not in ("", "nan")]
    last = rows[-1]["generation"]
    assert tested == sorted({r["generation"] for r in rows if int(r["generation"]) % 2 == 0} | {last}, key=int)

    off = tmp_path / "off"
    result = invoke("run", *TINY, "--budget", "600", "--test-episodes", "0", "--out", str(off))
    assert result.exit_code == 0, result.output
    assert not (off / "best_agent.pt").exists()
    assert "testing the newest elite instead" in invoke("evaluate", str(off), "--episodes", "1").output


def test_run_with_a_saved_learned_controller(tmp_path):
    from agents import LearnedMutationPolicy
    from autorl_gym import SEARLEnv

    env = SEARLEnv(task="Pendulum-v1", population_size=2, hidden_sizes=[8], min_eval_steps=50, budget=600)
    LearnedMutationPolicy(env.observation_space, env.action_space, hidden_sizes=(8,), seed=0).save(tmp_path / "ctrl")
    out = tmp_path / "run"
    args = ("run", *TINY, "--budget", "600", "--test-episodes", "1", "--controller", "learned", "--out", str(out))
    result = invoke(*args, "--controller-path", str(tmp_path / "ctrl"))
    assert result.exit_code == 0, result.output
    assert "controller: learned" in (out / "config.yaml").read_text()
    packaged = invoke(*args[:-1], str(tmp_path / "run2"))  # no --controller-path: the packaged controller
    assert packaged.exit_code == 0, packaged.output
    bad = invoke(*args[:-1], str(tmp_path / "run3"), "--controller-path", str(tmp_path))  # holds no controller
    assert bad.exit_code != 0 and "does not hold" in bad.output and not (tmp_path / "run3").exists()


def test_help_is_plain_text():
    for flag in ("--help", "--help-all"):
        text = invoke("run", flag).output
        assert "``" not in text and ":mod:" not in text and ":func:" not in text
        assert '"HalfCheetah-v5"' in text  # the literal itself stays


def test_operator_subset_ablation_through_the_cli(tmp_path):
    out = tmp_path / "run"
    result = invoke("run", *TINY, "--budget", "1000", "--test-episodes", "1", "--operators", "noop,hyperparameter",
                    "--out", str(out))  # fmt: skip
    assert result.exit_code == 0, result.output
    applied = {r["operator"] for r in RunDirectory(out).read_lineage() if r["generation"] > 0}
    assert applied <= {"noop", "hyperparameter"} and applied
    refused = invoke("run", *TINY, "--budget", "1000", "--operators", "noop", "--controller", "bandit", "--out",
                     str(tmp_path / "b"))  # fmt: skip
    assert refused.exit_code != 0 and "uniform" in refused.output


# ---------------------------------------------------------------- a newcomer's frictions (issue 38)
def _help_sections(text: str) -> dict[str, str]:
    """``--help`` text split at its headings (lines such as ``Population:``)."""
    sections, current = {}, ""
    for line in text.splitlines():
        if line and not line.startswith(" ") and line.endswith(":"):
            current = line[:-1]
            sections[current] = ""
        elif current:
            sections[current] += line + "\n"
    return sections


def test_run_help_is_short_and_help_all_lists_every_setting():
    from autorl_gym.app.options import HELP_GROUPS

    short = invoke("run", "--help").output
    assert len(short.splitlines()) <= 80, len(short.splitlines())
    assert "--help-all" in short and "--task" in short and "--budget" in short
    named = " ".join(short.split())
    assert all(title in named for title, _ in HELP_GROUPS[1:])  # the folded headings are named
    assert "--batch-size" not in short and "--trainer" not in short
    full = invoke("run", "--help-all").output
    assert len(full.splitlines()) > 3 * len(short.splitlines())
    assert "atoms fixed atoms" not in " ".join(full.split())  # the C51 docstring read "on atoms fixed atoms"


def test_every_config_field_is_settable_on_the_command_line():
    from autorl_gym.app.options import config_fields

    args = []
    for _, name, hint, default, _ in config_fields():
        flag = "--" + name.replace("_", "-")
        if hint is bool:
            args.append(flag if default else "--no-" + flag[2:])
        elif isinstance(default, tuple):
            args += [flag, ",".join(map(str, default))]
        else:
            args += [flag, "none" if default is None else str(default)]
    result = invoke("config", *args)
    assert result.exit_code == 0, result.output
    assert result.output == SEARLConfig().to_yaml()
    names = {p.name for p in main.commands["run"].params}
    assert {name for _, name, *_ in config_fields()} <= names


def test_options_sit_under_the_heading_they_belong_to():
    sections = _help_sections(invoke("run", "--help-all").output)
    method = sections["Method and controller"]
    assert "--trials" in method and "--operators" in method and "--controller-path" in method
    meta = sections["Meta-environment: task pool, observation, reward"]
    assert "--task-pool" in meta and "--reward " in meta and "--fitness-history" in meta
    logging_ = sections["Logging, validation and checkpoints"]
    for flag in ("--trials", "--operators", "--controller-path", "--task-pool"):
        assert flag not in logging_
    assert "--test-episodes" in logging_ and "--checkpoint-every" in logging_


def test_fixed_choice_options_list_their_names_and_refuse_others_with_the_closest():
    text = invoke("run", "--help-all").output
    for listed in (
        "--activation [relu|elu|tanh]",
        "--method [searl|pbt|random-search|tpe|single]",
        "--evaluator [lockstep|sequential]",
        "--verbosity [quiet|normal|verbose]",
        "--operators [noop|gaussian|activation|architecture|hyperparameter],...",
        "--controller [uniform|",
    ):
        assert listed in text, listed  # fmt: skip
    cases = [
        (["--activation", "rleu"], "invalid activation='rleu': must be one of ['relu', 'elu', 'tanh']; did you mean"),
        (["--operators", "noop,gausian"], "'gausian' is not one of"),
        (["--controller", "bandt"], "did you mean 'bandit'?"),
        (["--evaluator", "batched"], "('batched' is now called 'lockstep')"),
    ]  # fmt: skip
    for args, needle in cases:
        result = CliRunner().invoke(main, ["run", *TINY, "--budget", "600", *args])
        assert result.exit_code == 2 and needle in result.output, result.output
        error = [line for line in result.output.splitlines() if line.startswith("Error:")]
        assert len(error) == 1 and len(error[0]) < 240, error
    assert "did you mean 'gaussian'?" in CliRunner().invoke(main, ["run", "--operators", "noop,gausian"]).output
    with pytest.raises(ValueError, match="'gausian' is not one: did you mean 'gaussian'"):
        SEARLConfig.from_kwargs(operators=["noop", "gausian"])  # the API's check says it too


def test_a_run_without_budget_or_config_refuses_and_says_why(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for args in ([], ["--task", "CartPole-v1"]):
        result = CliRunner().invoke(main, ["run", *args])
        assert result.exit_code == 2, result.output
        error = [line for line in result.output.splitlines() if line.startswith("Error:")]
        task = "CartPole-v1" if args else "Pendulum-v1"
        assert len(error) == 1 and "no --budget given" in error[0], result.output
        assert f"2,000,000 interactions of {task}" in error[0] and "hours" in error[0] and "--budget 40000" in error[0]
    assert not (tmp_path / "runs").exists()  # nothing started, nothing written


def test_printed_numbers_are_rounded(run_dir):
    from autorl_gym import load_agent
    from autorl_gym.app.cli import argument_text

    raw = re.compile(r"\d\.\d{5,}")  # e.g. 0.0009599999999999999 or -144.98461331888464
    for args in (["show", str(run_dir)], ["evaluate", str(run_dir), "--episodes", "1"]):
        result = invoke(*args)
        assert result.exit_code == 0 and not raw.search(result.output), result.output
    assert not raw.search(repr(load_agent(run_dir)))
    step = {"name": "actor_lr", "factor": 1.2, "old": 0.0008, "new": 0.0008 * 1.2, "sizes": [0.1 + 0.2]}
    assert argument_text(step) == '{"name": "actor_lr", "factor": 1.2, "old": 0.0008, "new": 0.00096, "sizes": [0.3]}'


def test_show_says_what_actor_saturation_measures(run_dir):
    text = invoke("show", str(run_dir)).output
    line = next(line for line in text.splitlines() if "actor saturation" in line)
    assert re.search(r"actor saturation \d\.\d\d \(share of its action outputs on replay states within 1 % of the "
                     r"action bounds\)", line), line  # fmt: skip


def test_headless_rendering_uses_sdls_dummy_drivers_only_without_a_display():
    from autorl_gym.app.cli import headless_rendering

    env: dict[str, str] = {}
    headless_rendering(env, "linux")
    assert env == {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    for given, platform in (({"DISPLAY": ":0"}, "linux"), ({"WAYLAND_DISPLAY": "wayland-0"}, "linux"), ({}, "darwin")):
        env = dict(given)
        headless_rendering(env, platform)
        assert env == given
    env = {"SDL_VIDEODRIVER": "x11"}  # the user's choice stays
    headless_rendering(env, "linux")
    assert env == {"SDL_VIDEODRIVER": "x11", "SDL_AUDIODRIVER": "dummy"}


def test_evaluate_video_on_a_headless_machine_prints_no_sdl_error(run_dir, tmp_path):
    import subprocess
    import sys

    pytest.importorskip("moviepy")
    pytest.importorskip("pygame")
    drop = ("DISPLAY", "WAYLAND_DISPLAY", "XDG_RUNTIME_DIR", "SDL_VIDEODRIVER", "SDL_AUDIODRIVER")
    env = {k: v for k, v in __import__("os").environ.items() if k not in drop}
    args = ["evaluate", str(run_dir), "--episodes", "1", "--video", str(tmp_path / "videos")]
    done = subprocess.run([sys.executable, "-m", "autorl_gym", *args], capture_output=True, text=True, env=env,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "XDG_RUNTIME_DIR" not in done.stderr and list((tmp_path / "videos").glob("*.mp4"))


def test_a_learned_controller_that_does_not_fit_is_one_short_line(tmp_path):
    args = [
        "run",
        *TINY,
        "--budget",
        "600",
        "--controller",
        "learned",
        "--max-layers",
        "2",
        "--out",
        str(tmp_path / "r"),
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    error = result.output.strip().splitlines()[-1]
    assert "max_layers is 2 here, 3 for the policy" in error and len(error) < 300, error


def test_a_file_that_is_no_agent_is_one_line_naming_it(tmp_path):
    import torch

    from autorl_gym import load_agent
    from autorl_gym.checkpoint import CheckpointError

    notes = tmp_path / "notes.md"
    notes.write_text("# not an agent\n")
    with pytest.raises(CheckpointError) as info:
        load_agent(notes)
    message = str(info.value)
    assert "\n" not in message and "weights_only=False" not in message and "Weights only" not in message
    assert (
        message
        == f"{str(notes)!r} is not an autorl-gym checkpoint or agent file: not the zip archive torch.save writes"
    )

    class Evaluates:  # eval, not print: Ray, once imported by an earlier test, replaces builtins.print
        def __reduce__(self):
            return (eval, ("print('never run')",))

    pickled = tmp_path / "pickled.pt"
    torch.save({"agent": Evaluates()}, pickled)
    with pytest.raises(CheckpointError) as info:
        load_agent(pickled)
    message = str(info.value)
    assert "\n" not in message and "Re-running" not in message and "e.g. eval (" in message, message


def test_a_verbose_runs_log_lines_are_rounded(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="autorl_gym.app.runner"):
        result = invoke("run", *TINY, "--budget", "1200", "--verbosity", "verbose", "--out", str(tmp_path / "v"))
    assert result.exit_code == 0, result.output
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("generation ")]
    assert lines and not any(re.search(r"\d\.\d{7,}", line) for line in lines), lines  # not 17 digits
