"""What ``controller="pb2"`` costs: its own time per generation against the generation's wall time.

Each run is a meta-episode at the benchmark's settings (``autorl_gym.app.benchmark.BENCHMARK``, argument actions
on), PB2 choosing the copies' arguments; the policy's calls and the env's steps are timed apart. The table gives,
per task, the median and the largest PB2 time of one generation, the median generation (the env's step), and PB2's
share of the run's total wall time. Its GP is fitted on at most ``window`` points (default 120), so the cost stops
growing once a run has that many offspring.

    python benchmarks/controllers/pb2_cost.py --seeds 3
    python benchmarks/controllers/pb2_cost.py --tasks Pendulum-v1 --seeds 1 --budget 100000   # the window fills

Not part of CI.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
import torch

from agents.pb2 import PB2Policy
from autorl_gym import SEARLEnv
from autorl_gym.app.benchmark import BENCHMARK


def timed_run(task: str, seed: int, window: int, budget: int | None = None) -> dict[str, Any]:
    """One meta-episode: PB2's seconds and the env's seconds per generation, and the GP's last data size."""
    settings = {**BENCHMARK.settings, **({"budget": budget} if budget else {})}
    env = SEARLEnv(**{**settings, "task": task, "argument_actions": True})
    policy = PB2Policy(env, seed=seed, window=window)
    try:
        obs, info = env.reset(seed=seed)
        pb2, steps, done = [], [], False
        while not done:
            start = time.perf_counter()
            action = policy(obs, info)
            middle = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            steps.append(time.perf_counter() - middle)
            pb2.append(middle - start)
            done = bool(terminated or truncated)
    finally:
        env.close()
    return {"pb2": np.asarray(pb2), "step": np.asarray(steps), "points": min(len(policy.gains), window)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(BENCHMARK.test_tasks))
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 per task")
    parser.add_argument("--window", type=int, default=120, help="PB2's GP window (points)")
    parser.add_argument("--budget", type=int, default=None, help="another budget than the benchmark's")
    args = parser.parse_args()
    torch.set_num_threads(1)
    budget = args.budget or BENCHMARK.settings["budget"]
    print(f"{BENCHMARK.version} settings, budget {budget}, argument actions, PB2 window {args.window}\n")
    print(
        "| task | seeds | generations | GP points | PB2 per generation: median / max (s) "
        "| generation (s, median) | PB2's share |"
    )
    print("|---|---|---|---|---|---|---|")
    for task in args.tasks:
        runs = [timed_run(task, seed, args.window, args.budget) for seed in range(args.seeds)]
        pb2 = np.concatenate([r["pb2"] for r in runs])
        step = np.concatenate([r["step"] for r in runs])
        share = pb2.sum() / (pb2.sum() + step.sum())
        print(
            f"| {task} | {len(runs)} | {len(pb2) / len(runs):.0f} | {max(r['points'] for r in runs)} | "
            f"{np.median(pb2):.3f} / {pb2.max():.3f} | "
            f"{np.median(step):.2f} | {100 * share:.1f} % |",
            flush=True,
        )


if __name__ == "__main__":
    main()
