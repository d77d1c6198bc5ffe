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


def test_tpe_asks_torsos_from_random_searchs_cnn_space():
    """On pixels a trial also asks a CNN torso of appendix I's space, by the same procedure random search draws
    from a generator (``sample_cnn`` is ``suggest_cnn`` answered by uniform draws): every depth and stride
    sequence is asked, each kernel covers its stride, the strides multiply to 8, the caps hold, and TPE's
    parameters are plain Optuna distributions (so its history can model them)."""
    import math

    from autorl_gym.cnn import check_layers
    from autorl_gym.search_space import DQN_CNN_SPACE, stride_choices, suggest_cnn

    cfg = SEARLConfig.from_kwargs(task="CartPole-v1", max_channels=200)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    torsos = [suggest_cnn(DQN_CNN_SPACE, study.ask(), cfg) for _ in range(400)]
    assert {tuple(t["cnn_strides"]) for t in torsos} == {s for n in (1, 2, 3) for s in stride_choices(n)}
    for t in torsos:
        assert math.prod(t["cnn_strides"]) == 8 and all(k >= s for k, s in zip(t["cnn_kernels"], t["cnn_strides"]))
        check_layers(t["cnn_channels"], t["cnn_kernels"], t["cnn_strides"], cfg.population.max_conv_layers, 200)
    assert max(c for t in torsos for c in t["cnn_channels"]) > 180  # up to the cap, not beyond
    trial = study.trials[0]
    assert {"conv_layers", "channels_0"} <= set(trial.distributions)


def test_a_search_on_pixels_trains_each_trial_with_its_torso(tmp_path):
    pytest.importorskip("ale_py")
    pytest.importorskip("cv2")
    from tiny import TINY_ATARI

    from autorl_gym.search_space import DQN_CNN_SPACE, suggest_cnn

    settings = {**TINY_ATARI, "population_size": 1, "budget": 3000, "min_eval_steps": 200, "max_channels": 32}
    out = tmp_path / "tpe"
    cfg = SEARLConfig.from_kwargs(**settings, method="tpe", trials=2, test_episodes=0, max_units=16,
                                  verbosity="quiet", out=str(out))  # fmt: skip
    result = run_experiment(cfg)
    trials = rows(out)
    assert len(trials) >= 2 and result.interactions == sum(int(t["interactions"]) for t in trials)
    study = optuna.load_study(study_name="autorl-gym", storage=f"sqlite:///{out / 'study.db'}")
    for trial in study.trials:  # each trial ran with the torso it asked for
        asked = suggest_cnn(DQN_CNN_SPACE, optuna.trial.FixedTrial(trial.params), cfg)
        run = SEARLConfig.from_yaml(str(out / "trials" / f"trial_{trial.number:03d}" / "config.yaml"))
        p = run.population
        assert (list(p.cnn_channels), list(p.cnn_kernels), list(p.cnn_strides)) == (
            asked["cnn_channels"], asked["cnn_kernels"], asked["cnn_strides"],
        )  # fmt: skip
