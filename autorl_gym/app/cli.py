"""The ``autorl-gym`` command line: run, resume, plot, show, compare, evaluate, bench-controllers.

Every config field is an option of ``run`` (``population_size`` ->
``--population-size``), generated from the dataclasses in
:mod:`autorl_gym.config` by :mod:`autorl_gym.app.options`, so the CLI never falls out of step with them.
``run --help`` lists the common ones and names the other headings; ``run --help-all`` lists every one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import sys
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

import click
import cloup
import numpy as np

from autorl_gym import __version__
from autorl_gym.app.options import NONE, FoldedHelpCommand, config_options, config_reference
from autorl_gym.coercion import rounded
from autorl_gym.config import SEARLConfig


class OnceFilter(logging.Filter):
    """Lets each distinct warning (logger and message) through once: a message repeated for every member or
    generation says nothing new the second time."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[tuple[str, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.name, record.getMessage())
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


def _setup_logging(verbosity: str) -> None:
    level = {"quiet": logging.WARNING, "normal": logging.WARNING, "verbose": logging.INFO}[verbosity]
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, OnceFilter) for f in handler.filters):
            handler.addFilter(OnceFilter())


def _fail(exc: Exception) -> None:
    raise click.ClickException(f"{type(exc).__name__}: {exc}")


def _resolve_config(config_file: str | None, overrides: dict[str, Any]) -> SEARLConfig:
    """The YAML file (if any) with the options that were given on top; one clear error otherwise."""
    given = {k: (None if v == NONE else v) for k, v in overrides.items() if v is not None}
    try:
        return SEARLConfig.from_kwargs(SEARLConfig.from_yaml(config_file) if config_file else None, **given)
    except (TypeError, ValueError) as exc:
        _fail(exc)
        raise  # unreachable: _fail raises


_run_dirs_argument = click.argument(
    "run_dirs", metavar="RUN_DIR...", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False)
)
"""One or more run directories (``plot``, ``show``, ``compare``)."""


@cloup.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 120})
@cloup.version_option(__version__, "-V", "--version", prog_name="autorl-gym")
def main() -> None:
    """autorl-gym: SEARL as a Gymnasium meta-environment. Start with `autorl-gym run --help`."""


@main.command(cls=FoldedHelpCommand)
@cloup.option(
    "--config",
    "config_file",
    type=click.Path(exists=True, dir_okay=False),
    help="YAML config file; options override it.",
)
@config_options
def run(config_file: str | None, **overrides: Any) -> None:
    """Run SEARL until the interaction budget is spent, in a run directory (--out; by default a new one under
    runs/, named after the task, the method and the time). Without --config, --budget must be given: the default
    budget is the paper's scale (hours).

    \b
    Examples:
      autorl-gym run --task Pendulum-v1 --population-size 4 --budget 40000    # a few minutes on a laptop CPU
      autorl-gym run --task HalfCheetah-v5 --budget 2000000 --out runs/cheetah  # the paper's scale: most of a day
    """
    cfg = _resolve_config(config_file, overrides)
    if config_file is None and overrides.get("budget") is None:
        raise click.UsageError(default_budget_refusal(cfg))
    if cfg.experiment.out is None:
        from autorl_gym.app.run_directory import default_run_directory

        cfg = SEARLConfig.from_kwargs(cfg, out=str(default_run_directory(cfg)))
    _setup_logging(cfg.experiment.verbosity)
    from autorl_gym.app.runner import run_experiment

    click.echo(f"run directory: {cfg.experiment.out}")
    with _interrupt_hint(cfg.experiment.out):
        try:
            result = run_experiment(cfg)
        except (ImportError, OSError, RuntimeError, ValueError) as exc:  # filesystem errors are OSErrors
            _fail(exc)
    _report(result)


