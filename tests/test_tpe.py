"""--method tpe: Optuna's TPE with a pruner, every interaction counted, the study resumed where it stopped."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
import sqlite3

import pytest
from click.testing import CliRunner
from tiny import tiny

from autorl_gym.algorithms import TaskSpec, resolve_algorithm
from autorl_gym.app import tpe
from autorl_gym.app.cli import main
from autorl_gym.app.run_directory import LOG_LIMITS, RunDirectory
from autorl_gym.app.run_labels import run_label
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
    # stopped at their first report (after training), so room for more; the last may end on its budget there
    assert {t["state"] for t in trials[:-1]} == {"pruned"} and len(trials) > 4
    assert all(int(t["generations"]) == 2 for t in trials[:-1])  # the first validation after training (test_every=2)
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
    study = optuna.load_study(study_name=tpe.study_name(cfg.experiment.seed), storage=f"sqlite:///{out / 'study.db'}")
    for trial in study.trials:  # each trial ran with the torso it asked for
        asked = suggest_cnn(DQN_CNN_SPACE, optuna.trial.FixedTrial(trial.params), cfg)
        run = SEARLConfig.from_yaml(str(out / "trials" / f"trial_{trial.number:03d}" / "config.yaml"))
        p = run.population
        assert (list(p.cnn_channels), list(p.cnn_kernels), list(p.cnn_strides)) == (
            asked["cnn_channels"], asked["cnn_kernels"], asked["cnn_strides"],
        )  # fmt: skip


# ------------------------------------------------------------------ issue 38/39: pruning, brackets, the study file
@pytest.fixture(scope="module")
def search(tmp_path_factory):
    """One whole 4-trial search (seed 0), read by the tests below; each copies it before changing anything."""
    out = tmp_path_factory.mktemp("tpe") / "search"
    run_experiment(SEARLConfig.from_kwargs(**SEARCH, out=str(out)))
    return out


def copied(search, tmp_path, name="copy"):
    out = tmp_path / name
    shutil.copytree(search, out)
    return out


def load(out):
    return optuna.load_study(study_name=None, storage=f"sqlite:///{out / 'study.db'}")


def resume_line(out):
    """``resume``'s output, which must be one line and no traceback."""
    done = CliRunner().invoke(main, ["resume", str(out), "--verbosity", "quiet"])
    assert done.exit_code != 0 and "Traceback" not in done.output, done.output
    assert len(done.output.strip().splitlines()) == 1, done.output
    return done.output


def test_no_trial_reports_or_is_pruned_before_it_trained(search):
    """Regression: generation 0 (the start evaluation: nothing trained, the return of random actions) counted as a
    validation point, so Hyperband pruned trial 2 of this very search there. Now a trial reports only validations
    made after a training phase, and none is stopped at its start evaluation."""
    run_dir = RunDirectory(search)
    study = load(search)
    for t in study.trials:
        rows = run_dir.trial(t.number).read_progress()
        trained = {int(r["interactions"]) for r in rows if r["generation"] >= 1}
        assert t.intermediate_values and set(t.intermediate_values) <= trained, (t.number, t.intermediate_values)
        assert int(rows[0]["interactions"]) not in t.intermediate_values
        assert t.user_attrs["generations"] >= 2  # the first report: test_every=2, after two training phases


