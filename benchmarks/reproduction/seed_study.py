"""One CLI command over several seeds and variants: the final elites' noise-free returns, their spread, saturation.

For each variant (a name and extra ``autorl-gym run`` options) and each seed:

    autorl-gym run --task TASK --population-size N --budget B --seed S --torch-threads T \
        --out OUT/VARIANT/seed_S OPTIONS

then, from the newest checkpoint of each run:

- the final elite's noise-free return over 10 fresh episodes (``collapsed``: below ``--collapse-below``);
- the best elite test return seen during the run (``progress.csv``);
- actor saturation: the fraction of replay states on which the actor's action lies within 1 % of the bounds
  (``|tanh| > 0.98``), for the elite and the population's median member.

``--src DIR`` runs everything with the code of another checkout (e.g. a ``git worktree`` of an older commit),
so the same script measures "before" and "after". Finished runs are not run again (delete their folder to redo
one); an interrupted one is resumed. Runs go one after another (``--jobs`` in parallel): the learning outcome,
not the time, is the point, and it does not depend on how many runs share the machine.

    # first evaluation: random actions (the original) or the untrained actors with noise
    python benchmarks/reproduction/seed_study.py --out runs/warmup --task Pendulum-v1 --budget 20000 --seeds 0 1 2 3 4 \
        --variant "random=--random-warmup" --variant "actors=--no-random-warmup"
    # the collapse command, before and after
    python benchmarks/reproduction/seed_study.py --out runs/collapse_after --budget 80000 --seeds 0 1 2 3 4 5 6 7 8 9
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Runs inside the checkout under test (only API that every version has: SEARLEnv.load, population, replay, rollout).
MEASURE = r"""
import json, os, sys, glob
import numpy as np, torch
from autorl_gym.env import SEARLEnv
from autorl_gym.evaluation import make_task, rollout
run_dir = sys.argv[1]
path = sorted(glob.glob(run_dir + "/checkpoints/gen_*.pt"))[-1]
env = SEARLEnv.load(path)
searl = env.searl
states = torch.as_tensor(searl.replay.obs[: len(searl.replay)])
def saturation(agent):
    with torch.no_grad():
        return float((agent.actor(states).abs() > 0.98).float().mean())
sat = [saturation(m.agent) for m in searl.population]
elite = searl.population[0]
task = make_task(env.task)
result = rollout(elite.agent, task, np.random.default_rng(12345), min_steps=0, noise=0.0, min_episodes=10)
best = {}
if os.path.exists(run_dir + "/best_agent.pt"):  # the best validated agent, on the same 10 fresh episodes
    from autorl_gym.app.runner import load_best_agent
    agent, meta = load_best_agent(run_dir + "/best_agent.pt")
    tested = rollout(agent, task, np.random.default_rng(12345), min_steps=0, noise=0.0, min_episodes=10)
    best = {"best_agent_return": float(np.mean(tested.returns)), "best_agent_std": float(np.std(tested.returns)),
            "best_agent_generation": meta["generation"]}
print(json.dumps({"checkpoint": path, "final_return": float(np.mean(result.returns)),
                  "final_std": float(np.std(result.returns)), "elite_saturation": sat[0],
                  "median_saturation": float(np.median(sat)), "elite_hidden_sizes": elite.agent.hidden_sizes,
                  **best}))
"""


def cli_module(src: Path) -> str:
    """``python -m`` target of the checkout's command line (it moved to autorl_gym.app in 0.2)."""
    return "autorl_gym" if (src / "autorl_gym" / "__main__.py").exists() else "autorl_gym.cli"