def default_budget_refusal(cfg: SEARLConfig) -> str:
    """Why ``run`` refuses to start without ``--budget`` (or ``--config``): the default budget, on the task, and
    what to pass instead."""
    budget, task = cfg.run.budget, cfg.run.task
    return (
        f"no --budget given: the default, {budget:,} interactions of {task}, is the paper's scale (hours); pass "
        f"--budget N, e.g. --budget 40000 to try it (minutes), or --budget {budget} to run it"
    )


@contextlib.contextmanager
def _interrupt_hint(out: str):
    """Ctrl-C ends a run with one line saying how to go on with it (exit status 130)."""
    try:
        yield
    except KeyboardInterrupt:
        click.echo(
            f"\ninterrupted: {out} keeps every generation up to its newest checkpoint; continue with "
            f"`autorl-gym resume {out}`",
            err=True,
        )
        sys.exit(130)


_allow_imports_option = click.option(
    "--allow-imports",
    is_flag=True,
    help="Let a task id of the form module:Env read from the run's files import its module (only for a run you "
    "trust; without it, reading a run directory runs no code).",
)
"""The one way to resume, show or evaluate a run started on a ``module:Env`` task (``resume``, ``show``,
``evaluate``)."""


@main.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--budget",
    type=click.IntRange(min=1),
    default=None,
    help="Raise the interaction budget to run longer than planned.",
)
@click.option("--verbosity", type=click.Choice(["quiet", "normal", "verbose"]), default=None)
@click.option("--device", default=None, help="Continue on another torch device (e.g. cpu for a run started on cuda).")
@_allow_imports_option
def resume(run_dir: str, budget: int | None, verbosity: str | None, device: str | None, allow_imports: bool) -> None:
    """Continue the run in RUN_DIR from its newest usable checkpoint."""
    from autorl_gym.app.runner import RunDirectory, run_experiment
    from autorl_gym.checkpoint import CheckpointError

    rd = RunDirectory(run_dir)
    try:
        cfg = SEARLConfig.from_yaml(str(rd.config))
        changes = {"out": run_dir}
        if verbosity:
            changes["verbosity"] = verbosity
        cfg = SEARLConfig.from_kwargs(cfg, **changes)
        _setup_logging(cfg.experiment.verbosity)
        overrides = {k: v for k, v in (("budget", budget), ("device", device)) if v is not None}
        with _interrupt_hint(run_dir):
            result = run_experiment(cfg, resume=True, allow_imports=allow_imports, **overrides)
    except (CheckpointError, ImportError, OSError, RuntimeError, TypeError, ValueError) as exc:
        _fail(exc)
    _report(result)


def _refuse_links(*run_dirs: str) -> None:
    """The read commands refuse the links ``resume`` refuses (:meth:`RunDirectory.check_links`), in each run
    directory and in the best trial a search shows: nothing is read through a link out of a run directory (one
    line)."""
    from autorl_gym.app.run_directory import RunDirectory, RunLinkError
    from autorl_gym.app.run_logs import agents_directory

    try:
        for run_dir in run_dirs:
            RunDirectory(run_dir).check_links()
            agents_directory(run_dir).check_links()
    except (RunLinkError, ValueError) as exc:  # ValueError: the search's progress.csv is not a log
        _fail(exc)


def _agents_directory(run_dir: str):
    """The run directory whose agents a command shows: ``run_dir`` itself, or a random search's best trial (said
    in one line)."""
    from autorl_gym.app.run_logs import agents_directory

    rd = agents_directory(run_dir)
    if Path(rd.path) != Path(run_dir):
        click.echo(f"a search of trials: its best trial, {rd.path}")
    return rd


