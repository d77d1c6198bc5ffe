"""The paper's comparison (figure 2) on CPU-feasible budgets: SEARL, random search, modified PBT, single TD3 and
the no-shared-replay ablation, several seeds per task, the fair-evaluation plots and the headline ratios; and on
CartPole-v1, SEARL-DQN against a single DQN agent.

    python benchmarks/reproduction/reproduce.py --out runs/reproduce --tasks Pendulum-v1 --seeds 0 1 2 --jobs 2

Each (task, method, seed) is one ``autorl-gym run`` (1 torch thread; ``--jobs`` of them at a time, so the result
never depends on how many share the machine); a finished run is not run again and an interrupted one is resumed.
Then, per task:

- ``autorl-gym compare`` draws the fair-evaluation figure (``OUT/TASK.png`` and the CSV behind it);
- the table: each method's final validated return (the last ``elite_test_return``; median, min..max over seeds),
  the interactions it spent and the CPU time of each run (its own process's, so a machine shared with
  other work does not inflate it; with 1 torch thread about its wall time on a quiet core);
- the headline number: the interactions each run needed until its validated return first reached the target, the
  median final return of the single-TD3 runs, and that as a ratio to the interactions single TD3 itself needed
  (median over TD3 seeds); runs that never reach it are counted as such; and the same against SEARL's median
  final return, as a ratio to the interactions SEARL needed (the paper's question: what does each method spend to
  reach SEARL?).

The budgets (``TASKS``) are chosen so the whole table finishes in about 90 minutes on a 2-core machine. Random
search and PBT are given more interactions than SEARL, as in the paper (they need them): the fair curve shows what
each had spent when.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from autorl_gym.app.run_directory import RunDirectory  # noqa: E402

ATARI = ["--budget", "24000", "--dqn-batch-size", "32", "--min-train-steps", "50", "--actor-lr", "1e-4",
         "--replay-capacity", "24000", "--test-episodes", "3"]  # fmt: skip


def continuous_methods(searl_budget: int) -> dict[str, list[str]]:
    """The six methods' options on a continuous task where SEARL gets ``searl_budget`` interactions: the single agent
    half of it, random search, TPE and PBT twice it (the rule of :data:`TASKS`)."""
    half, twice = str(searl_budget // 2), str(2 * searl_budget)
    return {
        "searl": ["--method", "searl", "--population-size", "4", "--budget", str(searl_budget)],
        "no-shared-replay": ["--method", "searl", "--no-shared-replay", "--population-size", "4", "--budget",
                             str(searl_budget)],
        "single": ["--method", "single", "--hidden-sizes", "400,300", "--budget", half, "--test-every", "2"],
        "random-search": ["--method", "random-search", "--trials", "4", "--budget", twice, "--test-every", "2"],
        "tpe": ["--method", "tpe", "--trials", "4", "--budget", twice, "--test-every", "2"],
        "pbt": ["--method", "pbt", "--population-size", "4", "--budget", twice],
    }  # fmt: skip


# Per task: each method's options. SEARL and its ablation use the paper's loop at a CPU population size; random
# search trains `trials` agents alone; PBT the same population without sharing.
TASKS: dict[str, dict[str, list[str]]] = {
    "Pendulum-v1": continuous_methods(12_000),
    "InvertedDoublePendulum-v5": continuous_methods(12_000),
    "HalfCheetah-v5": continuous_methods(30_000),
    # Discrete actions: SEARL-DQN against one DQN agent of the same code (the paper's DQN defaults for both).
    "CartPole-v1": {
        "searl": ["--method", "searl", "--population-size", "4", "--budget", "15000"],
        "single": ["--method", "single", "--budget", "15000"],
        "random-search": ["--method", "random-search", "--trials", "4", "--budget", "15000", "--test-every", "2"],
    },
    # Pixels at a CPU budget: both at Nature DQN's replay ratio (batch 32, one update per 4 interactions: SEARL's 4
    # members each train 1/16 of the population's frames), the original code's learning rate 1e-4; 3 test games.
    "ALE/RoadRunner-v5": {
        "searl": ["--method", "searl", "--population-size", "4", *ATARI, "--train-fraction", "0.0625"],
        "single": ["--method", "single", *ATARI, "--train-fraction", "0.25", "--test-every", "3"],
    },
}
"""Budgets for about 90 minutes of the whole table on 2 cores (``--jobs 2``, seeds 0-2): SEARL with 4 members; the
single agent with half SEARL's interactions (the target SEARL must reach); random search (4 trials of the single
agent's budget) and PBT (4 members, each training one update per own interaction) with twice SEARL's."""


def expected_updates(task: str, method: str) -> float:
    """Gradient updates a run does (its cost), for scheduling the longest first."""
    options = TASKS[task][method]
    budget = float(options[options.index("--budget") + 1])
    fraction = float(options[options.index("--train-fraction") + 1]) if "--train-fraction" in options else None
    cost = 30.0 if task.startswith("ALE/") else 1.0  # a CNN update costs some 30 MLP ones
    if method in ("searl", "no-shared-replay"):  # each member: train_fraction (0.5) x the population's frames
        return cost * budget * (fraction or 0.5) * float(options[options.index("--population-size") + 1])
    return cost * budget * (fraction or 1.0)


METHODS = ("searl", "no-shared-replay", "single", "random-search", "tpe", "pbt")
"""``single``: one agent alone with fixed settings (single TD3 with the TD3 paper's [400, 300]; single DQN).
``tpe``: Optuna's TPE with its Hyperband pruner over random search's space, trials and budget (the ``tpe`` extra)."""


def run_dir(out: Path, task: str, method: str, seed: int) -> Path:
    return out / task / method / f"seed_{seed}"


def finished(path: Path) -> bool:
    return (path / "done.json").exists()


def run_one(out: Path, task: str, method: str, seed: int, options: Sequence[str] = ()) -> dict:
    """Run (or resume, or skip) one (task, method, seed), with ``options`` after the task's own (``--options``:
    a variant, e.g. another C51 support); returns its wall time."""
    path = run_dir(out, task, method, seed)
    if finished(path):
        return json.loads((path / "done.json").read_text())
    if RunDirectory(path).has_run():
        cmd = ["resume", str(path)]
    else:
        cmd = ["run", "--task", task, *TASKS[task][method], *options, "--seed", str(seed), "--torch-threads", "1",
               "--out", str(path)]  # fmt: skip
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "autorl_gym", *cmd, "--verbosity", "quiet"], cwd=ROOT)
    _, status, usage = os.wait4(child.pid, 0)  # the run's own CPU time, whatever else shares the machine
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise subprocess.CalledProcessError(child.returncode, child.args)
    done = {"task": task, "method": method, "seed": seed, "wall_s": time.perf_counter() - start,
            "cpu_s": usage.ru_utime + usage.ru_stime}  # fmt: skip
    if cmd[0] == "resume":
        done["resumed"] = True
    (path / "done.json").write_text(json.dumps(done))
    return done


def run_minutes(path: Path) -> float:
    """A finished run's CPU minutes (its wall time where an older script recorded no CPU time)."""
    done = json.loads((path / "done.json").read_text())
    return done.get("cpu_s", done["wall_s"]) / 60


