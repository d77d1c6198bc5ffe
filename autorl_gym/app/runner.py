"""Drive a whole SEARL run: controller, run directory, checkpoints, logs and progress.

:func:`run_experiment` is what ``autorl-gym run`` and ``autorl-gym resume``
call. A run directory holds::

    config.yaml        the resolved config (round-trips exactly)
    progress.csv       one row per generation (interactions, fitness stats, elite test return, phase times)
    lineage.jsonl      one line per member per generation (id, parent, operator + argument, hyperparameters, fitness)
    checkpoints/       gen_000012.pt ... the newest ``keep_checkpoints`` (atomic, weights_only-safe)
    tensorboard/       scalars, if ``tensorboard`` is on

A generation is logged first and checkpointed second; a resume starts from
the newest checkpoint that loads and drops log lines of later generations, so
a run killed at any moment continues as the same run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from autorl_gym.app.run_directory import (  # noqa: F401 - re-exported: the run directory's API
    BEST_AGENT,
    CSV_FIELDS,
    RunDirectory,
    RunResult,
    load_best_agent,
    save_best_agent,
)
from autorl_gym.checkpoint import CheckpointError, ImportRefusedError
from autorl_gym.coercion import bounded, rounded, shown
from autorl_gym.config import SEARLConfig
from autorl_gym.elite import EliteValidator
from autorl_gym.env import SEARLEnv
from autorl_gym.evaluation import refuse_imports
from autorl_gym.searl import fitness_summary

logger = logging.getLogger(__name__)


def make_controller(exp, env: SEARLEnv):
    """The controller ``exp`` (an ``ExperimentConfig``) names, built by :func:`agents.make_controller`.

    :param exp: the run's ``ExperimentConfig`` (``controller``, ``seed``, ``controller_path``, ``operators``).
    :param env: the meta-environment the controller steps.
    """
    from agents import make_controller as build  # the application layer; autorl_gym's parts never need agents

    return build(exp.controller, env, seed=exp.seed, learned=exp.controller_path, operators=exp.operators)


def check_controller_fits(cfg) -> None:
    """One ``ValueError`` before anything is written where the controller cannot act on the run's meta-env: one
    that names operators' arguments (``agents.ARGUMENT_CONTROLLERS``: ``pb2``, ``ppo``; a saved learned controller
    trained with them) without ``argument_actions``; one ``ImportError`` where its extra is missing.

    :param cfg: the run's config.
    """
    from agents import ARGUMENT_CONTROLLERS, needs_argument_actions, require_controller_extra
    from agents.base import argument_actions_needed

    name = cfg.experiment.controller
    require_controller_extra(name, cfg.experiment.controller_path)
    if cfg.run.argument_actions or not needs_argument_actions(name, cfg.experiment.controller_path):
        return
    if name in ARGUMENT_CONTROLLERS:
        raise ValueError(argument_actions_needed(name))
    raise ValueError(
        f"the learned controller {cfg.experiment.controller_path or 'packaged'!s} names the operators' arguments: "
        "the meta-env needs argument_actions=True (CLI: --argument-actions)"
    )


def controller_state(policy: Any) -> Any:
    """A controller's ``state_dict()`` (plain data), or None for a stateless one.

    :param policy: a controller.
    """
    return policy.state_dict() if hasattr(policy, "state_dict") else None


def load_controller_state(policy: Any, state: Any) -> None:
    """Give a controller back the state :func:`controller_state` read (nothing for a stateless one).

    :param policy: a controller.
    :param state: what :func:`controller_state` returned (``None``: nothing to load).
    """
    if state is not None and hasattr(policy, "load_state_dict"):
        policy.load_state_dict(state)


def load_latest(
    run_dir: RunDirectory,
    allow_imports: bool = False,
    check: Callable[[SEARLEnv], Any] | None = None,
    **overrides: Any,
) -> tuple[SEARLEnv, Path]:
    """The newest checkpoint of ``run_dir`` that loads; damaged ones are skipped with a warning. ``allow_imports``:
    a ``module:Env`` task id in it may import its module (``SEARLEnv.load``; only for a run you trust). ``check``:
    called with each loaded env; a ``CheckpointError`` it raises skips that checkpoint as damaged (a resume's
    :func:`check_resumable`).

    :param run_dir: the run directory.
    :param allow_imports: let a ``module:Env`` task id of a checkpoint import its module.
    :param check: called with each loaded env; a ``CheckpointError`` from it skips that checkpoint.
    :param overrides: settings of :attr:`SEARLEnv.RESUMABLE_OVERRIDES <autorl_gym.env.SEARLEnv.RESUMABLE_OVERRIDES>` to
        change.
    :return: the env and the checkpoint it was loaded from.
    :raises CheckpointError: no checkpoint loads.
    :raises ImportRefusedError: the run's task would import a module and ``allow_imports`` is off.
    """
    errors = []
    for path in run_dir.checkpoint_files():
        try:
            env = SEARLEnv.load(path, allow_imports=allow_imports, **overrides)
        except ImportRefusedError:  # not damage: every checkpoint of the run names the same task
            raise
        except CheckpointError as exc:
            logger.warning("skipping checkpoint %s: %s", path, exc)
            errors.append(f"{path.name}: {exc}")
            continue
        try:
            if check is not None:
                check(env)
            return env, path
        except CheckpointError as exc:
            env.close()
            exc = CheckpointError(f"checkpoint {str(path)!r} is malformed: {exc}")
            logger.warning("skipping checkpoint %s: %s", path, exc)
            errors.append(f"{path.name}: {exc}")
        except BaseException:
            env.close()
            raise
    detail = "; ".join(errors) if errors else "there are none"
    raise CheckpointError(f"no usable checkpoint in {str(run_dir.checkpoints)!r}: {detail}")


def check_resumable(env: SEARLEnv) -> dict[str, Any]:
    """What a resume reads of a checkpoint's ``extra`` (the run's record of its generation), checked: its ``info``
    names the generation and interactions the run itself is at, with that generation's records and selection, and
    the wall time, best validated return and controller state are of their kinds. One ``CheckpointError`` (which
    :func:`load_latest` takes as damage: the previous checkpoint is used) naming the first bad entry.

    :param env: a run loaded from a checkpoint (:meth:`SEARLEnv.load <autorl_gym.env.SEARLEnv.load>`).
    :return: the checkpoint's ``extra``.
    """
    extra = env.checkpoint_extra
    info = extra.get("info") if isinstance(extra, dict) else None
    searl = env.searl
    if not isinstance(info, dict) or searl is None:
        raise CheckpointError(f"its extra {shown(extra, 80)} holds no record of the run's generation ('info')")
    at = {"generation": searl.generation_count, "interactions": searl.interactions}
    for key, value in at.items():
        if info.get(key) != value or isinstance(info.get(key), bool):
            raise CheckpointError(f"its info {key} {shown(info.get(key), 80)} is not the run's own ({value})")
    records, selected = info.get("records"), info.get("selected")
    if not isinstance(records, list) or not all(
        isinstance(r, dict) and isinstance(r.get("fitness"), (int, float)) and not isinstance(r.get("fitness"), bool)
        for r in records
    ):
        raise CheckpointError(f"its info records {shown(records, 80)} are not the generation's member records")
    if not isinstance(selected, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in selected):
        raise CheckpointError(f"its info selected {shown(selected, 80)} is not a list of slots")
    for key in ("wall_time", "best_test_return"):
        value = extra.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise CheckpointError(f"its {key} {shown(value, 80)} is not a number")
    if not isinstance(extra.get("controller"), (dict, type(None))):
        raise CheckpointError(f"its controller state {shown(extra.get('controller'), 80)} is not a mapping")
    return extra


def run_experiment(
    cfg: SEARLConfig,
    resume: bool = False,
    allow_imports: bool = False,
    on_generation: Callable[[dict[str, Any]], bool] | None = None,
    *,
    progress_label: str | None = None,
    **resume_overrides: Any,
) -> RunResult:
    """Run (or, with ``resume``, continue) the experiment ``cfg`` describes until its budget is spent.

    Everything (task, device, sizes, controller) is validated before anything is written, and the
    run directory is locked for the whole run: a second process on it gets one error naming the holder.

    :param cfg: the whole run's config; ``cfg.experiment.out`` is the run directory (or None).
    :param resume: continue from the newest usable checkpoint in ``cfg.experiment.out``.
    :param allow_imports: on ``resume``, a ``module:Env`` task id read from the run's files (its config, its
        checkpoints) may import its module; refused otherwise (a run directory's files are data).
    :param on_generation: called with each generation's ``progress.csv`` row once it is logged (and
        checkpointed); a true return stops the run there (``RunResult.stopped``: a pruned trial of ``tpe``).
    :param progress_label: the progress bar's label; default: the method, the task and the run directory's name
        (a search's trials: the search and the trial, ``"tpe trial 3 Pendulum-v1"``).
    :param resume_overrides: settings a resume may change (``SEARLEnv.RESUMABLE_OVERRIDES``, e.g. a larger budget).
    """
    exp = cfg.experiment
    if resume:
        refuse_imports([cfg.run.task, *cfg.run.task_pool], "the run's config", allow_imports)
    check_controller_fits(cfg)
    if exp.method == "random-search":  # trials of single agents, each a run of its own
        from autorl_gym.app.random_search import run_random_search

        return run_random_search(cfg, _trial_runner(exp.method), resume, allow_imports, **resume_overrides)
    if exp.method == "tpe":  # the same, trials drawn by Optuna's TPE and stopped by its pruner
        from autorl_gym.app.tpe import run_tpe

        return run_tpe(cfg, _trial_runner(exp.method), resume, allow_imports, **resume_overrides)
    run_dir = RunDirectory(exp.out) if exp.out is not None else None
    if resume and run_dir is None:
        raise ValueError("resume needs a run directory (experiment.out)")
    fresh = None
    if not resume:
        env = SEARLEnv(cfg)  # validates everything, resolves trainer="auto"
        fresh = env, make_controller(exp, env)
        if run_dir is not None:
            run_dir.check_new_run()  # before the lock file is written, too
    with run_dir.locked() if run_dir is not None else contextlib.nullcontext():
        return _run(cfg, run_dir, fresh, resume_overrides, allow_imports, on_generation, progress_label)


def _trial_runner(search: str) -> Callable[..., RunResult]:
    """:func:`run_experiment` for the trials of a ``search`` (``"tpe"``, ``"random-search"``): a trial's config is
    a ``method="single"`` run in the search's ``trials/trial_003``, and its progress bar says which search and
    trial it is (``"tpe trial 3 Pendulum-v1"``), not ``"single"``."""

    def run_trial(trial_cfg: SEARLConfig, **kwargs: Any) -> RunResult:
        name = Path(trial_cfg.experiment.out).name
        number = re.fullmatch(r"trial_(\d+)", name)
        label = f"{search} trial {int(number[1]) if number else name} {trial_cfg.run.task}"
        return run_experiment(trial_cfg, progress_label=label, **kwargs)

    return run_trial


def _tell(text: str) -> None:
    """One line for the person at the terminal, on stderr with the progress bar (which it keeps intact)."""
    tqdm.write(text, file=sys.stderr)


def _run(
    cfg: SEARLConfig,
    run_dir: RunDirectory | None,
    fresh,
    resume_overrides: dict[str, Any],
    allow_imports: bool,
    on_generation: Callable[[dict[str, Any]], bool] | None = None,
    progress_label: str | None = None,
) -> RunResult:
    """The body of :func:`run_experiment`, with the run directory locked: ``fresh`` is the (env, controller)
    of a new run, ``None`` to resume."""
    exp = cfg.experiment
    resume = fresh is None
    start = time.perf_counter()
    if resume:
        run_dir.remove_temporary_files()
        restored: dict[str, Any] = {}

        def resumable(env: SEARLEnv) -> None:  # a damaged extra or controller state: the previous checkpoint
            extra = check_resumable(env)
            policy = make_controller(exp, env)
            try:
                load_controller_state(policy, extra.get("controller"))
            except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
                raise CheckpointError(
                    f"its state of the {exp.controller!r} controller does not load: {type(exc).__name__}: "
                    f"{bounded(str(exc), 200)}"
                ) from None
            restored.update(extra=extra, policy=policy)

        env, path = load_latest(run_dir, allow_imports, resumable, **resume_overrides)
        extra, policy = restored["extra"], restored["policy"]
        obs, info = env.current_observation(), extra["info"]
        run_dir.truncate_logs(info["generation"])
        wall_offset = float(extra.get("wall_time", 0.0))
        best_test = float(extra.get("best_test_return", -math.inf))
        where = f"generation {info['generation']} ({info['interactions']:,} interactions)"
        if env.terminated:  # said whatever the verbosity: the command did nothing
            _tell(
                f"{run_dir.path} is finished at {where}: its budget of {env.config.run.budget:,} interactions is "
                f"spent, nothing to do; resume with a larger --budget to extend it"
            )
        elif exp.verbosity != "quiet":
            _tell(f"resumed {run_dir.path} at {where} from {path}; budget {env.config.run.budget:,}")
    else:
        env, policy = fresh
        if run_dir is not None:
            run_dir.prepare_new_run()
            env.config.to_yaml(run_dir.config)
        obs, info = env.reset(seed=exp.seed)
        wall_offset = 0.0
        best_test = -math.inf
    validator = EliteValidator(env.task, exp.test_episodes, exp.seed, exp.test_every, best_test)
    logs = _logs(cfg, run_dir)
    # against the budget the run has now (a resume may have raised it); a finished run draws none, it only says so
    bar = _progress_bar(
        cfg, env.config.run.budget, info["interactions"], exp.verbosity == "quiet" or env.terminated, progress_label
    )
    env.searl.on_phase = bar.on_phase
    last_test = last_std = math.nan
    if resume:  # what the run last logged stands until it logs again (a finished run: its final result)
        validated = [r for r in run_dir.read_progress() if math.isfinite(r["elite_test_return"])]
        if validated:
            last_test, last_std = validated[-1]["elite_test_return"], validated[-1]["elite_test_std"]

    def record(info: dict[str, Any]) -> None:
        nonlocal last_test, last_std, best_test
        generation = info["generation"]
        t0 = time.perf_counter()
        elite = env.searl.population[0]
        last_test = last_std = math.nan  # a generation without validation says so (best_test_return carries on)
        validation = validator(elite, generation, env.terminated)
        if validation is not None:
            last_test, last_std = validation.mean, validation.std
            if run_dir is not None and validation.improved:
                save_best_agent(run_dir.best_agent, env, elite, generation, info["interactions"], validation.returns)
            best_test = validator.best_return
        best, mean, median = fitness_summary(info["records"])
        timings = env.last_timings
        row = {
            "generation": generation,
            "interactions": info["interactions"],
            "best_fitness": best,
            "mean_fitness": mean,
            "median_fitness": median,
            "elite_id": elite.id,
            "elite_test_return": last_test,
            "elite_test_std": last_std,
            "best_test_return": best_test if math.isfinite(best_test) else math.nan,
            **{f"time_{k}": round(timings.get(k, 0.0), 4) for k in ("mutate", "train", "evaluate", "select")},
            "time_test": round(time.perf_counter() - t0, 4),
            "wall_time": round(wall_offset + time.perf_counter() - start, 3),
            "trainer": env.trainer_backend,
        }
        if run_dir is not None:
            run_dir.append_progress(row)
            run_dir.append_lineage(generation, info["records"])
            every = exp.checkpoint_every
            if every and (generation % every == 0 or env.terminated):
                extra = {
                    "controller": controller_state(policy),
                    "info": info,
                    "wall_time": row["wall_time"],
                    "best_test_return": best_test,
                }
                env.save(run_dir.checkpoint_path(generation), include_replay=exp.save_replay, extra=extra)
                run_dir.prune(exp.keep_checkpoints)
        for log in logs:
            log.log(row, env.searl.population, info["interactions"])
        if exp.verbosity == "verbose":
            logger.info(
                "generation %d: %s",
                generation,
                rounded({k: row[k] for k in ("interactions", "best_fitness", "elite_test_return")}, digits=6),
            )
        bar.advance(info["interactions"], generation, best, last_test)
        return on_generation is not None and bool(on_generation(row))

    stopped = False
    terminated = env.terminated
    try:
        if not resume:
            stopped = record(info)
        while not terminated and not stopped:
            obs, _, terminated, _, info = env.step(policy(obs, info))
            stopped = record(info)
    finally:
        bar.close()
        for log in logs:
            log.close()
        validator.close()
    best, _, _ = fitness_summary(info["records"])
    result = RunResult(
        generations=info["generation"],
        interactions=info["interactions"],
        best_fitness=best,
        elite_test_return=last_test,
        best_test_return=best_test,
        out=run_dir.path if run_dir else None,
        stopped=stopped and not terminated,
    )
    env.close()
    return result


def _progress_bar(cfg: SEARLConfig, budget: int, initial: int, disable: bool, label: str | None = None) -> RunProgress:
    out = cfg.experiment.out
    default = f"{cfg.experiment.method} {cfg.run.task}" + (f" {Path(out).name}" if out else "")
    return RunProgress(budget, initial, label or default, disable)


class RecentRate:
    """Interactions per second over the last ``window`` generations: the rate the progress bar's ETA assumes.

    A run slows down as its networks grow (training costs grow with the networks' matrix products), so the whole
    run's average, or an average still weighted by its first generations (tqdm's smoothing), promises too early an
    end; the last few generations follow the growth. A generation still running that has already taken longer than the
    recent ones counts too (as one more generation of the last one's size), so a slow generation moves the ETA
    while it runs. It cannot foresee growth still to come: the ETA is what the remaining budget costs at the
    current size (docs/speed.md, "What growth costs").

    :param window: how many of the last generations count.
    :param clock: seconds, monotonic (``time.perf_counter``; a test passes its own).
    """

    def __init__(self, window: int = 5, clock: Callable[[], float] = time.perf_counter) -> None:
        if window < 1:
            raise ValueError(f"window={window}: at least one generation is needed")
        self.window = window
        self.clock = clock
        self.recent: tuple[tuple[int, float], ...] = ()
        """(interactions, seconds) of each of the last generations, oldest first (replaced whole: read by any
        thread)."""
        self.since = clock()

    def generation_done(self, interactions: int) -> None:
        """A generation ended now, having spent ``interactions`` (0: nothing to time, e.g. the start population).

        :param interactions: what the generation spent.
        """
        now = self.clock()
        if interactions > 0:
            self.recent = (*self.recent, (interactions, now - self.since))[-self.window :]
        self.since = now

    def __call__(self) -> float | None:
        """Interactions per second now; ``None`` before the first timed generation."""
        recent = self.recent
        if not recent:
            return None
        running = self.clock() - self.since
        interactions, seconds = sum(n for n, _ in recent), sum(t for _, t in recent)
        size = recent[-1][0]
        if running * interactions > seconds * size:  # longer than a recent generation of its size takes
            recent = (*recent, (size, running))[-self.window :]
            interactions, seconds = sum(n for n, _ in recent), sum(t for _, t in recent)
        return interactions / seconds if seconds > 0 else None


class _RecentRateBar(tqdm):
    """A tqdm bar whose rate, and so its ETA, is :class:`RecentRate`'s instead of tqdm's smoothed one."""

    recent_rate: RecentRate | None = None

    @property
    def format_dict(self):
        shown = super().format_dict
        if self.recent_rate is not None and not self.disable:
            shown = {**shown, "rate": self.recent_rate()}
        return shown


class RunProgress:
    """The progress bar of a run: interactions against the budget (100 % at the end, also where the last generation
    overshoots it), and, every second, the phase the run is in and how long it has taken, so that a long training
    phase is seen to move.

    :param budget: the run's interaction budget (the bar's total).
    :param initial: the interactions already spent (a resumed run's).
    :param desc: the bar's label.
    :param disable: show no bar (and start no ticking thread).
    :param clock: seconds, monotonic (``time.perf_counter``; a test passes its own).
    """

    TICK_S = 1.0

    def __init__(
        self, budget: int, initial: int, desc: str, disable: bool, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.rate = RecentRate(clock=clock)
        self.bar = _RecentRateBar(
            total=budget, initial=initial, unit="step", desc=desc, disable=disable, dynamic_ncols=True
        )
        self.bar.recent_rate = self.rate
        self.lock = threading.Lock()
        self.summary = ""
        self.phase: tuple[str, float] | None = None
        self.done = threading.Event()
        self.ticker = None
        if not disable:
            self.ticker = threading.Thread(target=self._tick, name="progress", daemon=True)
            self.ticker.start()

    @property
    def n(self) -> int:
        return self.bar.n

    def on_phase(self, phase: str) -> None:
        """SEARL entered ``phase`` (``"mutate"``, ``"train"``, ``"evaluate"``, ``"select"``).

        :param phase: the phase's name.
        """
        with self.lock:
            self.phase = (phase, time.perf_counter())
            self._show()

    def advance(self, interactions: int, generation: int, best: float, test: float) -> None:
        """A generation ended: move the bar to ``interactions`` and show its summary.

        :param interactions: the run's interactions now.
        :param generation: the generation just done.
        :param best: its best fitness.
        :param test: its elite's validated return (``nan``: not validated).
        """
        with self.lock:
            if interactions > self.bar.total:  # the last generation overshot: the bar ends at 100 %, not without one
                self.bar.total = interactions
            self.rate.generation_done(interactions - self.bar.n)
            self.bar.update(interactions - self.bar.n)
            self.summary = f"gen={generation}, best={best:.1f}, test={test:.1f}"
            self.phase = None
            self._show()

    def _show(self) -> None:
        text = self.summary
        if self.phase is not None:
            phase, since = self.phase
            text += f"{', ' if text else ''}{phase} {time.perf_counter() - since:.0f}s"
        self.bar.set_postfix_str(text, refresh=True)

    def _tick(self) -> None:
        while not self.done.wait(self.TICK_S):
            with self.lock:
                if self.phase is not None:
                    self._show()

    def close(self) -> None:
        self.done.set()
        if self.ticker is not None:
            self.ticker.join()
        self.bar.close()


def _logs(cfg: SEARLConfig, run_dir: RunDirectory | None) -> list:
    """The run's TensorBoard and Weights & Biases logs, as its config asks (only with a run directory)."""
    exp = cfg.experiment
    if run_dir is None:
        return []
    from autorl_gym.app.loggers import TensorBoardLog, WandbLog

    logs: list = []
    if exp.tensorboard:
        logs.append(TensorBoardLog(run_dir.own_folder("tensorboard")))
    if exp.wandb:
        logs.append(WandbLog(run_dir.path, run_dir.path.name, cfg.to_dict()))
    return logs