@main.command()
@_run_dirs_argument
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Where to write the PNGs [default: RUN_DIR/plots; several runs: the first RUN_DIR's plots].",
)
def plot(run_dirs: tuple[str, ...], out_dir: str | None) -> None:
    """Write PNG plots of RUN_DIR: elite return, hyperparameter schedules, operator usage, lineage.

    With several RUN_DIRs, instead one figure, hyperparameters_runs.png: the actor lr, critic lr, hidden layers and
    total units of every member of every run over interactions, one colour per run (paper figures 4 and 8; a
    random search shows its best trial). Run plot on each RUN_DIR alone for its own plots.
    """
    from autorl_gym.app.plots import RUNS_HYPERPARAMETERS_FILE, plot_run, plot_runs_hyperparameters
    from autorl_gym.app.run_directory import RunDirectory, RunLinkError

    _refuse_links(*run_dirs)
    try:  # the default: the (first) run directory's own plots/, never through a link
        out = Path(out_dir) if out_dir is not None else RunDirectory(run_dirs[0]).own_folder("plots")
        if len(run_dirs) == 1:
            paths = plot_run(_agents_directory(run_dirs[0]), out)
            for path in paths:
                click.echo(str(path))
            return
        path = plot_runs_hyperparameters(list(run_dirs), out / RUNS_HYPERPARAMETERS_FILE)
    except (ImportError, OSError, RunLinkError, ValueError) as exc:  # OSError: e.g. a read-only directory
        _fail(exc)
    click.echo(str(path))


@main.command()
@_run_dirs_argument
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text (several runs: the list of rows).")
@_allow_imports_option
def show(run_dirs: tuple[str, ...], as_json: bool, allow_imports: bool) -> None:
    """Show the elite of RUN_DIR's newest checkpoint: hyperparameters, architecture and lineage.

    With several RUN_DIRs, a table of their final elites' architectures (paper table 4): one row per run (task,
    method label, generation, hidden sizes, layers, mean units per layer, actor activation, learning rates, last
    validated return; a random search shows its best trial), then mean +- std of layers and units per (task, label).
    """
    _refuse_links(*run_dirs)
    if len(run_dirs) > 1:
        _show_runs(run_dirs, as_json, allow_imports)
        return
    from autorl_gym.app.runner import load_best_agent, load_latest
    from autorl_gym.checkpoint import CheckpointError

    rd = _agents_directory(run_dirs[0])
    try:
        env, path = load_latest(rd, allow_imports)
    except CheckpointError as exc:
        _fail(exc)
    searl = env.searl
    elite = searl.population[0]
    measures_saturation = searl.algorithm.measures_saturation
    try:
        lineage = _ancestry(rd, elite.parent_id) if rd.lineage.exists() else []
    except (RuntimeError, ValueError) as exc:  # a lineage that is not a regular file, too large, or a link
        _fail(exc)
    summary = {
        "checkpoint": str(path),
        "task": env.task,
        "generation": searl.generation_count,
        "interactions": searl.interactions,
        "elite": {
            "id": elite.id,
            "parent_id": elite.parent_id,
            "fitness": elite.fitness,
            "age": elite.age,
            "saturation": elite.saturation,
            **elite.hyperparameters(),
        },
        "lineage": lineage,
        "best_agent": None,
    }
    env.close()
    if rd.best_agent.exists():
        try:
            _, meta = load_best_agent(rd.best_agent)
        except CheckpointError as exc:
            _fail(exc)
        summary["best_agent"] = meta
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    e = summary["elite"]
    click.echo(
        f"{summary['task']}: generation {summary['generation']}, {summary['interactions']:,} interactions ({path.name})"
    )
    click.echo(f"elite id {e['id']} (copy of {e['parent_id']}), fitness {e['fitness']:.2f}, trained {e['age']} phases")
    if measures_saturation:
        click.echo(f"  {saturation_text(e['saturation'])}")
    click.echo(f"  hidden sizes {e['hidden_sizes']}, activations {e['activation']}")
    click.echo(f"  {learning_rates_text(e)}")
    best = summary["best_agent"]
    if best is not None:
        click.echo(
            f"best validated agent: id {best['member_id']} of generation {best['generation']} "
            f"({best['interactions']:,} interactions): noise-free return {best['test_return']:.2f} "
            f"+- {best['test_std']:.2f} over {best['test_episodes']} episodes ({rd.best_agent.name})"
        )
        hp = best["hyperparameters"]
        click.echo(f"  hidden sizes {hp['hidden_sizes']}, {learning_rates_text(hp)}")
    click.echo("lineage (newest first):")
    for step in lineage:
        click.echo(
            f"  gen {step['generation']:4d}  id {step['id']:5d}  {step['operator']:<14} "
            f"{argument_text(step['argument'])}  fitness {step['fitness']:.2f}"
        )


