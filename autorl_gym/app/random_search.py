"""Random search (``--method random-search``): ``trials`` configurations, each one agent trained alone.

Each trial's configuration is drawn from the paper's appendix-D random-search space
(:data:`~autorl_gym.search_space.RANDOM_SEARCH_SPACE`; for DQN appendix I's, with a CNN torso on pixels) and
trained with fixed hyperparameters for ``budget // trials`` interactions: it is a ``method="single"`` run of its
own, on the same agent code, evaluation and interaction counting as SEARL. The run directory holds::

    config.yaml        the method's config (budget: all trials together)
    trials/trial_000/  one complete run directory per trial (config, logs, checkpoints, best_agent.pt)
    trials.csv         one line per finished trial: its configuration, training return and test returns
    progress.csv       the fair-evaluation curve: the best trial's rows, ``interactions`` multiplied by ``trials``
    best_agent.pt      the best trial's best validated agent

The best trial is the one with the best *training* performance (the paper's choice): the mean fitness of the
last tenth of its generations (noisy training episodes, never the test episodes). Its validated noise-free
return (``elite_test_return``, fresh seeds, not counted as interactions) is what ``progress.csv`` shows, against
its interactions times the number of trials (the paper's fair protocol). ``progress.csv``, ``trials.csv`` and
``best_agent.pt`` are rewritten atomically after every trial, so a resume continues with the unfinished trial.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.algorithms import TaskSpec, resolve_algorithm
from autorl_gym.app.run_directory import CSV_FIELDS, RunDirectory, RunFileError, RunResult, open_log
from autorl_gym.checkpoint import atomic_write
from autorl_gym.coercion import rounded, shown
from autorl_gym.config import SEARLConfig
from autorl_gym.search_space import SEARCHED_RATES, other_learning_rates, sample_cnn, sample_hyperparameters

logger = logging.getLogger(__name__)

TRIAL_FIELDS = (
    "trial",
    "seed",
    "hidden_sizes",
    "activation",
    "actor_lr",
    "critic_lr",
    "generations",
    "interactions",
    "training_return",
    "final_test_return",
    "best_test_return",
)
FAIR_FIELDS = (*CSV_FIELDS, "trial", "trial_interactions")


def trial_fields(other_rates: tuple[str, ...], fields: tuple[str, ...] = TRIAL_FIELDS) -> tuple[str, ...]:
    """The columns of ``trials.csv`` (``fields``) with the algorithm's other learning rates after ``critic_lr``
    (SAC's ``alpha_lr``; TD3's and DQN's columns stay :data:`TRIAL_FIELDS`)."""
    at = fields.index("critic_lr") + 1
    return (*fields[:at], *other_rates, *fields[at:])


def trial_plan(cfg: SEARLConfig) -> list[dict[str, Any]]:
    """Every trial's seed and hyperparameters, drawn up front from the run's seed (so trial k never depends on
    how the others went)."""
    rng = np.random.default_rng([cfg.experiment.seed, 0x52534541])  # a stream of its own ("RSEA")
    spec = TaskSpec.probe(cfg.run.task)
    algorithm = resolve_algorithm(cfg.run.algorithm, spec.task, spec.action_space)
    other_rates = other_learning_rates(algorithm.learning_rates)  # every rate SEARL's operator mutates
    plan = []
    for index in range(cfg.experiment.trials):  # the algorithm's space (and a torso on pixels)
        hyperparameters = sample_hyperparameters(algorithm.random_search_space, rng, cfg, other_rates)
        if spec.pixels:
            hyperparameters.update(sample_cnn(algorithm.cnn_search_space, rng, cfg))
        plan.append({"trial": index, "seed": int(rng.integers(2**31)), **hyperparameters})
    return plan


def trial_config(cfg: SEARLConfig, trial: dict[str, Any], out: Path, budget: int | None = None) -> SEARLConfig:
    """The ``method="single"`` config of one trial: the search's settings with the trial's hyperparameters, seed,
    share of the budget (``budget``, else ``budget / trials``) and directory (every other setting as the search's,
    no preset applied over them). An other learning rate of the trial (``alpha_lr``) is the start value of the
    config field of its name (``sac.alpha_lr``)."""
    data = cfg.to_dict()
    data["experiment"].update(method="single", seed=trial["seed"], out=str(out), trials=1)
    data["run"]["budget"] = budget if budget is not None else cfg.run.budget // cfg.experiment.trials
    names = ("hidden_sizes", "activation", "actor_lr", "critic_lr", "cnn_channels", "cnn_kernels", "cnn_strides")
    data["population"].update({k: trial[k] for k in names if k in trial})
    sections = SEARLConfig.field_sections()
    for name in other_rates_of(trial):
        data[sections[name]][name] = trial[name]
    return SEARLConfig.from_dict(data)


def other_rates_of(trial: dict[str, Any]) -> list[str]:
    """The learning rates a trial (a plan's, or a ``trials.csv`` line) holds beyond actor's and critic's."""
    return [k for k in trial if k.endswith("_lr") and k not in SEARCHED_RATES and not _missing(trial[k])]


def _missing(value: Any) -> bool:
    return isinstance(value, float) and math.isnan(value)


def training_return(rows: list[dict[str, Any]]) -> float:
    """A trial's training performance: the mean fitness over the last tenth of its generations (at least one;
    the start evaluation only if there is nothing else)."""
    trained = [r for r in rows if r["generation"] > 0] or rows
    last = trained[-max(1, math.ceil(len(trained) / 10)) :]
    values = [r["best_fitness"] for r in last if math.isfinite(r["best_fitness"])]
    return float(np.mean(values)) if values else -math.inf


def _write_csv(path: Path, fields: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    def write(f) -> None:
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        f.write(text.getvalue().encode("utf-8"))

    atomic_write(path, write)


def read_trials(run_dir: RunDirectory) -> list[dict[str, Any]]:
    """The finished trials of ``trials.csv`` (numbers as numbers, ``hidden_sizes`` as a list; a learning rate
    column of another algorithm, ``alpha_lr``, where the file has it)."""
    return [trial for _, trial in read_trial_lines(run_dir)]


def read_trial_lines(run_dir: RunDirectory) -> list[tuple[int, dict[str, Any]]]:
    """:func:`read_trials` with the line of ``trials.csv`` each trial is on (for errors that name it)."""
    if not run_dir.trials_csv.exists():
        return []
    with open_log(run_dir.trials_csv) as f:
        rows = list(csv.DictReader(f))
    out = []
    for line, row in enumerate(rows, start=2):
        if None in row.values() or not (row.get("trial") or "").isdigit():
            continue  # a torn line
        try:
            parsed: dict[str, Any] = {"hidden_sizes": json.loads(row["hidden_sizes"]), "activation": row["activation"]}
            for key in ("trial", "seed", "generations", "interactions"):
                parsed[key] = int(row[key])
            others = [k for k in row if k.endswith("_lr") and k not in SEARCHED_RATES]  # SAC's alpha_lr
            for key in (*SEARCHED_RATES, *others, "training_return", "final_test_return", "best_test_return"):
                parsed[key] = float(row[key]) if row[key] else math.nan
        except (KeyError, TypeError, ValueError) as exc:  # a missing column, a value that is not a number
            raise RunFileError(f"{str(run_dir.trials_csv)!r} line {line}: {shown(str(exc))}") from None
        out.append((line, parsed))
    return out


def trial_limit(cfg: SEARLConfig) -> int:
    """The most interactions (and generations) a finished trial of a search of ``cfg`` can record: a trial ends with
    its last whole generation, so up to twice its share plus ten first evaluations (random search and TPE)."""
    return 2 * (cfg.run.budget // cfg.experiment.trials) + cfg.run.min_eval_steps * 10


def is_return(value: float) -> bool:
    """Whether a trial's recorded return can be one: a number of at most 1e15, ``-inf`` (no finite fitness) or
    ``nan`` (none)."""
    return math.isnan(value) or value == -math.inf or abs(value) <= 1e15


def check_trials(
    run_dir: RunDirectory, finished: list[tuple[int, dict[str, Any]]], plan: list[dict[str, Any]], cfg
) -> None:
    """Every line of ``trials.csv`` (``finished``: :func:`read_trial_lines`) against the search's plan, as every
    other run file is checked: a trial of the plan, once, with the plan's seed and hyperparameters, at least one
    generation and its whole share of the budget (a trial runs until its share is spent: nothing stops one early)
    and at most that plus one generation, a training return that is a number (``-inf``: no finite fitness in its
    last generations; never ``nan``, which :func:`training_return` never gives), finite test returns (or none).
    One ``RunFileError`` names the file and the first bad line; a phantom trial, a ``nan`` or a huge return
    would otherwise decide which trial is "best"."""
    share = cfg.run.budget // cfg.experiment.trials
    limit = trial_limit(cfg)
    seen: set[int] = set()
    for line, trial in finished:
        where = f"{str(run_dir.trials_csv)!r} line {line}: trial {trial['trial']}"
        if not 0 <= trial["trial"] < len(plan) or trial["trial"] in seen:
            raise RunFileError(f"{where} is not one of the plan's trials 0..{len(plan) - 1}, or is there twice")
        seen.add(trial["trial"])
        planned = plan[trial["trial"]]
        others = other_rates_of(planned)
        rates = (*SEARCHED_RATES, *others)
        lost = [k for k in others if _missing(trial.get(k, math.nan))]
        if lost:
            raise RunFileError(
                f"{where} has no {lost[0]}: the search began before random search drew it, and cannot be resumed; "
                "start it again in a new directory"
            )
        same = (
            trial["seed"] == planned["seed"]
            and all(trial[k] == planned[k] for k in ("hidden_sizes", "activation"))
            and all(math.isclose(trial[k], planned[k], rel_tol=1e-9) for k in rates)
        )
        if not same:
            raise RunFileError(f"{where} has other hyperparameters or another seed than the search's plan")
        if not (share <= trial["interactions"] <= limit and 1 <= trial["generations"] <= limit):
            raise RunFileError(
                f"{where} spent {trial['interactions']:,} interactions in {trial['generations']:,} generations, its "
                f"share is {share:,} (a finished trial spends it whole, in at least one generation)"
            )
        if math.isnan(trial["training_return"]):
            raise RunFileError(
                f"{where} has training_return nan: a finished trial's is a number (-inf: no finite fitness)"
            )
        for key in ("training_return", "final_test_return", "best_test_return"):
            if not is_return(trial[key]):
                raise RunFileError(f"{where} has {key} {trial[key]!r}: not a return")


def run_random_search(
    cfg: SEARLConfig,
    run_trial: Callable[..., RunResult],
    resume: bool = False,
    allow_imports: bool = False,
    **resume_overrides: Any,
) -> RunResult:
    """Run (or continue) a random search until every trial has spent its share of the budget.

    :param cfg: a ``method="random-search"`` config; ``experiment.out`` is needed (the trials live there).
    :param run_trial: runs one trial's single-agent config (:func:`autorl_gym.app.runner.run_experiment`), as
        ``run_trial(trial_cfg, resume=..., allow_imports=...)``.
    :param resume: continue the search in ``experiment.out``.
    :param allow_imports: on ``resume``, the trials' ``module:Env`` task ids may import their module.
    :param resume_overrides: not supported (each trial's budget is fixed by the search's); refused if given.
    """
    exp = cfg.experiment
    if exp.out is None:
        raise ValueError("method='random-search' needs a run directory (experiment.out): every trial is kept there")
    if resume_overrides:
        raise ValueError(
            f"a random search cannot be resumed with {sorted(resume_overrides)}: each trial's budget is "
            f"budget / trials, fixed when the search started"
        )
    run_dir = RunDirectory(exp.out)
    plan = trial_plan(cfg)
    configs = [trial_config(cfg, trial, run_dir.trial(trial["trial"]).path) for trial in plan]  # validate all first
    if not resume:
        run_dir.check_new_run()
    with run_dir.locked():
        if not resume:
            run_dir.prepare_new_run()
            cfg.to_yaml(run_dir.config)
        lines = read_trial_lines(run_dir)
        check_trials(run_dir, lines, plan, cfg)
        finished = {t["trial"]: t for _, t in lines}
        for trial, trial_cfg in zip(plan, configs):
            if trial["trial"] in finished:
                continue
            trial_dir = run_dir.trial(trial["trial"])
            logger.info("random search: trial %d of %d: %s", trial["trial"] + 1, len(plan), rounded(trial))
            result = run_trial(
                trial_cfg, resume=trial_dir.path.is_dir() and trial_dir.has_run(), allow_imports=allow_imports
            )
            finished[trial["trial"]] = {
                **trial,
                "generations": result.generations,
                "interactions": result.interactions,
                "training_return": training_return(trial_dir.read_progress()),
                "final_test_return": result.elite_test_return,
                "best_test_return": result.best_test_return,
            }
            _record(run_dir, finished, exp.trials)
    best = _best(finished)
    return RunResult(
        generations=sum(t["generations"] for t in finished.values()),
        interactions=sum(t["interactions"] for t in finished.values()),
        best_fitness=best["training_return"],
        elite_test_return=best["final_test_return"],
        best_test_return=best["best_test_return"],
        out=run_dir.path,
    )


def _best(finished: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """The trial with the best training return (the first on ties)."""
    ranked = sorted(finished.values(), key=lambda t: (-_rankable(t["training_return"]), t["trial"]))
    return ranked[0]


def _rankable(value: float) -> float:
    return value if math.isfinite(value) else -math.inf


def write_best_trial(run_dir: RunDirectory, trial: int, fair_x: Callable[[int], int], end: int | None = None) -> None:
    """The search's ``progress.csv`` (the best trial's rows, ``interactions`` put on the search's fair x-axis by
    ``fair_x``; with ``end``, one last row there, where the search went on past the trial) and ``best_agent.pt``
    (the best trial's), each written atomically."""
    best_dir = run_dir.trial(trial)
    fair = [
        {**row, "interactions": fair_x(int(row["interactions"])), "trial": trial,
         "trial_interactions": int(row["interactions"])}
        for row in best_dir.read_progress()
    ]  # fmt: skip
    if end is not None and fair and end > fair[-1]["interactions"]:
        fair.append({**fair[-1], "interactions": end})  # the search went on; its best stood
    for row in fair:  # read back as floats: integers again
        for key in ("generation", "elite_id"):
            row[key] = int(row[key]) if math.isfinite(row[key]) else ""
    _write_csv(run_dir.progress, FAIR_FIELDS, fair)
    if best_dir.best_agent.exists():
        data = best_dir.best_agent.read_bytes()
        atomic_write(run_dir.best_agent, lambda f: f.write(data))


def _record(run_dir: RunDirectory, finished: dict[int, dict[str, Any]], trials: int) -> None:
    """Rewrite trials.csv, the fair curve (progress.csv) and best_agent.pt from the finished trials."""
    rows = [{**t, "hidden_sizes": json.dumps(list(t["hidden_sizes"]))} for _, t in sorted(finished.items())]
    _write_csv(run_dir.trials_csv, trial_fields(tuple(other_rates_of(rows[0]))), rows)
    best = _best(finished)
    write_best_trial(run_dir, best["trial"], lambda interactions: interactions * trials)
    logger.info(
        "random search: %d of %d trials done; best so far trial %d (training return %.2f)",
        len(finished),
        trials,
        best["trial"],
        best["training_return"],
    )
