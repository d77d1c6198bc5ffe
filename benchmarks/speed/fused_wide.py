"""Where the fused update's time goes on wide members: the width split, the matmuls alone, one phase to profile.

Three measurements on the wide mix of ``paper_scale.py`` (N=20, 1-3 layers of 256-500 units):

- default: the fused backend with one stack per depth (``max_padding=None``) against the default split by width
  (``max_padding=1.25``), interleaved in ``--repeats`` rounds, in member-updates/s, GFLOP/s and share of the FP32
  matmul peak measured in each round;
- ``--bmm``: ``torch.bmm`` alone at the update's shapes (batch 100): forward, weight-gradient and input-gradient
  products, as shares of the peak;
- ``--phase``: one 60-update fused phase and nothing else, for a profiler:
  ``perf record -e cpu-clock python benchmarks/speed/fused_wide.py --phase; perf report --sort dso,sym``.

    python benchmarks/speed/fused_wide.py --threads 1 --repeats 5
    python benchmarks/speed/fused_wide.py --bmm --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from paper_scale import PAPER_N, build, update_flops, wide_mix  # noqa: E402
from trainer_speed import make_replay, matmul_gflops, timed_rate  # noqa: E402

from autorl_gym.algorithms.td3 import TD3Config  # noqa: E402
from autorl_gym.algorithms.td3.fused import FusedTrainer  # noqa: E402


def rate(fn, flops: float, repeats: int = 15) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return flops / statistics.median(times) / 1e9


def bmm_shapes() -> None:
    peak = matmul_gflops(7)
    print(f"FP32 matmul peak {peak:.1f} GFLOP/s\n")
    print("| members | in x out | forward | weight gradient | input gradient |")
    print("|---|---|---|---|---|")
    for m, i, o in [(10, 500, 500), (20, 500, 500), (40, 485, 475), (20, 400, 300), (1, 400, 300), (40, 23, 500)]:
        x, w, g = torch.randn(m, 100, i), torch.randn(m, i, o), torch.randn(m, 100, o)
        flops = 2 * m * 100 * i * o
        products = [(x, w), (x.transpose(1, 2), g), (g, w.transpose(1, 2))]  # forward, weight and input gradients
        shares = [rate(lambda a=a, b=b: torch.bmm(a, b), flops) / peak for a, b in products]
        print(f"| {m} | {i} x {o} | " + " | ".join(f"{s:.0%}" for s in shares) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--bmm", action="store_true", help="torch.bmm alone at the update's shapes")
    parser.add_argument("--phase", action="store_true", help="one 60-update fused phase, to profile")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.bmm:
        bmm_shapes()
        return
    replay = make_replay(np.random.default_rng(0))
    agents = build(wide_mix(), PAPER_N)
    seeds = list(range(PAPER_N))
    if args.phase:
        trainer = FusedTrainer(TD3Config())
        trainer.train([a.clone() for a in agents], replay, 4, seeds)
        start = time.perf_counter()
        trainer.train(agents, replay, 60, seeds)
        print(f"{PAPER_N * 60 / (time.perf_counter() - start):.1f} member-updates/s")
        return
    trainers = {
        "one stack per depth": FusedTrainer(TD3Config(), max_padding=None),
        "split by width (default)": FusedTrainer(TD3Config()),
    }
    for name, trainer in trainers.items():
        print(f"{name}: {len(trainer.chunks(agents))} stacks")
        trainer.train([a.clone() for a in agents], replay, 3, seeds)
    rates: dict[str, list[float]] = {name: [] for name in trainers}
    peaks = []
    for r in range(args.repeats):
        peaks.append(matmul_gflops(3))
        for name, trainer in trainers.items():
            rates[name].append(timed_rate(trainer, agents, replay, 40, r))
    flops = statistics.mean(update_flops(a.hidden_sizes) for a in agents)
    peak = statistics.median(peaks)
    print(f"\n{args.threads} thread(s), FP32 matmul peak {peak:.1f} GFLOP/s (median of the rounds)\n")
    print("| fused | member-updates/s (median) | GFLOP/s | of peak | rounds |")
    print("|---|---|---|---|---|")
    for name, values in rates.items():
        median = statistics.median(values)
        achieved = median * flops / 1e9
        rounds = ", ".join(f"{v:.0f}" for v in values)
        print(f"| {name} | {median:.1f} | {achieved:.1f} | {100 * achieved / peak:.0f} % | {rounds} |")


if __name__ == "__main__":
    main()