def run_one(variant: str, options: list[str], seed: int, args: argparse.Namespace) -> dict:
    out = Path(args.out).resolve() / variant / f"seed_{seed}"
    cli = cli_module(Path(args.src).resolve())
    env = dict(os.environ, PYTHONPATH=str(Path(args.src).resolve()))
    done = out / "result.json"
    if done.exists():
        return json.loads(done.read_text())
    if (out / "checkpoints").exists():  # an interrupted run: continue it
        cmd = [sys.executable, "-m", cli, "resume", str(out), "--verbosity", "quiet"]
    else:
        cmd = [
            sys.executable, "-m", cli, "run", "--task", args.task,
            "--population-size", str(args.population_size), "--budget", str(args.budget), "--seed", str(seed),
            "--torch-threads", str(args.torch_threads), "--out", str(out), "--verbosity", "quiet", *options,
        ]  # fmt: skip
    subprocess.run(cmd, env=env, check=True, cwd=args.src)
    measured = subprocess.run(
        [sys.executable, "-c", MEASURE, str(out)], env=env, check=True, capture_output=True, text=True, cwd=args.src
    )
    result = {"variant": variant, "seed": seed, **json.loads(measured.stdout.strip().splitlines()[-1])}
    rows = (out / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    col = header.index("elite_test_return")
    tests = [float(r.split(",")[col]) for r in rows[1:] if r.split(",")[col] not in ("", "nan")]
    result["best_test_return"] = max(tests) if tests else float("nan")
    result["generations"] = len(rows) - 1
    result["wall_time_s"] = float(rows[-1].split(",")[header.index("wall_time")])
    done.write_text(json.dumps(result))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="base folder; one run directory per seed inside")
    parser.add_argument("--src", default=str(ROOT), help="checkout whose code runs (default: this one)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--task", default="Pendulum-v1")
    parser.add_argument("--population-size", type=int, default=4)
    parser.add_argument("--budget", type=int, default=80_000)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--collapse-below", type=float, default=-1000.0)
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        help='NAME=OPTIONS, e.g. "actors=--no-random-warmup" (repeatable; default: one variant "default")',
    )
    args = parser.parse_args()
    variants = [(v.split("=", 1)[0], shlex.split(v.split("=", 1)[1]) if "=" in v else []) for v in args.variant]
    variants = variants or [("default", [])]
    jobs = [(name, options, seed) for name, options in variants for seed in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda job: run_one(*job, args), jobs))
    print(f"{args.task}, {args.population_size} members, budget {args.budget:,}, torch threads {args.torch_threads}")
    header = f"{'variant':>10} {'seed':>4} {'final (10 ep)':>14} {'best test':>10} {'elite sat.':>10}"
    print(f"{header} {'median sat.':>11} {'gens':>5} {'wall s':>7}  elite arch")
    for r in results:
        print(
            f"{r['variant']:>10} {r['seed']:>4} {r['final_return']:>8.1f} +-{r['final_std']:>4.0f} "
            f"{r['best_test_return']:>10.1f} {r['elite_saturation']:>10.2f} {r['median_saturation']:>11.2f} "
            f"{r['generations']:>5} {r['wall_time_s']:>7.0f}  {r['elite_hidden_sizes']}"
        )
    if any("best_agent_return" in r for r in results):
        print("best validated agent (best_agent.pt) vs the last elite, the same 10 fresh noise-free episodes:")
        for r in results:
            if "best_agent_return" in r:
                print(
                    f"{r['variant']:>10} {r['seed']:>4}  best agent (gen {r['best_agent_generation']}) "
                    f"{r['best_agent_return']:.1f} +- {r['best_agent_std']:.0f}   last elite "
                    f"{r['final_return']:.1f} +- {r['final_std']:.0f}"
                )
    for name, _ in variants:
        finals = [r["final_return"] for r in results if r["variant"] == name]
        collapsed = [r["seed"] for r in results if r["variant"] == name and r["final_return"] < args.collapse_below]
        q = statistics.quantiles(finals, n=4, method="inclusive") if len(finals) > 1 else finals * 3
        print(
            f"{name}: final return median {statistics.median(finals):.1f} (quartiles {q[0]:.1f} .. {q[2]:.1f}, "
            f"min {min(finals):.1f}, max {max(finals):.1f}); below {args.collapse_below:g}: "
            f"{len(collapsed)} of {len(finals)} {collapsed}"
        )


if __name__ == "__main__":
    main()