def curve(path: Path) -> list[tuple[float, float]]:
    """``(interactions, elite_test_return)`` of every validated row of a run."""
    rows = RunDirectory(path).read_progress()
    return [(r["interactions"], r["elite_test_return"]) for r in rows if math.isfinite(r["elite_test_return"])]


def first_reach(points: list[tuple[float, float]], target: float) -> float:
    """The interactions at which the validated return first reached ``target`` (inf: never)."""
    return next((x for x, y in points if y >= target), math.inf)


def spread(values: list[float], fmt: str = ",.0f") -> str:
    """``median (min .. max)``; a run that never reached counts as infinitely late in the median."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "never"
    median = statistics.median(values)
    text = f"{median:{fmt}}" if math.isfinite(median) else "never"
    text += f" ({min(finite):{fmt}} .. {max(finite):{fmt}})"
    missing = len(values) - len(finite)
    return text + (f", {missing} of {len(values)} never" if missing else "")


def report(out: Path, task: str, methods: list[str], seeds: list[int]) -> None:
    paths = {m: [run_dir(out, task, m, s) for s in seeds] for m in methods if m in TASKS[task]}
    figure = out / f"{task}.png"
    subprocess.run(
        [sys.executable, "-m", "autorl_gym", "compare", *(str(p) for ps in paths.values() for p in ps),
         "--out", str(figure)], check=True, cwd=ROOT,
    )  # fmt: skip
    print(f"\n## {task} (seeds {seeds}; figure {figure})\n")
    print("| method | final validated return: median (min .. max) | interactions spent | CPU time per run (min) |")
    print("|---|---|---|---|")
    finals = {}
    for method, runs in paths.items():
        curves = [curve(p) for p in runs]
        finals[method] = [c[-1][1] if c else math.nan for c in curves]
        spent = [RunDirectory(p).read_progress()[-1]["interactions"] for p in runs]
        walls = [run_minutes(p) for p in runs]
        f = finals[method]
        print(
            f"| {method} | {statistics.median(f):.1f} ({min(f):.1f} .. {max(f):.1f}) | "
            f"{statistics.median(spent):,.0f} | {statistics.median(walls):.1f} ({min(walls):.1f} .. {max(walls):.1f}) |"
        )
    for reference in ("single", "searl"):
        if reference in paths:
            reach_table(paths, finals, reference)


def reach_table(paths: dict[str, list[Path]], finals: dict[str, list[float]], reference: str) -> None:
    """Interactions each method needed until its validated return first reached ``reference``'s median final
    return, and that as a ratio to the interactions ``reference`` itself needed (median over its seeds)."""
    target = statistics.median(finals[reference])
    own = statistics.median([first_reach(curve(p), target) for p in paths[reference]])
    print(f"\nTarget: {reference}'s median final return {target:.1f}, which it reached at {own:,.0f} "
          "interactions (median over its seeds).\n")  # fmt: skip
    print(f"| method | interactions to reach the target: median (min .. max) | ratio to {reference} |")
    print("|---|---|---|")
    for method, runs in paths.items():
        reach = [first_reach(curve(p), target) for p in runs]
        ratios = [r / own for r in reach]
        print(f"| {method} | {spread(reach)} | {spread(ratios, '.2f')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (each on 1 torch thread)")
    parser.add_argument("--report-only", action="store_true", help="only the tables and figures of finished runs")
    parser.add_argument(
        "--options",
        default="",
        help="more `autorl-gym run` options for every run, after the task's own (a variant: give it its own --out), "
        "e.g. --options='--v-min -10 --v-max 10'",
    )
    args = parser.parse_args()
    out = args.out.resolve()
    if not args.report_only:
        jobs = [
            (task, method, seed)
            for task in args.tasks
            for seed in args.seeds
            for method in args.methods
            if method in TASKS[task]
        ]
        jobs.sort(key=lambda job: -expected_updates(job[0], job[1]))  # longest first: the two cores end together
        with ThreadPoolExecutor(args.jobs) as pool:
            options = shlex.split(args.options)
            for done in pool.map(lambda job: run_one(out, *job, options=options), jobs):
                cpu = done.get("cpu_s", math.nan) / 60
                print(f"{done['task']} {done['method']} seed {done['seed']}: {done['wall_s'] / 60:.1f} min wall, "
                      f"{cpu:.1f} min CPU", flush=True)  # fmt: skip
    for task in args.tasks:
        report(out, task, args.methods, args.seeds)


if __name__ == "__main__":
    main()
