"""The one call: :func:`benchmark` runs controllers with baselines valid on this machine and writes the report;
:func:`score` scores a new controller against them."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents import require_controller_extra
from autorl_gym.app.benchmark.controllers import ControllerFactory
from autorl_gym.app.benchmark.figures import plot_report
from autorl_gym.app.benchmark.reference import _reference_file, compare_run, spot_pairs
from autorl_gym.app.benchmark.runner import _run_all, _run_pairs, _runs, stop_on_interrupt
from autorl_gym.app.benchmark.runs import REPORT_FILE, _key, _locked
from autorl_gym.app.benchmark.spec import BENCHMARK, BenchmarkSpec, _seed_list, scope
from autorl_gym.app.benchmark.stats import Report, aggregate, require_bench_extra
from autorl_gym.checkpoint import atomic_write


def _differences(checks: Sequence[Mapping[str, Any]]) -> str:
    return "; ".join(
        f"{c['task']} seed {c['seed']}: final {c['final_here']:.1f} here, {c['final_packaged']:.1f} packaged, "
        f"anytime {c['anytime_here']:.1f} and {c['anytime_packaged']:.1f} ({', '.join(c['differs'])} differ)"
        for c in checks
        if not c["matched"]
    )


def benchmark(
    controllers: Sequence[str] | Mapping[str, str | ControllerFactory],
    out: str | os.PathLike,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "test",
    workers: int = 1,
    learned: str | None = None,
    use_reference: bool = True,
    plots: bool = True,
    reps: int = 2000,
    progress: bool = True,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    check_runs: int = 2,
) -> tuple[Report, list[Path]]:
    """Run ``controllers`` on ``split`` (only ``tasks`` and ``seeds`` of it where given) with baselines valid
    on this machine; aggregate, and write ``report.md``, ``report.json`` and (``plots``) the figures under
    ``out/plots``.

    The random policy always runs here. Uniform SEARL runs here too, unless packaged runs of ``spec`` cover these
    tasks and seeds (``use_reference``) and a spot check reproduces them: ``check_runs`` packaged uniform runs
    (:func:`spot_pairs`) run again here, and every recorded number (:data:`REPRODUCED_FIELDS`) must match at
    the packaged precision. Then the packaged runs of uniform and of the shipped controllers not run here join the
    report. Where any differs, uniform runs here on every task and seed and the packaged runs are left out: made on
    another machine, they would be paired with runs made here by their start populations only. The report says
    which was done (:attr:`Report.baselines`).

    :returns: the report and the paths written.
    :raises ImportError: a named controller's extra is missing (before any run).
    :raises ValueError: a bad split, task, seed, ``workers`` or ``check_runs`` (before any run), ``out``
        holding runs of another spec, or a file of ``out`` that cannot be used (:func:`run_benchmark`).
    """
    require_bench_extra(plots)  # before hours of runs, not after them
    table = dict(controllers) if isinstance(controllers, Mapping) else {c: c for c in controllers}
    for controller in table.values():  # pb2's scikit-learn, ppo's Stable-Baselines3: before any run
        if isinstance(controller, str):
            require_controller_extra(controller, learned)
    if not table:
        raise ValueError("no controllers to run")
    if "random" in table or table.get("uniform", "uniform") != "uniform":
        raise ValueError("'random' and 'uniform' name the baselines: give the controller another name")
    if workers < 1:
        raise ValueError(f"invalid workers={workers!r}: must be >= 1")
    if check_runs < 0:
        raise ValueError(f"invalid check_runs={check_runs!r}: must be >= 0")
    tasks, seeds = scope(spec, split, tasks, seeds)
    out = Path(out)
    with _locked(out):
        data = _reference_file(spec) if use_reference else None
        packaged = [
            r
            for r in (data or {}).get("runs", [])
            if r["controller"] != "random" and r["task"] in tasks and r["seed"] in seeds
        ]
        covered = {_key(r) for r in packaged} >= {("uniform", t, s) for t in tasks for s in seeds}
        local_only = "Baselines: uniform SEARL and the random policy ran on this machine"
        baselines: dict[str, Any] = {"random": "here", "uniform": "here", "reference": None}
        extra: list[dict[str, Any]] = []
        if not use_reference:
            baselines["summary"] = f"{local_only} (packaged runs not used)."
        elif not packaged or not covered:
            baselines["summary"] = f"{local_only}: no packaged runs of {spec.version} cover these tasks and seeds."
        elif check_runs == 0:
            baselines["summary"] = (
                f"{local_only}: the packaged {spec.version} runs were not spot-checked (check_runs=0)."
            )
        else:
            pairs = spot_pairs(tasks, seeds, check_runs)
            if progress:
                print(
                    f"spot check: {_runs(len(pairs))} of uniform packaged with {spec.version} run again here",
                    file=sys.stderr,
                )
            here = {_key(r): r for r in _run_pairs("uniform", "uniform", pairs, out, spec, workers, learned, progress)}
            twins = {_key(r): r for r in packaged}
            checks = [compare_run(here[("uniform", t, s)], twins[("uniform", t, s)]) for t, s in pairs]
            reproduced = all(c["matched"] for c in checks)
            others = sorted({r["controller"] for r in packaged} - set(table) - {"uniform"})
            used = (["uniform"] if "uniform" not in table else []) + others if reproduced else []
            baselines["reference"] = {
                "version": spec.version,
                "packaged_at_commit": data.get("packaged_at_commit"),
                "spot_check": checks,
                "reproduced": reproduced,
                "used": used,
                "left_out": [] if reproduced else others,
            }
            checked = ", ".join(f"{t} seed {s}" for t, s in pairs)
            if reproduced:
                baselines["uniform"] = "here" if "uniform" in table else "packaged"
                extra = [r for r in packaged if r["controller"] in used]
                baselines["summary"] = (
                    f"Baselines: the {len(pairs)} packaged uniform runs run again here ({checked}) reproduced exactly "
                    f"(final, anytime, curve and decisions at the packaged precision), so the packaged {spec.version} "
                    f"runs of {', '.join(used) or 'no other controller'} are used (packaged at commit "
                    f"{data.get('packaged_at_commit', '?')}); the random policy ran on this machine."
                )
            else:
                baselines["summary"] = (
                    f"Baselines: packaged uniform runs do not reproduce on this machine ({_differences(checks)}). "
                    f"Uniform SEARL ran here on every task and seed, and the packaged runs of "
                    f"{', '.join(others) or 'no other controller'} are left out (made on another machine, they would "
                    "be paired with these by their start populations only); the random policy ran on this machine."
                )
        run_here = dict(table) if baselines["uniform"] == "packaged" else {"uniform": "uniform", **table}
        runs = _run_all(run_here, out, spec, tasks, seeds, workers, learned, progress)
        mine = {_key(r) for r in runs}
        runs += [r for r in extra if _key(r) not in mine]
        names = list(dict.fromkeys([*table, *(r["controller"] for r in extra)]))
        report = aggregate(runs, names, tasks, seeds, reps=reps)
        report.baselines = baselines
        final = (
            f"the best validated agent's mean return on {spec.final_episodes} fresh noise-free episodes"
            if spec.final_episodes
            else "the best validated return"
        )
        header = (
            f"# Controller benchmark {spec.version}, {split} tasks\n\n"
            f"Tasks: {', '.join(tasks)}; seeds {_seed_list(seeds)}; settings {dict(spec.settings)}; final: {final}.\n\n"
        )
        written = [out / REPORT_FILE, out / "report.json"]
        record = {"spec": spec.as_dict(), "split": split, **report.to_json()}
        for path, text in zip(written, (header + report.markdown(), json.dumps(record, indent=2))):
            atomic_write(path, lambda f, text=text: f.write(text.encode("utf-8")))  # replaces, never follows
        if plots:
            written += plot_report(report, runs, out / "plots", reps=min(reps, 500))
        return report, written


def score(
    controller: ControllerFactory,
    name: str | None = None,
    out: str | os.PathLike | None = None,
    spec: BenchmarkSpec = BENCHMARK,
    split: str = "validation",
    seeds: Sequence[int] | None = None,
    tasks: Sequence[str] | None = None,
    workers: int = 1,
    plots: bool = False,
    reps: int = 2000,
    check_runs: int = 2,
    progress: bool = True,
) -> Report:
    """Score a new controller against uniform SEARL and the random policy, on ``split``'s tasks.

    The validation split is the default: choose between controllers there, and score the chosen one on
    ``split="test"`` once. The baselines are valid on this machine (:func:`benchmark`: uniform runs here unless
    packaged runs reproduce here). A time estimate is printed before the runs start (and after the first one);
    Ctrl-C stops with one line, keeping the finished runs: calling again with the same ``out`` resumes.

    :param controller: ``factory(env, seed) -> controller`` (a class taking ``(env, seed)`` works); picklable
        (defined at a module's top level) when ``workers > 1``.
    :param out: where its runs and report go (default ``bench-<name>`` here).
    :param seeds: only these of ``spec``'s seeds (a quicker, noisier score).
    :param tasks: only these of ``split``'s tasks.
    :param check_runs: packaged uniform runs to reproduce before packaged runs are used (0: never use them).
    :raises ValueError: a bad split, task, seed or name, in one line before any run.
    """
    name = name or getattr(controller, "__name__", type(controller).__name__)
    out = Path(out or f"bench-{name}")
    if progress and split == "test":
        print("scoring on the test tasks: report this score; choose between controllers on validation", file=sys.stderr)
    with stop_on_interrupt(out, f"call score() again with out={str(out)!r}"):
        report, _ = benchmark(
            {name: controller},
            out,
            spec,
            split,
            workers,
            plots=plots,
            reps=reps,
            progress=progress,
            tasks=tasks,
            seeds=seeds,
            check_runs=check_runs,
        )
    return report