SATURATION_MEANING = "share of its action outputs on replay states within 1 % of the action bounds"
"""What ``saturation`` measures (:meth:`autorl_gym.searl.SEARL.measure_saturation`), in words for ``show``."""


def saturation_text(saturation: float) -> str:
    """An actor's saturation as ``show`` prints it, with what it measures."""
    return f"actor saturation {saturation:.2f} ({SATURATION_MEANING})"


def argument_text(argument: Any) -> str:
    """A mutation's argument as JSON with its floats to 3 significant digits (``"new": 0.00096``, not
    ``0.0009599999999999999``)."""
    return json.dumps(rounded(argument))


def learning_rates_text(hyperparameters: dict[str, Any]) -> str:
    """A member's learning rates as ``show`` prints them: TD3 ``actor lr 0.001, critic lr 0.002``, DQN ``lr 0.001``."""
    rates = [(k, v) for k, v in hyperparameters.items() if k == "lr" or k.endswith("_lr")]
    return ", ".join(f"{k.replace('_', ' ')} {float(v):.3g}" for k, v in rates)


def _show_runs(run_dirs: tuple[str, ...], as_json: bool, allow_imports: bool) -> None:
    """The several-runs view of ``show``: a table of the final elites and a summary per (task, label)."""
    from autorl_gym.app.compare import CompareError
    from autorl_gym.app.elite_table import elite_architectures, format_elite_table

    try:
        rows = elite_architectures(run_dirs, allow_imports)
    except CompareError as exc:
        raise click.ClickException(str(exc)) from None
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    click.echo(format_elite_table(rows))


def _ancestry(rd, member_id: int | None) -> list[dict[str, Any]]:
    """Walk parent links from ``member_id`` back to generation 0 through lineage.jsonl (each id once: a
    damaged log with a parent cycle ends the walk instead of looping)."""
    by_id = {r["id"]: r for r in rd.read_lineage()}
    chain, seen = [], set()
    while member_id is not None and member_id in by_id and member_id not in seen:
        seen.add(member_id)
        r = by_id[member_id]
        chain.append({k: r.get(k) for k in ("generation", "id", "parent_id", "operator", "argument", "fitness")})
        member_id = r["parent_id"]
    return chain


@main.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--agent",
    type=click.Choice(["best", "elite"]),
    default="best",
    show_default=True,
    help="best: the best validated agent of the run (best_agent.pt); elite: the newest checkpoint's elite.",
)
@click.option(
    "--video",
    type=click.Path(file_okay=False),
    default=None,
    help="Record every episode as an MP4 in this folder (Gymnasium's RecordVideo; the video extra), where the task "
    "renders frames.",
)
@_allow_imports_option
def evaluate(run_dir: str, episodes: int, seed: int, agent: str, video: str | None, allow_imports: bool) -> None:
    """Test an agent of RUN_DIR without exploration noise; print mean and std of the returns."""
    from autorl_gym.app.runner import RunDirectory, load_best_agent, load_latest
    from autorl_gym.checkpoint import CheckpointError
    from autorl_gym.evaluation import check_agent_fits, make_task, refuse_imports, rollout

    _refuse_links(run_dir)
    rd = RunDirectory(run_dir)
    try:
        if agent == "best" and rd.best_agent.exists():
            tested, meta = load_best_agent(rd.best_agent)
            task_id = meta["task"]
            refuse_imports([task_id], repr(str(rd.best_agent)), allow_imports)  # before the task is made
            what = f"best validated agent (id {meta['member_id']}, generation {meta['generation']}, best_agent.pt)"
        else:
            if agent == "best":
                click.echo(f"{rd.best_agent.name} not found (validation off?): testing the newest elite instead")
            env, path = load_latest(_agents_directory(run_dir), allow_imports)
            tested, task_id = env.searl.population[0].agent, env.task
            what = f"elite id {env.searl.population[0].id} from {path.name}"
            env.close()
    except (CheckpointError, ValueError) as exc:
        _fail(exc)
    if video:
        headless_rendering()
    try:
        task = make_task(task_id, render_mode="rgb_array" if video else None)
        check_agent_fits(tested, task, task_id)
        if video:
            task = _recording(task, task_id, video)
    except (ImportError, ValueError) as exc:
        _fail(exc)
    result = rollout(tested, task, np.random.default_rng(seed), min_steps=0, noise=None, min_episodes=episodes)
    task.close()
    returns = np.array(result.returns)
    click.echo(
        f"{task_id}: {what}: return {returns.mean():.2f} +- {returns.std():.2f} "
        f"over {episodes} noise-free episodes (min {returns.min():.2f}, max {returns.max():.2f})"
    )
    if video:
        for path in sorted(Path(video).glob("*.mp4")):
            click.echo(str(path))


