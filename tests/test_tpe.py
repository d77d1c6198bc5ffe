"""--method tpe: Optuna's TPE with a pruner, every interaction counted, the study resumed where it stopped."""

from __future__ import annotations

import csv
import importlib.util

import pytest
from click.testing import CliRunner
from tiny import tiny

from autorl_gym.app import tpe
from autorl_gym.app.cli import main
from autorl_gym.app.compare import run_label
from autorl_gym.app.runner import run_experiment
from autorl_gym.config import SEARLConfig

optuna = pytest.importorskip("optuna")

SEARCH = tiny(method="tpe", trials=4, budget=6000, test_every=2, test_episodes=1, max_units=32, verbosity="quiet")


def rows(path) -> list[dict]:
    with open(path / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_search_spends_its_budget_and_reads_as_a_random_search(tmp_path):
    out = tmp_path / "tpe"
    result = run_experiment(SEARLConfig.from_kwargs(**SEARCH, out=str(out)))
    trials = rows(out)
    assert len(trials) >= 4 and sum(t["state"] == "complete" for t in trials) >= 3
    # every trial's interactions count; trials run while the budget has room, the last one gets what is left
    assert result.interactions == sum(int(t["interactions"]) for t in trials) <= 6000 + 200  # whole generations
    assert (out / "study.db").is_file() and (out / "best_agent.pt").is_file()
    done = CliRunner().invoke(main, ["show", str(out)], catch_exceptions=False)
    assert done.exit_code == 0 and "a search of trials: its best trial" in done.output, done.output
    done = CliRunner().invoke(main, ["evaluate", str(out), "--episodes", "1"], catch_exceptions=False)
    assert done.exit_code == 0 and "best validated agent" in done.output
    assert run_label(SEARLConfig.from_yaml(str(out / "config.yaml"))).startswith("tpe trials=4 ")
    pytest.importorskip("matplotlib")
    done = CliRunner().invoke(main, ["plot", str(out), "--out-dir", str(tmp_path / "plots")], catch_exceptions=False)
    assert done.exit_code == 0 and list((tmp_path / "plots").glob("*.png")), done.output
    figure = tmp_path / "compare.png"
    done = CliRunner().invoke(main, ["compare", str(out), "--out", str(figure)], catch_exceptions=False)
    assert done.exit_code == 0 and figure.is_file() and "tpe trials=4" in done.output, done.output


def test_pruned_trials_count_their_interactions_and_free_budget_for_more(tmp_path, monkeypatch):
    monkeypatch.setattr(tpe, "make_pruner", lambda share: optuna.pruners.ThresholdPruner(lower=1e9))  # prune all
    out = tmp_path / "tpe"
    result = run_experiment(SEARLConfig.from_kwargs(**SEARCH, out=str(out)))
    trials = rows(out)
    assert all(t["state"] == "pruned" for t in trials) and len(trials) > 4  # stopped early: room for more
    spent = sum(int(t["interactions"]) for t in trials)
    assert result.interactions == spent <= 6000 + 200 and 6000 - spent <= 200  # left: less than a trial needs


def test_a_killed_search_resumes_as_the_same_study(tmp_path):
    straight = tmp_path / "straight"
    run_experiment(SEARLConfig.from_kwargs(**SEARCH, out=str(straight)))

    victim = next(
        int(t["trial"]) for t in rows(straight)[1:] if t["state"] == "complete" and int(t["generations"]) >= 4
    )

    def killed_in_a_trial(trial_cfg, **kwargs):
        hook = kwargs.pop("on_generation")

        def on_generation(row):
            if trial_cfg.experiment.out.endswith(f"trial_{victim:03d}") and row["generation"] == 3:
                raise KeyboardInterrupt  # as a kill: after the generation's log and checkpoint
            return hook(row)

        return run_experiment(trial_cfg, on_generation=on_generation, **kwargs)

    out = tmp_path / "killed"
    cfg = SEARLConfig.from_kwargs(**SEARCH, out=str(out))
    with pytest.raises(KeyboardInterrupt):
        tpe.run_tpe(cfg, killed_in_a_trial)
    assert len(rows(out)) == victim  # the trials before it finished
    run_experiment(cfg, resume=True)
    got, want = rows(out), rows(straight)
    assert [{k: v for k, v in r.items()} for r in got] == want


def test_without_optuna_it_is_one_line(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "optuna" else real(name, *a))
    with pytest.raises(ValueError, match=r"^method='tpe' needs optuna: pip install 'autorl-gym\[tpe\]'$"):
        SEARLConfig.from_kwargs(**SEARCH, out=str(tmp_path / "x"))
