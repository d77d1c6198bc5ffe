"""SAC training speed: the reference, the stacked autograd update and the fused C-kernel update, and a whole run.

Two tables, one torch thread (the 2-core machine is shared, so every comparison is interleaved: each backend in
turn in each of ``--repeats`` rounds, medians):

- ``phases``: member-updates/s (one member-update = one SAC gradient step of one member) of one training phase on
  Pendulum-sized transitions (3 observations, 1 action, batch 256), per shape in :data:`SHAPES` (the [128] start,
  mixed widths, and the [64, 64] / [128, 128] members growth reaches; one agent alone), for ``sequential``,
  ``stacked`` and ``fused``; the useful matmul GFLOP/s (:func:`update_flops`) as a share of the FP32 matmul peak
  (``trainer_speed.matmul_gflops``), measured in every round beside the backends (the median of the rounds').
- ``runs``: a default SEARL run on Pendulum-v1 with 4 members and ``--budget`` interactions (uniformly random
  operators), SAC with the stacked and with the fused trainer, and TD3 (its ``auto``: fused): wall seconds and
  training seconds per 1,000 interactions.

    python benchmarks/speed/sac_speed.py --repeats 5 --budget 8000
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from trainer_speed import first_call_s, matmul_gflops, timed_rate

from autorl_gym import SEARLEnv
from autorl_gym.algorithms.sac import FusedSACTrainer, SACAgent, SACConfig, SequentialSACTrainer, StackedSACTrainer
from autorl_gym.replay import ReplayMemory

OBS_DIM, ACT_DIM = 3, 1  # Pendulum-v1
SHAPES: dict[str, list[list[int]]] = {
    "4 x [128]": [[128]] * 4,
    "4 x [128..192]": [[128], [144], [160], [192]],
    "4 x [64, 64]": [[64, 64]] * 4,
    "4 x [128, 128]": [[128, 128]] * 4,
    "1 x [128]": [[128]],
    "1 x [256, 256]": [[256, 256]],
}
"""Members per shape: SEARL's start ([128]), widened members, the two-layer shapes growth reaches, one agent alone
(``[256, 256]``: SB3's network, ``--method single``)."""


def update_flops(hidden: list[int], obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, batch: int = 256) -> float:
    """Matmul FLOPs of one SAC update of one member (a layer ``i -> o`` on ``B`` rows: ``2 B i o`` forward, as much
    for its weight gradient and for its input gradient, not needed at a data input).

    The actor forward at the batch's and at the next observations, both target critics forward, both critics
    forward and backward (weights), both (updated) critics forward and back to their action input (input gradients
    at every layer), the actor backward (weights). Useful work only: no padding, no elementwise work.
    """
    actor = list(zip([obs_dim, *hidden], [*hidden, 2 * act_dim]))
    critic = list(zip([obs_dim + act_dim, *hidden], [*hidden, 1]))

    def forward(dims):
        return sum(2 * batch * i * o for i, o in dims)

    def backward_weights(dims):
        return forward(dims) + forward(dims[1:])

    return 2 * forward(actor) + backward_weights(actor) + 2 * (forward(critic) * 4 + backward_weights(critic))


def make_replay(rng: np.random.Generator) -> ReplayMemory:
    n = 20_000
    replay = ReplayMemory(n, (OBS_DIM,), (ACT_DIM,))
    replay.add(rng.normal(size=(n, OBS_DIM)), rng.uniform(-2, 2, (n, ACT_DIM)), rng.normal(size=n),
               rng.normal(size=(n, OBS_DIM)), (rng.random(n) < 0.01).astype(np.float32))  # fmt: skip
    return replay


def make_agents(hidden: list[list[int]]) -> list[SACAgent]:
    g = torch.Generator().manual_seed(0)
    low, high = -2 * np.ones(ACT_DIM, np.float32), 2 * np.ones(ACT_DIM, np.float32)
    return [SACAgent(OBS_DIM, low, high, h, generator=g) for h in hidden]


def phases(args) -> None:
    cfg = SACConfig()
    replay = make_replay(np.random.default_rng(0))
    trainers = {
        "sequential": SequentialSACTrainer(cfg),
        "stacked": StackedSACTrainer(cfg, max_width=None),
        "fused": FusedSACTrainer(cfg),
    }
    rows = []
    for shape, hidden in SHAPES.items():
        agents = make_agents(hidden)
        for trainer in trainers.values():
            first_call_s(trainer, agents, replay)  # warm-up
        rates: dict[str, list[float]] = {name: [] for name in trainers}
        peaks = []
        for r in range(args.repeats):
            peaks.append(matmul_gflops(1))
            for name, trainer in trainers.items():
                rates[name].append(timed_rate(trainer, agents, replay, args.steps, r))
        med = {name: statistics.median(v) for name, v in rates.items()}
        peak = statistics.median(peaks)
        flops = sum(update_flops(h) for h in hidden) / len(hidden)
        share = {name: 100 * v * flops / 1e9 / peak for name, v in med.items()}
        rows.append((shape, med, share, peak))
        print(f"{shape}: peak {peak:.1f} GFLOP/s, " + ", ".join(f"{n} {v:,.0f}" for n, v in med.items()), flush=True)
    print()
    print("| members | sequential (updates/s) | stacked | fused | fused / stacked | fused / sequential | FP32 peak "
          "| of peak: sequential, stacked, fused |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for shape, med, share, peak in rows:
        seq, st, fu = med["sequential"], med["stacked"], med["fused"]
        shares = ", ".join(f"{share[name]:.1f} %" for name in ("sequential", "stacked", "fused"))
        print(f"| {shape} | {seq:,.0f} | {st:,.0f} | {fu:,.0f} | {fu / st:.2f}x | {fu / seq:.2f}x | "
              f"{peak:.1f} GFLOP/s | {shares} |")  # fmt: skip


def run_seconds(algorithm: str, trainer: str, budget: int) -> tuple[float, float, int, str]:
    """(wall s, training s, interactions, backend) of a default 4-member Pendulum-v1 run, random operators."""
    env = SEARLEnv(task="Pendulum-v1", algorithm=algorithm, population_size=4, budget=budget, trainer=trainer)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    _, info = env.reset(seed=0)
    train, done = 0.0, False
    while not done:
        _, _, done, _, info = env.step(rng.integers(0, 5, size=4))
        train += env.last_timings["train"]
    wall = time.perf_counter() - t0
    backend = env.trainer_backend
    env.close()
    return wall, train, int(info["interactions"]), backend


def runs(args) -> None:
    setups = {"SAC, stacked": ("sac", "stacked"), "SAC, fused": ("sac", "fused"), "TD3 (auto)": ("td3", "auto")}
    walls: dict[str, list[float]] = {name: [] for name in setups}
    trains: dict[str, list[float]] = {name: [] for name in setups}
    for r in range(args.repeats):
        for name, (algorithm, trainer) in setups.items():
            wall, train, interactions, backend = run_seconds(algorithm, trainer, args.budget)
            walls[name].append(1000 * wall / interactions)
            trains[name].append(1000 * train / interactions)
            print(f"round {r + 1}: {name} ({backend}): {wall:.1f} s, training {train:.1f} s, "
                  f"{interactions:,} interactions", flush=True)  # fmt: skip
    print()
    print("| run | wall s per 1,000 interactions | training s per 1,000 | x TD3 (wall) |")
    print("|---|---|---|---|")
    td3 = statistics.median(walls["TD3 (auto)"])
    for name in setups:
        wall, train = statistics.median(walls[name]), statistics.median(trains[name])
        print(f"| {name} | {wall:.2f} | {train:.2f} | {wall / td3:.1f}x |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100, help="updates per timed phase")
    parser.add_argument("--budget", type=int, default=8000, help="interactions of each timed run")
    parser.add_argument("--tables", nargs="+", default=["phases", "runs"], choices=["phases", "runs"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, {time.strftime('%Y-%m-%d')}")
    if "phases" in args.tables:
        phases(args)
    if "runs" in args.tables:
        runs(args)


if __name__ == "__main__":
    main()