def headless_rendering(environ: MutableMapping[str, str] = os.environ, platform: str = sys.platform) -> None:
    """Let pygame render frames off-screen where no display can be opened (Linux or a BSD with neither ``DISPLAY``
    nor ``WAYLAND_DISPLAY``): SDL's ``dummy`` video and audio drivers, unless ``SDL_VIDEODRIVER`` or
    ``SDL_AUDIODRIVER`` is set already. Without them SDL probes for a display server and prints an
    ``XDG_RUNTIME_DIR`` error."""
    if platform in ("darwin", "win32", "cygwin") or environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return
    environ.setdefault("SDL_VIDEODRIVER", "dummy")
    environ.setdefault("SDL_AUDIODRIVER", "dummy")


def _recording(task, task_id: str, folder: str):
    """``task`` wrapped to record every episode into ``folder``; one clear error where it cannot."""
    import importlib.util

    if importlib.util.find_spec("moviepy") is None:
        raise ImportError("--video needs moviepy: pip install 'autorl-gym[video]'")
    if task.render_mode != "rgb_array":
        task.close()
        raise ValueError(f"task {task_id!r} does not render frames (render_mode='rgb_array'): no video to record")
    from gymnasium.wrappers import RecordVideo

    prefix = re.sub(r"[^A-Za-z0-9._-]+", "_", task_id)
    return RecordVideo(task, folder, episode_trigger=lambda episode: True, name_prefix=prefix, disable_logger=True)


def _png(ctx, param, value: str) -> str:
    if not value.lower().endswith(".png"):
        raise click.BadParameter(f"{value!r} must end with .png (the CSV is written next to it)")
    return value


@main.command()
@_run_dirs_argument
@click.option(
    "--out",
    required=True,
    type=click.Path(dir_okay=False),
    callback=_png,
    help="The figure to write (.png); its data goes to the .csv of the same name.",
)
@click.option(
    "--target",
    type=float,
    default=None,
    help="Also report, per line, the interactions at which the mean curve first reaches this return.",
)
def compare(run_dirs: tuple[str, ...], out: str, target: float | None) -> None:
    """Compare methods across run directories: the fair-evaluation figure (paper figure 2).

    Runs are grouped into lines by task and label: the method plus every setting that differs from the method's
    preset (run bookkeeping such as seed, out, budget and the validation schedule left out), e.g. "searl",
    "searl shared_replay=False", "pbt", "random-search trials=20". One subplot per task over all interactions the
    method spent (log scale): each seed's validated elite return (dashed), the mean over seeds (solid) and mean +-
    std (band) on a common grid, where a run counts from its first validated generation to its last row. Prints a
    table (runs, final return median [min..max], and with --target where the mean reaches it) and the written paths.

    Example: autorl-gym compare runs/searl_* runs/pbt_* runs/td3_* --out figures/pendulum.png --target -200
    """
    from autorl_gym.app.compare import CompareError, compare_runs

    _refuse_links(*run_dirs)
    try:
        png, csv_path, table = compare_runs(run_dirs, out, target)
    except CompareError as exc:
        raise click.ClickException(str(exc)) from None
    except (ImportError, OSError) as exc:
        _fail(exc)
    click.echo(table)
    click.echo(str(png))
    click.echo(str(csv_path))


