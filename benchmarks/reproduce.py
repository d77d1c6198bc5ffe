"""The paper's comparison (figure 2) on CPU-feasible budgets: SEARL, random search, modified PBT, single TD3 and
the no-shared-replay ablation, several seeds per task, the fair-evaluation plots and the headline ratios; and on
CartPole-v1, SEARL-DQN against a single DQN agent.

    python benchmarks/reproduce.py --out runs/reproduce --tasks Pendulum-v1 --seeds 0 1 2 --jobs 2

Each (task, method, seed) is one ``autorl-gym run`` (1 torch thread; ``--jobs`` of them at a time, so the result
never depends on how many share the machine); a finished run is not run again and an interrupted one is resumed.
Then, per task:

- ``autorl-gym compare`` draws the fair-evaluation figure (``OUT/TASK.png`` and the CSV behind it);
- the table: each method's final validated return (the last ``elite_test_return``; median, min..max over seeds),
  the interactions it spent and the wall time of each run;
- the headline number: the interactions each run needed until its validated return first reached the target, the
  median final return of the single-TD3 runs, and that as a ratio to the interactions single TD3 itself needed
  (median over TD3 seeds); runs that never reach it are counted as such.

The budgets (``TASKS``) are chosen to finish in the time written beside them on a 2-core machine. Random search
and PBT are given more interactions than SEARL, as in the paper (they need them): the fair curve shows what each
had spent when.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autorl_gym.app.run_directory import RunDirectory  # noqa: E402

# Per task: each method's options. SEARL and its ablation use the paper's loop at a CPU population size; random
# search trains `trials` agents alone; PBT the same population without sharing.
TASKS: dict[str, dict[str, list[str]]] = {
    "Pendulum-v1": {
        "searl": ["--method", "searl", "--population-size", "8", "--budget", "40000"],
        "no-shared-replay": ["--method", "searl", "--no-shared-replay", "--population-size", "8", "--budget", "40000"],
        "single": ["--method", "single", "--hidden-sizes", "400,300", "--budget", "20000"],
        "random-search": ["--method", "random-search", "--trials", "8", "--budget", "160000"],
        "pbt": ["--method", "pbt", "--population-size", "8", "--budget", "160000"],
    },
    "InvertedDoublePendulum-v5": {
        "searl": ["--method", "searl", "--population-size", "8", "--budget", "60000"],
        "no-shared-replay": ["--method", "searl", "--no-shared-replay", "--population-size", "8", "--budget", "60000"],
        "single": ["--method", "single", "--hidden-sizes", "400,300", "--budget", "30000"],
        "random-search": ["--method", "random-search", "--trials", "8", "--budget", "240000"],
        "pbt": ["--method", "pbt", "--population-size", "8", "--budget", "240000"],
    },
    "HalfCheetah-v5": {
        "searl": ["--method", "searl", "--population-size", "8", "--budget", "100000"],
        "no-shared-replay": ["--method", "searl", "--no-shared-replay", "--population-size", "8", "--budget", "100000"],
        "single": ["--method", "single", "--hidden-sizes", "400,300", "--budget", "50000"],
        "random-search": ["--method", "random-search", "--trials", "4", "--budget", "200000"],
        "pbt": ["--method", "pbt", "--population-size", "8", "--budget", "200000"],
    },
    # Discrete actions: SEARL-DQN against one DQN agent of the same code (the paper's DQN defaults for both).
    "CartPole-v1": {
        "searl": ["--method", "searl", "--population-size", "4", "--budget", "15000"],
        "single": ["--method", "single", "--budget", "15000"],
    },
}
METHODS = ("searl", "no-shared-replay", "single", "random-search", "pbt")
"""``single``: one agent alone with fixed settings (single TD3 with the TD3 paper's [400, 300]; single DQN)."""


def run_dir(out: Path, task: str, method: str, seed: int) -> Path:
    return out / task / method / f"seed_{seed}"


def finished(path: Path) -> bool:
    return (path / "done.json").exists()


def run_one(out: Path, task: str, method: str, seed: int) -> dict:
    """Run (or resume, or skip) one (task, method, seed); returns its wall time."""
    path = run_dir(out, task, method, seed)
    if finished(path):
        return json.loads((path / "done.json").read_text())
    if RunDirectory(path).has_run():
        cmd = ["resume", str(path)]
    else:
        cmd = ["run", "--task", task, *TASKS[task][method], "--seed", str(seed), "--torch-threads", "1",
               "--out", str(path)]  # fmt: skip
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "autorl_gym", *cmd, "--verbosity", "quiet"], check=True, cwd=ROOT)
    done = {"task": task, "method": method, "seed": seed, "wall_s": time.perf_counter() - start}
    if cmd[0] == "resume":
        done["resumed"] = True
    (path / "done.json").write_text(json.dumps(done))
    return done


def curve(path: Path) -> list[tuple[float, float]]:
    """``(interactions, elite_test_return)`` of every validated row of a run."""
    rows = RunDirectory(path).read_progress()
    return [(r["interactions"], r["elite_test_return"]) for r in rows if math.isfinite(r["elite_test_return"])]


def first_reach(points: list[tuple[float, float]], target: float) -> float:
    """The interactions at which the validated return first reached ``target`` (inf: never)."""
    return next((x for x, y in points if y >= target), math.inf)


def spread(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "never"
    text = f"{statistics.median(finite):,.0f}" if len(finite) == len(values) else "n/a"
    text += f" ({min(finite):,.0f} .. {max(finite):,.0f})"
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
    print("| method | final validated return: median (min .. max) | interactions spent | wall time per run (min) |")
    print("|---|---|---|---|")
    finals = {}
    for method, runs in paths.items():
        curves = [curve(p) for p in runs]
        finals[method] = [c[-1][1] if c else math.nan for c in curves]
        spent = [RunDirectory(p).read_progress()[-1]["interactions"] for p in runs]
        walls = [json.loads((p / "done.json").read_text())["wall_s"] / 60 for p in runs]
        f = finals[method]
        print(
            f"| {method} | {statistics.median(f):.1f} ({min(f):.1f} .. {max(f):.1f}) | "
            f"{statistics.median(spent):,.0f} | {statistics.median(walls):.1f} ({min(walls):.1f} .. {max(walls):.1f}) |"
        )
    if "single" not in paths:
        return
    target = statistics.median(finals["single"])
    single_reach = statistics.median([first_reach(curve(p), target) for p in paths["single"]])
    print(f"\nTarget: the single agent's median final return {target:.1f}, which it reached at {single_reach:,.0f} "
          "interactions (median over its seeds).\n")  # fmt: skip
    print("| method | interactions to reach the target: median (min .. max) | ratio to the single agent |")
    print("|---|---|---|")
    for method, runs in paths.items():
        reach = [first_reach(curve(p), target) for p in runs]
        ratios = [r / single_reach for r in reach]
        ratio_text = spread(ratios).replace(",", "") if any(math.isfinite(r) for r in ratios) else "never"
        print(f"| {method} | {spread(reach)} | {ratio_text} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (each on 1 torch thread)")
    parser.add_argument("--report-only", action="store_true", help="only the tables and figures of finished runs")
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
        with ThreadPoolExecutor(args.jobs) as pool:
            for done in pool.map(lambda job: run_one(out, *job), jobs):
                print(f"{done['task']} {done['method']} seed {done['seed']}: {done['wall_s'] / 60:.1f} min", flush=True)
    for task in args.tasks:
        report(out, task, args.methods, args.seeds)


if __name__ == "__main__":
    main()
