"""Which torch thread count a run should default to: whole generations of small real runs at 1 and 2 threads.

For each setting (task, population, start hidden sizes), a SEARL run is started and stepped for ``--generations``
generations at each thread count, thread counts interleaved over ``--repeats`` rounds; printed: the median wall
time per generation, its training share, the achieved training GFLOP/s (matmul FLOPs of the TD3 updates, counted as
``benchmarks/speed/paper_scale.py`` counts them, at the members' sizes after the generations, the shapes the run
reached) and that as a share of the FP32 matmul peak measured at the same thread count in the same round.

    python benchmarks/speed/threads.py                       # the table on docs/speed.md, Threads (an idle machine)
    python benchmarks/speed/threads.py --busy 1              # the same with one other process busy on a core
    python benchmarks/speed/threads.py --repeats 1 --generations 2   # a quick look
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_scale import update_flops  # noqa: E402
from trainer_speed import matmul_gflops  # noqa: E402

from autorl_gym.config import SEARLConfig  # noqa: E402
from autorl_gym.searl import SEARL  # noqa: E402

SETTINGS = {
    "Pendulum, 4 x [128] (the quickstart's)": dict(task="Pendulum-v1", population_size=4, hidden_sizes=[128]),
    "Pendulum, 10 x [128]": dict(task="Pendulum-v1", population_size=10, hidden_sizes=[128]),
    "HalfCheetah, 4 x [400, 300]": dict(task="HalfCheetah-v5", population_size=4, hidden_sizes=[400, 300]),
    "CartPole DQN, 4 x [128]": dict(task="CartPole-v1", population_size=4, hidden_sizes=[128]),
}


def generation_times(settings: dict, threads: int, generations: int, seed: int) -> tuple[float, float, float]:
    """(median s per generation, training share, training GFLOP/s) of ``generations`` generations."""
    cfg = SEARLConfig.from_kwargs(**settings, torch_threads=threads, budget=10**9)
    searl = SEARL(cfg, seed=seed)
    searl.start()
    rng = np.random.default_rng(seed)
    walls, trains, flops = [], [], 0.0
    for _ in range(generations):
        t0 = time.perf_counter()
        result = searl.generation(rng.integers(0, 5, size=len(searl.population)))
        walls.append(time.perf_counter() - t0)
        trains.append(result.timings["train"])
        if searl.algorithm.name == "td3":
            steps = result.records[0]["train_steps"]
            flops += (
                sum(
                    update_flops(m.agent.hidden_sizes, searl.spec.obs_dim, searl.spec.action_dim, cfg.td3.batch_size)
                    for m in searl.population
                )
                * steps
            )
    searl.close()
    rate = flops / sum(trains) / 1e9 if flops else float("nan")
    return statistics.median(walls), sum(trains) / sum(walls), rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--generations", type=int, default=4)
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--busy", type=int, default=0, help="other processes kept busy (one core each) meanwhile")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        table(args, cores)
    finally:
        for hog in hogs:
            hog.kill()


def table(args, cores: int) -> None:
    print(f"<!-- {cores} cores available, {args.busy} other busy process(es); torch {torch.__version__} -->")
    print("| setting | threads | s / generation | training share | training GFLOP/s | % of FP32 matmul peak |")
    print("|---|---|---|---|---|---|")
    for name in args.settings:
        results: dict[int, list[tuple[float, float, float, float]]] = {t: [] for t in args.threads}
        for round_ in range(args.repeats):
            for threads in args.threads:
                torch.set_num_threads(threads)
                peak = matmul_gflops(3)
                wall, share, rate = generation_times(SETTINGS[name], threads, args.generations, seed=round_)
                results[threads].append((wall, share, rate, peak))
        for threads, rows in results.items():
            wall = statistics.median(r[0] for r in rows)
            share = statistics.median(r[1] for r in rows)
            rate = statistics.median(r[2] for r in rows)
            peak = statistics.median(r[3] for r in rows)
            pct = f"{100 * rate / peak:.1f} % of {peak:.0f}" if np.isfinite(rate) else f"- (peak {peak:.0f})"
            rate_text = f"{rate:.1f}" if np.isfinite(rate) else "-"
            print(f"| {name} | {threads} | {wall:.2f} | {100 * share:.0f} % | {rate_text} | {pct} |", flush=True)


if __name__ == "__main__":
    main()