BENCH_DEFAULT = ("noop", "uniform", "bandit", "pbt", "pb2", "learned", "ppo")


def _benchmark_versions() -> tuple[str, ...]:
    """The versions of ``autorl_gym.app.benchmark.BENCHMARKS`` (``agents``, which it imports, is imported as the CLI
    starts, for ``--controller``'s choices, already)."""
    from autorl_gym.app.benchmark import BENCHMARKS

    return tuple(BENCHMARKS)


def _bench_table(names: tuple[str, ...], allow_imports: bool) -> dict[str, Any]:
    """``{name: controller name or factory}``: a name of ``agents.CONTROLLERS``, or ``module:factory`` (imported
    only with ``--allow-imports``; named by its attribute); one ``BadParameter`` otherwise."""
    from agents import CONTROLLERS
    from autorl_gym.app.benchmark import load_factory

    unknown = [c for c in names if ":" not in c and c not in CONTROLLERS]
    if unknown:
        raise click.BadParameter(
            f"{unknown}: must be names of {list(CONTROLLERS)} or module:factory", param_hint="CONTROLLERS"
        )
    importing = [c for c in names if ":" in c]
    if importing and not allow_imports:
        raise click.BadParameter(
            f"{importing} would import a module: a controller given as module:factory runs only with --allow-imports "
            "(for code you trust)",
            param_hint="CONTROLLERS",
        )
    table: dict[str, Any] = {}
    for name in names:
        if ":" not in name:
            table[name] = name
            continue
        try:
            factory = load_factory(name)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="CONTROLLERS") from None
        key = name.rpartition(":")[2].rpartition(".")[2]
        if key in table or key in CONTROLLERS or key == "random":
            raise click.BadParameter(f"{name!r} would be named {key!r}, which is taken", param_hint="CONTROLLERS")
        table[key] = factory
    return table


