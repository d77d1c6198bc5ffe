"""Multi-fidelity Bayesian optimisation (``--method tpe``): Optuna's TPE sampler with its Hyperband pruner, each
trial one agent trained alone, every interaction of every trial (pruned ones too) counted against the one
``budget`` (the ``tpe`` extra: ``pip install 'autorl-gym[tpe]'``).

Each trial draws its configuration from the same space as random search (the algorithm's appendix space,
:mod:`autorl_gym.search_space`, every learning rate SEARL's hyperparameter operator mutates, with a CNN torso on
pixels) through TPE, and is a ``method="single"`` run of its own, of at most ``budget // trials`` interactions. At
each of its validation points (``test_every``) after its first training phase it reports its training return so far
(the mean fitness of the last tenth of its generations: the criterion random search picks by, not the test episodes)
and Hyperband stops it there if it is unpromising; the interactions it spent stay spent. The start evaluation
(generation 0: nothing trained yet, the return of random actions) is never reported. New trials start while the
budget has room for one. The run directory is a random search's (``trials/``, ``trials.csv``, ``progress.csv``,
``best_agent.pt``, so ``show``, ``plot``, ``evaluate`` and ``compare`` read it the same way) plus ``study.db``, the
Optuna study (SQLite): ``resume`` checks it against the run's config and continues the study where it stopped, the
interrupted trial from its own newest checkpoint.

``progress.csv`` is the best finished trial's curve on the search's fair x-axis: each of its rows at the
interactions the whole search had spent when that row was logged (the trials run one after another), and one
last row at the search's total.
"""

from __future__ import annotations

import logging
import math
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.algorithms import TaskSpec, resolve_algorithm
from autorl_gym.app.random_search import (
    TRIAL_FIELDS,
    _write_csv,
    is_return,
    training_return,
    trial_config,
    trial_fields,
    trial_limit,
    write_best_trial,
)
from autorl_gym.app.run_directory import LOG_LIMITS, RunDirectory, RunFileError, RunResult
from autorl_gym.coercion import bounded, rounded, shown
from autorl_gym.config import SEARLConfig
from autorl_gym.search_space import other_learning_rates, suggest_cnn, suggest_hyperparameters

logger = logging.getLogger(__name__)

OPTUNA_MISSING = "method='tpe' needs optuna: pip install 'autorl-gym[tpe]'"  # validation's message too
STUDY = "study.db"
STUDY_FILES = (STUDY, f"{STUDY}-journal")
"""The study and the rollback journal SQLite keeps beside it while it writes (a kill may leave it: it is kept)."""
LEGACY_STUDY = "autorl-gym"
"""The name of every study made before the name held the seed: such a study keeps it (and its brackets)."""
STUDY_ATTRS = ("task", "seed", "trials", "budget")
"""The run's settings a study records at creation (user attrs), checked on every resume."""
TPE_FIELDS = (TRIAL_FIELDS[0], "state", *TRIAL_FIELDS[1:])
"""trials.csv of a TPE search: random search's columns and each trial's state (complete or pruned)."""
NO_VALUE = -1e30
"""What a trial without a finite training return reports and is told (Optuna refuses ``-inf``)."""
SQLITE_HEADER = b"SQLite format 3\x00"