def first_rungs(out, seed: int, trials: int = 16) -> list[int]:
    """The bracket Hyperband gives each of ``trials`` trials of a new search of ``seed`` in ``out``: the rung
    (0..3) at whose step a trial's first promotion is decided, each trial reporting at every rung. The search's
    own study (a real study.db) names the study and makes the pruner; the trials are played in memory (a trial's
    bracket depends on the study's name and its number only)."""
    cfg = SEARLConfig.from_kwargs(**SEARCH, seed=seed, out=str(out))
    spec = TaskSpec.probe(cfg.run.task)
    algorithm = resolve_algorithm(cfg.run.algorithm, spec.task, spec.action_space)
    run_dir = RunDirectory(out)
    with run_dir.locked():
        own, _ = tpe._open_study(cfg, run_dir, False, algorithm, False)
    study = optuna.create_study(study_name=own.study_name, pruner=own.pruner, direction="maximize")
    low = (cfg.run.budget // cfg.experiment.trials) // 27
    brackets = []
    for k in range(trials):
        trial = study.ask()
        for rung in range(4):
            trial.report(-float(k), step=low * 3**rung)
            trial.should_prune()
            if "completed_rung_0" in study.trials[k].system_attrs:
                brackets.append(rung)
                break
        study.tell(trial, -float(k))
    return brackets


def test_each_seed_has_its_own_hyperband_brackets(tmp_path):
    """Regression: the bracket of trial k came from a hash of one constant study name and k, so every seed had
    the same brackets (trials 0, 1, 3 and 7 always in the one that never stops a trial). Now the study's name
    holds the seed: the same seed gives the same brackets, another seed others."""
    zero = first_rungs(tmp_path / "a", 0)
    assert first_rungs(tmp_path / "b", 0) == zero and len(set(zero)) > 1
    assert first_rungs(tmp_path / "c", 1) != zero
    assert load(tmp_path / "a").study_name == tpe.study_name(0) != tpe.study_name(1)


def test_a_study_named_before_the_seed_was_in_its_name_still_resumes(search, tmp_path):
    """A study made before its name held the seed (``autorl-gym``, no recorded settings) keeps its name, and so
    its brackets, and is resumed; its trials' seeds still tie it to its search's seed."""
    out = copied(search, tmp_path)
    with sqlite3.connect(out / "study.db") as db:
        db.execute("UPDATE studies SET study_name = 'autorl-gym'")
        db.execute("DELETE FROM study_user_attributes")
    done = CliRunner().invoke(main, ["resume", str(out), "--verbosity", "quiet"], catch_exceptions=False)
    assert done.exit_code == 0 and "6,000 interactions" in done.output, done.output
    assert load(out).study_name == "autorl-gym" and rows(out) == rows(search)
    (out / "config.yaml").write_text((out / "config.yaml").read_text().replace("seed: 0", "seed: 1"))
    assert "trial 0 has seed 0: this search's is 1,000" in resume_line(out)


def test_a_kill_while_the_last_trial_is_recorded_is_recorded_on_resume(search, tmp_path, monkeypatch):
    """Regression: killed after the study was told the last trial but before trials.csv, progress.csv and
    best_agent.pt were rewritten, ``resume`` said "done" and left those of the trial before. Now a resume
    records the study first."""
    last = len(rows(search))
    record = tpe._record

    def killed(run_dir, study, *args):
        if sum(t.state.is_finished() for t in study.trials) == last:
            raise KeyboardInterrupt
        return record(run_dir, study, *args)

    out = tmp_path / "killed"
    cfg = SEARLConfig.from_kwargs(**SEARCH, out=str(out))
    monkeypatch.setattr(tpe, "_record", killed)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(cfg)
    assert len(rows(out)) == last - 1
    monkeypatch.setattr(tpe, "_record", record)
    run_experiment(cfg, resume=True)
    assert rows(out) == rows(search)

    def curve(path):
        with open(path / "progress.csv", newline="") as f:
            return [(r["interactions"], r["trial"], r["elite_test_return"]) for r in csv.DictReader(f)]

    assert curve(out) == curve(search)
    best = RunDirectory(out).trial(int(curve(out)[-1][1]))
    assert (out / "best_agent.pt").read_bytes() == best.best_agent.read_bytes()


@pytest.mark.parametrize("target", ["a study", "nothing", "an empty file"])
def test_a_linked_study_db_is_refused_and_its_target_untouched(search, tmp_path, target):
    """Regression: study.db was followed through a symbolic link (a resume wrote into a database outside the run
    directory, a dangling link made a file, a link to an empty file filled it). Now it is refused with one line,
    as every other file of a run directory."""
    out = copied(search, tmp_path)
    outside = tmp_path / "outside.db"
    if target == "a study":
        shutil.move(out / "study.db", outside)
    elif target == "an empty file":
        outside.write_bytes(b"")
    before = outside.read_bytes() if outside.exists() else None
    (out / "study.db").unlink(missing_ok=True)
    os.symlink(outside, out / "study.db")
    assert "study.db' is a symbolic link" in resume_line(out)
    assert (outside.read_bytes() if outside.exists() else None) == before


def test_another_searchs_study_is_refused(search, tmp_path):
    """Regression: a study.db of another search was taken as this run's. Now the study records its search's
    task, seed, trials and budget and a resume refuses one of another (one line)."""
    cfg = SEARLConfig.from_kwargs(**SEARCH, seed=1, out=str(tmp_path / "other"))
    with pytest.raises(KeyboardInterrupt):  # a search of seed 1 whose first trial was killed at once
        tpe.run_tpe(cfg, lambda *args, **kwargs: (_ for _ in ()).throw(KeyboardInterrupt))
    shutil.copy(search / "study.db", tmp_path / "other" / "study.db")
    assert "is the study of another search (task='Pendulum-v1', seed=0" in resume_line(tmp_path / "other")
    same = copied(search, tmp_path, "budget")
    with sqlite3.connect(same / "study.db") as db:
        db.execute("UPDATE study_user_attributes SET value_json = '9000' WHERE key = 'budget'")
    assert "budget=9000), this run's is task='Pendulum-v1', seed=0, trials=4, budget=6000" in resume_line(same)


def param(name, value=None, distribution=None):
    def edit(db):
        if distribution is not None:
            db.execute("UPDATE trial_params SET distribution_json = ? WHERE param_name = ?",
                       (json.dumps(distribution), name))  # fmt: skip
        if value is not None:
            db.execute("UPDATE trial_params SET param_value = ? WHERE param_name = ? AND trial_id = 1", (value, name))

    return edit


def attr(key, value, trial_id=1):
    return lambda db: db.execute(
        "UPDATE trial_user_attributes SET value_json = ? WHERE key = ? AND trial_id = ?", (value, key, trial_id)
    )


WIDE = {"name": "IntDistribution", "attributes": {"log": False, "step": 1, "low": 1, "high": 10**30}}


@pytest.mark.parametrize(
    "edit, needle",
    [
        (attr("interactions", "-5"), "trial 0 spent -5: must be a whole number in 200.."),
        (attr("budget", "1000000000", trial_id=2), "trial 1 has budget 1000000000: this search's is 1,500"),
        (attr("first", "0"), "trial 0 has first 0"),
        (attr("seed", "7"), "trial 0 has seed 7: this search's is 0"),
        (attr("training_return", "1e300"), "trial 0 has training_return 1e+300: not a return"),
        (param("layers", 1e30), "trial 0 has layers=1000000000000000019884624838656: the search asks it in 1..3"),
        (param("layers", 1e30, WIDE), "trial 0 asked layers from IntDistribution"),
        (param("actor_lr", 0.5), "trial 0 has actor_lr=0.5: the search asks it in [1e-05, 0.005]"),
        (lambda db: db.execute("UPDATE trial_intermediate_values SET step = -3 WHERE trial_intermediate_value_id = 1"),
         "trial 0 reported at step -3"),
        (lambda db: db.execute("UPDATE trials SET state = 'RUNNING' WHERE number = 0"),
         "trial 0 is running: a search's trials are complete or pruned"),
        (lambda db: db.execute("UPDATE trial_values SET value = 5 WHERE trial_id = 1"), "trial 0 has the value 5.0"),
    ],
    ids=["interactions", "budget", "first", "seed", "return", "layers", "distribution", "lr", "step", "state",
         "value"],
)  # fmt: skip
def test_every_number_in_the_study_is_checked(search, tmp_path, edit, needle):
    """Regression: every number in study.db was trusted (a negative ``interactions`` made the search run forever,
    a trial ``budget`` of 1e9 ran past its share, ``layers=1e30`` looped in the sampler). Now each attribute,
    intermediate value and parameter is checked against the run's config and the distribution the search asks
    it from: one line naming the first bad one."""
    out = copied(search, tmp_path)
    with sqlite3.connect(out / "study.db") as db:
        edit(db)
    assert needle in resume_line(out)


def damage(kind):
    def edit(path):
        data = path.read_bytes()
        if kind == "truncated":
            path.write_bytes(data[: len(data) // 2])
        elif kind == "random bytes":
            path.write_bytes(bytes(range(256)) * 64)
        elif kind == "random pages":
            path.write_bytes(data[:4096] + bytes(range(256)) * 16 + data[8192:])
        elif kind == "a text file":
            path.write_text("not a database\n")
        elif kind == "a directory":
            path.unlink()
            path.mkdir()
        elif kind == "too large":  # a sparse file: its size, not its bytes, is what is refused
            with open(path, "r+b") as f:
                f.truncate(LOG_LIMITS["study.db"] + 1)
        elif kind == "another database":
            path.unlink()
            with sqlite3.connect(path) as db:
                db.execute("CREATE TABLE notes (text)")

    return edit


@pytest.mark.parametrize(
    "kind, needle",
    [
        ("truncated", "cannot be read as an Optuna study (DatabaseError: database disk image is malformed)"),
        ("random bytes", "is not an SQLite database"),
        ("random pages", "cannot be read as an Optuna study (DatabaseError"),
        ("a text file", "is not an SQLite database"),
        ("a directory", "is not a regular file"),
        ("too large", f"is {LOG_LIMITS['study.db'] + 1:,} bytes: a TPE search's study.db is at most"),
        ("another database", "cannot be read as an Optuna study (OperationalError: no such table"),
    ],
)
def test_a_damaged_study_db_is_one_line(search, tmp_path, kind, needle):
    """Regression: a damaged study.db was a SQLAlchemy traceback. Now it is one line naming the file; a database
    that is not a study is only read (Optuna's tables are never made in it)."""
    out = copied(search, tmp_path)
    damage(kind)(out / "study.db")
    assert needle in resume_line(out)
    if kind == "another database":
        with sqlite3.connect(out / "study.db") as db:
            assert db.execute("SELECT name FROM sqlite_master").fetchall() == [("notes",)]


def test_a_search_killed_before_its_first_checkpoint_can_run_again_or_resume(tmp_path):
    """Regression: a TPE directory killed before its first checkpoint could not be ``run`` again ("holds files
    autorl-gym did not write (study.db)"). Now, as a random search's, it can be run again (a new study) or
    resumed, and both give the search the uninterrupted one gives."""
    small = {**SEARCH, "trials": 2, "budget": 1600, "max_units": 16}

    def killed_at_once(*args, **kwargs):
        raise KeyboardInterrupt

    results = []
    for how in ("run", "resume"):
        out = tmp_path / how
        cfg = SEARLConfig.from_kwargs(**small, out=str(out))
        with pytest.raises(KeyboardInterrupt):
            tpe.run_tpe(cfg, killed_at_once)
        assert (out / "study.db").is_file() and not RunDirectory(out).has_run()
        args = ["resume", str(out)] if how == "resume" else ["run", "--config", str(out / "config.yaml")]
        done = CliRunner().invoke(main, [*args, "--verbosity", "quiet"], catch_exceptions=False)
        assert done.exit_code == 0, done.output
        results.append(rows(out))
    assert results[0] == results[1] and len(results[0]) >= 2


def test_tpe_asks_sacs_alpha_lr_and_its_trials_train_with_it(search, tmp_path):
    """Regression: TPE never asked SAC's alpha_lr, which SEARL's hyperparameter operator mutates. Now a trial asks
    every learning rate the algorithm declares, from the same log-uniform range, trains with it, and trials.csv
    records it (in a column TD3's and DQN's files do not have)."""
    out = tmp_path / "sac"
    settings = dict(trials=2, budget=1200, max_units=16, test_episodes=1, sac_batch_size=32, verbosity="quiet")
    run_experiment(SEARLConfig.from_kwargs(**tiny(algorithm="sac", method="tpe", **settings), out=str(out)))
    trials = rows(out)
    assert list(trials[0])[:9] == ["trial", "state", "seed", "hidden_sizes", "activation", "actor_lr", "critic_lr",
                                   "alpha_lr", "generations"]  # fmt: skip
    for trial, asked in zip(trials, load(out).trials):
        lr = asked.distributions["alpha_lr"]
        assert (lr.low, lr.high, lr.log) == (1e-5, 5e-3, True)
        assert float(trial["alpha_lr"]) == asked.params["alpha_lr"]
        run = SEARLConfig.from_yaml(str(out / "trials" / f"trial_{asked.number:03d}" / "config.yaml"))
        assert run.sac.alpha_lr == asked.params["alpha_lr"]
    assert list(rows(search)[0]) == list(tpe.TPE_FIELDS)  # a TD3 search's columns: as before