@main.command("bench-controllers")
@click.argument("controllers", nargs=-1)
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Where runs, report and plots go.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Runs in parallel.")
@click.option(
    "--split",
    type=click.Choice(["test", "validation", "train"]),
    default=None,
    help="Tasks (default: validation where a controller is given as module:factory, one in development; else test).",
)
@click.option(
    "--learned",
    "learned_path",
    type=click.Path(exists=True, file_okay=False),
    help="A saved controller for 'learned' (default: the packaged one).",
)
@click.option(
    "--benchmark",
    "version",
    type=click.Choice(_benchmark_versions()),
    default=None,
    help="The benchmark version: its tasks, settings and seeds (default: the current one, "
    "autorl_gym.app.benchmark.BENCHMARK).",
)
@click.option("--seeds", type=click.IntRange(min=1), help="Only the first N seeds (a smaller, unversioned benchmark).")
@click.option("--budget", type=click.IntRange(min=1), help="Interactions per run (a smaller, unversioned benchmark).")
@click.option("--tasks", help="Comma-separated tasks instead of the split's (a smaller, unversioned benchmark).")
@click.option(
    "--reference/--no-reference",
    default=True,
    show_default=True,
    help="Use the packaged runs of the benchmark version where a spot check reproduces them on this machine "
    "(unchanged spec); otherwise uniform SEARL runs here.",
)
@click.option(
    "--check-runs",
    type=click.IntRange(min=0),
    default=2,
    show_default=True,
    help="Packaged uniform runs rerun here (and compared exactly) before packaged runs are used; 0: never use them.",
)
@click.option(
    "--allow-imports",
    is_flag=True,
    help="Let a controller given as module:factory import its module (runs its code: only for code you trust).",
)
@click.option("--plots/--no-plots", default=True, show_default=True, help="Write the figures (needs matplotlib).")
@click.option("--reps", type=click.IntRange(min=100), default=2000, show_default=True, help="Bootstrap replications.")
def bench_controllers(
    controllers: tuple[str, ...],
    out: str,
    workers: int,
    split: str | None,
    learned_path: str | None,
    version: str | None,
    seeds: int | None,
    budget: int | None,
    tasks: str | None,
    reference: bool,
    check_runs: int,
    allow_imports: bool,
    plots: bool,
    reps: int,
) -> None:
    """Score mutation controllers on the controller benchmark (fixed tasks, settings and seeds).

    CONTROLLERS are names of agents.CONTROLLERS (default: noop uniform bandit pbt pb2 learned ppo), or module:factory
    for a controller of your own (factory(env, seed) -> controller; with --allow-imports). Each run is one SEARL
    meta-episode; its final score is its best validated agent's return on fresh episodes (controllers-v3 on),
    normalised per task (0: a random policy, 1: uniform SEARL's median), aggregated as rliable's IQM with 95 %
    bootstrap CIs; also an anytime score (area under the best-validated curve). Uniform SEARL and the random
    policy run on this machine unless packaged runs reproduce here (the report says which). Prints the number of
    runs and a time estimate first. Runs are appended to OUT/runs.jsonl as they finish, so running again resumes.
    Prints the report (also OUT/report.md). Needs the bench extra: pip install 'autorl-gym[bench]'.

    Example: autorl-gym bench-controllers uniform bandit --out bench --workers 2
    """
    from autorl_gym.app.benchmark import BENCHMARK, BENCHMARKS, benchmark, stop_on_interrupt

    names = controllers or BENCH_DEFAULT
    table = _bench_table(names, allow_imports)
    split = split or ("validation" if any(":" in c for c in names) else "test")
    spec = versioned = BENCHMARKS[version or BENCHMARK.version]
    if seeds is not None:
        spec = dataclasses.replace(spec, seeds=spec.seeds[:seeds])
    if budget is not None:
        spec = dataclasses.replace(spec, settings={**spec.settings, "budget": budget})
    if tasks is not None:
        chosen = tuple(t.strip() for t in tasks.split(",") if t.strip())
        spec = dataclasses.replace(spec, **{f"{split}_tasks": chosen})
    if spec != versioned:
        spec = dataclasses.replace(spec, version=f"{versioned.version}-custom")
    with stop_on_interrupt(out, "run the same command again"):
        try:
            report, written = benchmark(
                table, out, spec, split, workers, learned_path, reference, plots, reps, check_runs=check_runs
            )
        except (ValueError, ImportError, OSError) as exc:
            _fail(exc)
    click.echo(report.markdown())
    for path in written:
        click.echo(str(path))


@main.command(cls=FoldedHelpCommand)
@click.option("--reference", is_flag=True, help="Print the Markdown reference of every field instead.")
@click.option(
    "--config", "config_file", type=click.Path(exists=True, dir_okay=False), help="Start from this YAML file."
)
@config_options
def config(reference: bool, config_file: str | None, **overrides: Any) -> None:
    """Print a complete YAML config (defaults + overrides) to start a config file from."""
    if reference:
        click.echo(config_reference(), nl=False)
        return
    click.echo(_resolve_config(config_file, overrides).to_yaml(), nl=False)


def _report(result) -> None:
    click.echo(
        f"done: {result.generations} generations, {result.interactions:,} interactions, "
        f"best fitness {result.best_fitness:.2f}, "
        f"elite test return {result.elite_test_return:.2f}, best validated {result.best_test_return:.2f}"
        + (f"; run directory {result.out}" if result.out else "")
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