def import_optuna():
    try:
        import optuna
    except ImportError as exc:
        raise ValueError(OPTUNA_MISSING) from exc
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def make_pruner(share: int):
    """Hyperband over a trial's interactions, from a 27th of its share up to all of it (three rungs of factor 3)."""
    optuna = import_optuna()
    return optuna.pruners.HyperbandPruner(min_resource=max(1, share // 27), max_resource=share, reduction_factor=3)


def study_name(seed: int) -> str:
    """A new study's name. Optuna's Hyperband puts trial ``k`` into the bracket of a hash of the study's name and
    ``k``: with the seed in the name each seed has its own sequence of brackets (with one name for all, every seed's
    trials 0, 1, 3 and 7 were in the bracket that never prunes), and a resumed study, which keeps its name, keeps
    its brackets."""
    return f"{LEGACY_STUDY}-seed-{seed}"


def study_attrs(cfg: SEARLConfig) -> dict[str, Any]:
    """The settings of :data:`STUDY_ATTRS` of ``cfg``."""
    return {
        "task": cfg.run.task,
        "seed": cfg.experiment.seed,
        "trials": cfg.experiment.trials,
        "budget": cfg.run.budget,
    }


def _settings(attrs: dict[str, Any]) -> str:
    return ", ".join(f"{k}={shown(attrs.get(k), 40)}" for k in STUDY_ATTRS)


def _has_study_file(path: Path) -> bool:
    """Whether ``path`` holds a database to read (``False``: absent or empty); one ``RunFileError`` where it is not
    a regular SQLite file (a directory, a FIFO, a text file, random bytes). Links are refused before (the run
    directory's ``check_links``)."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISREG(info.st_mode):
        raise RunFileError(f"{str(path)!r} is not a regular file: a TPE search's {STUDY} is its Optuna study (SQLite)")
    if info.st_size == 0:
        return False
    if info.st_size > LOG_LIMITS[STUDY]:  # Optuna reads the whole study into memory, several times its size
        raise RunFileError(
            f"{str(path)!r} is {info.st_size:,} bytes: a TPE search's {STUDY} is at most {LOG_LIMITS[STUDY]:,} bytes"
        )
    with open(path, "rb") as f:
        head = f.read(len(SQLITE_HEADER))
    if head != SQLITE_HEADER:
        raise RunFileError(f"{str(path)!r} is not an SQLite database: a TPE search's {STUDY} is its Optuna study")
    return True


def _damaged(path: Path, exc: BaseException) -> RunFileError:
    cause = exc
    while cause.__cause__ is not None:  # Optuna's StorageInternalError wraps SQLAlchemy's error
        cause = cause.__cause__
    cause = getattr(cause, "orig", None) or cause  # SQLite's own words, not SQLAlchemy's wrapping of them
    text = bounded(" ".join(str(cause).split()), 200)
    return RunFileError(f"{str(path)!r} cannot be read as an Optuna study ({type(cause).__name__}: {text})")


def _storage_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged study raises: SQLAlchemy's errors (a malformed or truncated database), Optuna's
    (a table schema of another version: ``RuntimeError``) and those of values it cannot parse."""
    from sqlalchemy.exc import SQLAlchemyError

    optuna = import_optuna()
    return (SQLAlchemyError, optuna.exceptions.OptunaError, RuntimeError, LookupError, TypeError, ValueError)


def _open_study(cfg: SEARLConfig, run_dir: RunDirectory, resume: bool, algorithm, pixels: bool):
    """The run's study and its storage: a new one for a new run (what a search killed before its first checkpoint
    left of one is cleared), else the one in ``study.db``, checked against ``cfg`` (:func:`_check_study`) first.
    Every fault of the file is one ``RunFileError`` naming it."""
    optuna = import_optuna()
    path = run_dir.path / STUDY
    errors = _storage_errors()
    exists = _has_study_file(path)
    try:
        # skip_table_creation: a database that is not a study is read, never given Optuna's tables
        storage = optuna.storages.RDBStorage(f"sqlite:///{path}", skip_table_creation=True) if exists else None
        studies = storage.get_all_studies() if storage is not None else []
        if exists and (len(studies) != 1 or not studies[0].study_name.startswith(LEGACY_STUDY)):
            names = [s.study_name for s in studies]
            raise RunFileError(
                f"{str(path)!r} holds the studies {shown(names, 80)}, not one autorl-gym search's: a TPE run "
                "directory holds one study of its own; choose another directory"
            )
        if studies and resume:
            study = optuna.load_study(
                study_name=studies[0].study_name,
                storage=storage,
                sampler=optuna.samplers.TPESampler(seed=cfg.experiment.seed),
                pruner=make_pruner(cfg.run.budget // cfg.experiment.trials),
            )
            _check_study(study, cfg, path, algorithm, pixels)
            return study, storage
    except RunFileError:
        raise
    except errors as exc:
        raise _damaged(path, exc) from None
    if resume and run_dir.has_run():
        raise RunFileError(f"{str(path)!r} holds no study, and the search's trials ran: it cannot be resumed")
    # a new study: in a new run (check_new_run passed, so no trial of an old one reached a checkpoint) or in place
    # of an empty file
    for name in STUDY_FILES:
        (run_dir.path / name).unlink(missing_ok=True)
    try:
        storage = optuna.storages.RDBStorage(f"sqlite:///{path}")
        study = optuna.create_study(
            study_name=study_name(cfg.experiment.seed),
            storage=storage,
            sampler=optuna.samplers.TPESampler(seed=cfg.experiment.seed),
            pruner=make_pruner(cfg.run.budget // cfg.experiment.trials),
            direction="maximize",
        )
        for key, value in study_attrs(cfg).items():
            study.set_user_attr(key, value)
    except errors as exc:
        raise RunFileError(f"{str(path)!r} cannot be made ({type(exc).__name__}: {bounded(str(exc), 200)})") from None
    return study, storage


def _check_study(study, cfg: SEARLConfig, path: Path, algorithm, pixels: bool) -> None:
    """``study`` against the run's config: its name and settings (:data:`STUDY_ATTRS`) the run's, and every trial's
    state, attributes, intermediate values and parameters what this search can have written (a negative
    ``interactions`` would make the search run forever, a trial ``budget`` of 1e9 run past its share, a
    parameter outside its distribution hang the sampler). One ``RunFileError`` names the first bad entry."""
    optuna = import_optuna()
    where = repr(str(path))
    own = study_attrs(cfg)
    if study.study_name != LEGACY_STUDY:  # a legacy study has no attrs: its trials' seeds name its seed
        attrs = dict(study.user_attrs)
        if study.study_name != study_name(cfg.experiment.seed) or (attrs and attrs != own):
            raise RunFileError(
                f"{where} is the study of another search ({_settings(attrs) if attrs else study.study_name}), this "
                f"run's is {_settings(own)}: a run directory holds its own search's study"
            )
        if not attrs:  # killed between creating the study and recording its settings
            if study.trials:
                raise RunFileError(f"{where} has trials but not the settings of its search ({', '.join(STUDY_ATTRS)})")
            for key, value in own.items():
                study.set_user_attr(key, value)
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise RunFileError(f"{where} minimises: a TPE search maximises its trials' training return")
    share = cfg.run.budget // cfg.experiment.trials
    limit = trial_limit(cfg)
    states = optuna.trial.TrialState
    trials = study.trials
    spent = 0
    for position, t in enumerate(trials):
        at = f"{where}: trial {t.number}"
        if t.number != position:
            raise RunFileError(f"{at} is the study's trial {position}: a study numbers its trials 0, 1, 2, ...")
        running = t.state == states.RUNNING
        if t.state not in (states.COMPLETE, states.PRUNED) and not (running and t.number == len(trials) - 1):
            raise RunFileError(f"{at} is {t.state.name.lower()}: a search's trials are complete or pruned, the last "
                               "one may be running")  # fmt: skip
        a = t.user_attrs
        if "seed" in a or not running:
            _whole(a.get("seed"), cfg.experiment.seed * 1000 + t.number, f"{at} has seed")
            _whole(a.get("budget"), min(share, cfg.run.budget - spent), f"{at} has budget")
        if not running:
            first = _count(a.get("first"), cfg.run.min_eval_steps, limit, f"{at} has first")
            interactions = _count(a.get("interactions"), first, limit, f"{at} spent")
            _count(a.get("generations"), 0, interactions, f"{at} has generations")
            for key in ("training_return", "final_test_return", "best_test_return"):
                _return(a.get(key), f"{at} has {key}")
            spent += interactions
            value = a["training_return"] if math.isfinite(a["training_return"]) else NO_VALUE
            if t.state == states.COMPLETE and t.value != value:
                raise RunFileError(f"{at} has the value {shown(t.value)}, its training_return is {value!r}")
        for step, reported in t.intermediate_values.items():
            _count(step, 0, limit, f"{at} reported at step")
            if not (math.isfinite(reported) and abs(reported) <= abs(NO_VALUE)):
                raise RunFileError(f"{at} reported {reported!r} at step {step}: not a training return")
        _check_params(t, cfg, algorithm, pixels, at, partial=running)
    if spent > cfg.run.budget + limit:
        raise RunFileError(
            f"{where}: its trials spent {spent:,} interactions, the search's budget is {cfg.run.budget:,}"
        )


def _whole(value: Any, expected: int, what: str) -> None:
    if isinstance(value, bool) or value != expected:
        raise RunFileError(f"{what} {shown(value)}: this search's is {expected:,}")


def _count(value: Any, low: int, high: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise RunFileError(f"{what} {shown(value)}: must be a whole number in {low:,}..{high:,}")
    return value


def _return(value: Any, what: str) -> None:
    if not (isinstance(value, float) and is_return(value)):
        raise RunFileError(f"{what} {shown(value)}: not a return")


class _Stored:
    """An Optuna trial's ``suggest_*`` answered from a stored trial's parameters, each checked against the
    distribution the search asks it from (the search space within the run's caps): so the search's own
    :func:`~autorl_gym.search_space.suggest_hyperparameters` says what a trial may hold."""

    class Missing(Exception):
        """A parameter the stored trial has not (yet) been given."""

    def __init__(self, trial, at: str) -> None:
        self.trial, self.at, self.asked = trial, at, set()

    def suggest_int(self, name: str, low: int, high: int) -> int:
        value = self._stored(name, "IntDistribution", dict(low=low, high=high, step=1, log=False))
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise RunFileError(f"{self.at} has {name}={shown(value)}: the search asks it in {low}..{high}")
        return value

    def suggest_float(self, name: str, low: float, high: float, log: bool = False) -> float:
        value = self._stored(name, "FloatDistribution", dict(low=low, high=high, step=None, log=log))
        if not isinstance(value, float) or not low <= value <= high:
            raise RunFileError(f"{self.at} has {name}={shown(value)}: the search asks it in [{low}, {high}]")
        return value

    def suggest_categorical(self, name: str, choices: list) -> Any:
        value = self._stored(name, "CategoricalDistribution", dict(choices=tuple(choices)))
        if value not in choices:
            raise RunFileError(f"{self.at} has {name}={shown(value)}: the search asks one of {shown(choices)}")
        return value

    def _stored(self, name: str, kind: str, fields: dict[str, Any]) -> Any:
        self.asked.add(name)
        if name not in self.trial.params:
            raise self.Missing(name)
        distribution = self.trial.distributions[name]
        own = {k: getattr(distribution, k, None) for k in fields}
        if type(distribution).__name__ != kind or own != fields:
            raise RunFileError(f"{self.at} asked {name} from {shown(distribution)}: the search asks it as {kind}"
                               f"({', '.join(f'{k}={v!r}' for k, v in fields.items())})")  # fmt: skip
        return self.trial.params[name]


def _check_params(trial, cfg: SEARLConfig, algorithm, pixels: bool, at: str, partial: bool) -> None:
    """``trial``'s parameters: each one the search asks (by its own procedure), from the distribution it asks it
    from, and within it; a running trial may lack the last ones (killed while it was asked them)."""
    stored = _Stored(trial, at)
    try:
        _suggest(stored, cfg, algorithm, pixels)
    except _Stored.Missing as missing:
        if not partial:
            raise RunFileError(f"{at} has no {missing}: every finished trial of the search has it") from None
    extra = sorted(set(trial.params) - stored.asked)
    if extra:
        raise RunFileError(f"{at} has the parameter {shown(extra[0])}, which the search never asks")


def _suggest(trial, cfg: SEARLConfig, algorithm, pixels: bool) -> dict[str, Any]:
    """A trial's configuration, asked of ``trial``: the algorithm's space and every learning rate its
    hyperparameter operator mutates, and on pixels a torso."""
    rates = other_learning_rates(algorithm.learning_rates)
    params = suggest_hyperparameters(algorithm.random_search_space, trial, cfg, rates)
    if pixels:  # and a torso, from the same space as random search's
        params.update(suggest_cnn(algorithm.cnn_search_space, trial, cfg))
    return params


def run_tpe(
    cfg: SEARLConfig,
    run_trial: Callable[..., RunResult],
    resume: bool = False,
    allow_imports: bool = False,
    **resume_overrides: Any,
) -> RunResult:
    """Run (or continue) the search until the budget has no room for another trial.

    :param run_trial: runs one trial's single-agent config (:func:`autorl_gym.app.runner.run_experiment`), as
        ``run_trial(trial_cfg, resume=..., allow_imports=..., on_generation=...)``; ``on_generation(row)`` returns
        whether to stop the trial there (pruned).
    """
    exp = cfg.experiment
    if exp.out is None:
        raise ValueError("method='tpe' needs a run directory (experiment.out): every trial is kept there")
    if resume_overrides:
        raise ValueError(f"a TPE search cannot be resumed with {sorted(resume_overrides)}: its budget is fixed")
    optuna = import_optuna()
    spec = TaskSpec.probe(cfg.run.task)
    algorithm = resolve_algorithm(cfg.run.algorithm, spec.task, spec.action_space)
    run_dir = RunDirectory(exp.out)
    if not resume:
        run_dir.check_new_run()
    share = cfg.run.budget // exp.trials
    rates = other_learning_rates(algorithm.learning_rates)
    with run_dir.locked():
        study, storage = _open_study(cfg, run_dir, resume, algorithm, spec.pixels)  # checked before any write
        if not resume:
            run_dir.prepare_new_run()
            cfg.to_yaml(run_dir.config)
        study_id = storage.get_study_id_from_name(study.study_name)
        if any(t.state.is_finished() for t in study.trials):  # a kill while the last one was recorded
            _record(run_dir, study, rates)
        while True:
            done = [t for t in study.trials if t.state.is_finished()]
            spent = sum(int(t.user_attrs.get("interactions", 0)) for t in done)
            # a trial needs more than its first evaluation: at least min_eval_steps, as many as the largest seen
            min_generation = max([cfg.run.min_eval_steps, *(int(t.user_attrs.get("first", 0)) for t in done)])
            running = [t for t in study.trials if t.state == optuna.trial.TrialState.RUNNING]
            if not running and cfg.run.budget - spent <= min_generation:
                break
            # A sampler seeded by (seed, trial number): its draws depend on the study's history and this
            # trial's place only, so a resumed study draws what the uninterrupted one would have.
            number = running[0].number if running else len(study.trials)
            seed = np.random.SeedSequence([cfg.experiment.seed, number]).generate_state(1)[0]
            study.sampler = optuna.samplers.TPESampler(seed=int(seed))
            if running:  # interrupted: go on with it, from its own checkpoint
                trial = optuna.trial.Trial(study, storage.get_trial_id_from_study_id_trial_number(study_id, number))
            else:
                trial = study.ask()
            params = _suggest(trial, cfg, algorithm, spec.pixels)
            index = trial.number
            if "seed" not in trial.user_attrs:
                trial.set_user_attr("seed", int(cfg.experiment.seed * 1000 + index))
                trial.set_user_attr("budget", int(min(share, cfg.run.budget - spent)))
            plan = {"trial": index, "seed": trial.user_attrs["seed"], **params}
            trial_dir = run_dir.trial(index)
            trial_cfg = trial_config(cfg, plan, trial_dir.path, budget=trial.user_attrs["budget"])

            # the steps this trial already reported (a resumed trial reports them again): read once, then kept here
            reported = set(study.trials[index].intermediate_values) if running else set()

            def report(row: dict[str, Any], trial=trial, trial_dir=trial_dir, reported=reported) -> bool:
                # validation points after training only: generation 0 is the start evaluation, whose return is
                # that of random actions (nothing trained yet), and pruning on it stops trials at random
                if row["generation"] < 1 or not math.isfinite(row.get("elite_test_return", math.nan)):
                    return False
                step = int(row["interactions"])
                if step not in reported:
                    reported.add(step)
                    value = training_return(trial_dir.read_progress())
                    trial.report(value if math.isfinite(value) else NO_VALUE, step=step)
                return trial.should_prune()

            logger.info("tpe: trial %d (%s)", index, rounded(plan))
            result = run_trial(
                trial_cfg,
                resume=trial_dir.path.is_dir() and trial_dir.has_run(),
                allow_imports=allow_imports,
                on_generation=report,
            )
            rows = trial_dir.read_progress()
            pruned = result.stopped
            trial.set_user_attr("interactions", int(result.interactions))
            trial.set_user_attr("first", int(rows[0]["interactions"]) if rows else 0)
            trial.set_user_attr("generations", int(result.generations))
            trial.set_user_attr("final_test_return", float(result.elite_test_return))
            trial.set_user_attr("best_test_return", float(result.best_test_return))
            value = training_return(rows)
            trial.set_user_attr("training_return", float(value))
            if pruned:
                study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            else:
                study.tell(trial, value if math.isfinite(value) else NO_VALUE)
            _record(run_dir, study, rates)
    return _result(run_dir, study)


def _rows(study, rates: tuple[str, ...]) -> list[dict[str, Any]]:
    rows = []
    for t in study.trials:
        if not t.state.is_finished():
            continue
        a = t.user_attrs
        hp = {k: t.params[k] for k in t.params}
        rows.append(
            {
                "trial": t.number,
                "state": t.state.name.lower(),
                "seed": a.get("seed"),
                "hidden_sizes": [int(hp[f"units_{i}"]) for i in range(int(hp["layers"]))],
                "activation": hp["activation"],
                "actor_lr": hp["actor_lr"],
                "critic_lr": hp["critic_lr"],
                **{name: hp[name] for name in rates},
                "generations": a.get("generations"),
                "interactions": a.get("interactions"),
                "training_return": a.get("training_return"),
                "final_test_return": a.get("final_test_return"),
                "best_test_return": a.get("best_test_return"),
            }
        )
    return rows


def _best(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    complete = [r for r in rows if r["state"] == "complete" and math.isfinite(r["training_return"])]
    return max(complete, key=lambda r: (r["training_return"], -r["trial"])) if complete else None


def _record(run_dir: RunDirectory, study, rates: tuple[str, ...]) -> None:
    """Rewrite trials.csv, the fair curve (progress.csv) and best_agent.pt from the finished trials (``rates``:
    the algorithm's other learning rates, each a column of trials.csv)."""
    rows = _rows(study, rates)
    _write_csv(run_dir.trials_csv, trial_fields(rates, TPE_FIELDS), rows)
    best = _best(rows)
    if best is None:
        return
    before = sum(r["interactions"] for r in rows if r["trial"] < best["trial"])
    total = sum(r["interactions"] for r in rows)
    write_best_trial(run_dir, best["trial"], lambda interactions: before + interactions, end=total)


def _result(run_dir: RunDirectory, study) -> RunResult:
    rows = _rows(study, ())
    best = _best(rows) or {"training_return": math.nan, "final_test_return": math.nan, "best_test_return": math.nan}
    return RunResult(
        generations=sum(r["generations"] for r in rows),
        interactions=sum(r["interactions"] for r in rows),
        best_fitness=best["training_return"],
        elite_test_return=best["final_test_return"],
        best_test_return=best["best_test_return"],
        out=run_dir.path,
    )


__all__ = ["OPTUNA_MISSING", "run_tpe"]
