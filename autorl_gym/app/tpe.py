"""Multi-fidelity Bayesian optimisation (``--method tpe``): Optuna's TPE sampler with its Hyperband pruner, each
trial one agent trained alone, every interaction of every trial (pruned ones too) counted against the one
``budget`` (the ``tpe`` extra: ``pip install 'autorl-gym[tpe]'``).

Each trial draws its configuration from the same space as random search (the algorithm's appendix space,
:mod:`autorl_gym.search_space`, with a CNN torso on pixels) through TPE, and is a ``method="single"`` run of its
own, of at most ``budget // trials`` interactions. At each of its validation points (``test_every``) it reports its
training return so far (the mean fitness of the last tenth of its generations: the criterion random search picks by,
not the test episodes) and Hyperband stops it there if it is unpromising; the interactions it spent stay spent. New
trials start while the budget has room for one. The run directory is a random search's (``trials/``, ``trials.csv``,
``progress.csv``, ``best_agent.pt``, so ``show``, ``plot``, ``evaluate`` and ``compare`` read it the same way) plus
``study.db``, the Optuna study (SQLite): ``resume`` continues the study where it stopped, the interrupted trial from
its own newest checkpoint.

``progress.csv`` is the best finished trial's curve on the search's fair x-axis: each of its rows at the
interactions the whole search had spent when that row was logged (the trials run one after another), and one
last row at the search's total.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from autorl_gym.algorithms import TaskSpec, resolve_algorithm
from autorl_gym.app.random_search import TRIAL_FIELDS, _write_csv, trial_config, write_best_trial
from autorl_gym.app.run_directory import RunDirectory, RunResult
from autorl_gym.config import SEARLConfig
from autorl_gym.search_space import suggest_cnn, suggest_hyperparameters

logger = logging.getLogger(__name__)

OPTUNA_MISSING = "method='tpe' needs optuna: pip install 'autorl-gym[tpe]'"  # validation's message too
STUDY = "study.db"
TPE_FIELDS = (TRIAL_FIELDS[0], "state", *TRIAL_FIELDS[1:])
"""trials.csv of a TPE search: random search's columns and each trial's state (complete or pruned)."""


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


def _study(cfg: SEARLConfig, run_dir: RunDirectory, resume: bool):
    optuna = import_optuna()
    return optuna.create_study(
        study_name="autorl-gym",
        storage=f"sqlite:///{run_dir.path / STUDY}",
        sampler=optuna.samplers.TPESampler(seed=cfg.experiment.seed),
        pruner=make_pruner(cfg.run.budget // cfg.experiment.trials),
        direction="maximize",
        load_if_exists=resume,
    )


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
    from autorl_gym.app.random_search import training_return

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
    with run_dir.locked():
        if not resume:
            run_dir.prepare_new_run()
            cfg.to_yaml(run_dir.config)
        study = _study(cfg, run_dir, resume)
        while True:
            done = [t for t in study.trials if t.state.is_finished()]
            spent = sum(int(t.user_attrs.get("interactions", 0)) for t in done)
            # a trial needs more than its first evaluation: at least min_eval_steps, as many as the largest seen
            min_generation = max([cfg.run.min_eval_steps, *(int(t.user_attrs.get("first", 0)) for t in done)])
            running = [t for t in study.trials if t.state == optuna.trial.TrialState.RUNNING]
            if running:  # interrupted: go on with it, from its own checkpoint
                trial = optuna.trial.Trial(study, running[0]._trial_id)
            elif cfg.run.budget - spent > min_generation:
                # A sampler seeded by (seed, trial number): its draws depend on the study's history and this
                # trial's place only, so a resumed study draws what the uninterrupted one would have.
                seed = np.random.SeedSequence([cfg.experiment.seed, len(study.trials)]).generate_state(1)[0]
                study.sampler = optuna.samplers.TPESampler(seed=int(seed))
                trial = study.ask()
            else:
                break
            params = suggest_hyperparameters(algorithm.random_search_space, trial, cfg)
            if spec.pixels:  # and a torso, from the same space as random search's
                params.update(suggest_cnn(algorithm.cnn_search_space, trial, cfg))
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
                if not math.isfinite(row.get("elite_test_return", math.nan)):
                    return False  # report at the validation points only
                step = int(row["interactions"])
                if step not in reported:
                    reported.add(step)
                    value = training_return(trial_dir.read_progress())
                    trial.report(value if math.isfinite(value) else -1e30, step=step)
                return trial.should_prune()

            logger.info("tpe: trial %d (%s)", index, plan)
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
                study.tell(trial, value if math.isfinite(value) else -1e30)
            _record(run_dir, study, cfg)
    return _result(run_dir, study)


def _rows(study) -> list[dict[str, Any]]:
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


def _record(run_dir: RunDirectory, study, cfg: SEARLConfig) -> None:
    """Rewrite trials.csv, the fair curve (progress.csv) and best_agent.pt from the finished trials."""
    rows = _rows(study)
    _write_csv(run_dir.trials_csv, TPE_FIELDS, rows)
    best = _best(rows)
    if best is None:
        return
    before = sum(r["interactions"] for r in rows if r["trial"] < best["trial"])
    total = sum(r["interactions"] for r in rows)
    write_best_trial(run_dir, best["trial"], lambda interactions: before + interactions, end=total)


def _result(run_dir: RunDirectory, study) -> RunResult:
    rows = _rows(study)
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
