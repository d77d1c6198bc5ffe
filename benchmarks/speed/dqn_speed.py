"""DQN training throughput: the sequential reference vs the stacked backend, on CartPole-sized members.

Member-updates/s (one member-update = one DQN gradient step of one member) of the default Rainbow update (dueling,
noisy, C51 with 51 atoms, double Q, batch 128) for N members of the start network [128] and of mixed widths
(96-192 units, one or two layers, all three activations, as a population reaches after some generations), torch
threads 1 and 2, backends interleaved (median of ``--repeats`` rounds), next to the FP32 matmul peak measured in
the same run and the share of it the update's matmuls reach.

    python benchmarks/speed/dqn_speed.py --threads 1 2 --members 4 10 20 --repeats 5
    python benchmarks/speed/dqn_speed.py --lineage runs/reproduce2/CartPole-v1/searl/seed_0 --points 5

With ``--lineage DIR``, the populations of a real SEARL-DQN run (``DIR/lineage.jsonl``) at ``--points`` generations
evenly spaced along it are timed instead (tiled to ``--members``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from trainer_speed import matmul_gflops, timed_rate  # noqa: E402

from autorl_gym.algorithms.dqn import (
    DQNAgent,  # noqa: E402
    DQNConfig,  # noqa: E402
)
from autorl_gym.algorithms.dqn.sequential import DQNTrainer  # noqa: E402
from autorl_gym.algorithms.dqn.stacked import StackedDQNTrainer  # noqa: E402
from autorl_gym.replay import ReplayMemory  # noqa: E402

OBS, ACTIONS = 4, 2  # CartPole-v1
ACTIVATIONS = ("relu", "elu", "tanh")


def population(n: int, mixed: bool, cfg: DQNConfig) -> list[DQNAgent]:
    rng = np.random.default_rng(n)
    agents = []
    for i in range(n):
        if mixed:
            hidden = [int(rng.choice([96, 128, 144, 160, 192]))] * int(rng.integers(1, 3))
            activation = ACTIVATIONS[i % 3]
        else:
            hidden, activation = [128], "relu"
        agents.append(
            DQNAgent(
                OBS, ACTIONS, hidden, activation=activation, generator=torch.Generator().manual_seed(i), atoms=cfg.atoms
            )  # fmt: skip
        )
    return agents


def from_lineage(lineage: Path, points: int, cfg: DQNConfig) -> list[tuple[int, list[DQNAgent]]]:
    """``(generation, its members as agents)`` at ``points`` generations evenly spaced along a run."""
    records = [json.loads(line) for line in lineage.read_text().splitlines() if line.strip()]
    generations = sorted({r["generation"] for r in records})
    chosen = sorted({generations[round(k * (len(generations) - 1) / max(points - 1, 1))] for k in range(points)})
    out = []
    for g in chosen:
        members = [r for r in records if r["generation"] == g]
        agents = [
            DQNAgent(
                OBS,
                ACTIONS,
                r["hidden_sizes"],
                activation=r["activation"]["value"],
                actor_lr=r["actor_lr"],
                generator=torch.Generator().manual_seed(i),
                atoms=cfg.atoms,
            )  # fmt: skip
            for i, r in enumerate(members)
        ]
        out.append((g, agents))
    return out


def replay_of(size: int = 20_000) -> ReplayMemory:
    rng = np.random.default_rng(0)
    replay = ReplayMemory(size, (OBS,), (), discrete=True)
    replay.add(
        rng.normal(size=(size, OBS)).astype(np.float32), rng.integers(0, ACTIONS, size),
        rng.normal(size=size).astype(np.float32), rng.normal(size=(size, OBS)).astype(np.float32),
        (rng.random(size) < 0.02).astype(np.float32), np.full(size, 0.99**3, np.float32),
    )  # fmt: skip
    return replay


def update_flops(agent: DQNAgent, batch: int) -> float:
    """Matmul FLOPs of one update: each stream's forward on obs, next_obs (online, for double Q) and next_obs
    (target), and the backward's two matmuls of the obs pass; ``2 x batch x in x out`` per layer and pass."""
    total = 0.0
    for net in agent.networks.values():
        dims = [net.in_dim, *net.hidden_sizes, net.out_dim]
        layer = sum(a * b for a, b in zip(dims[:-1], dims[1:]))
        total += 2 * batch * layer * (3 + 2)
    return total


def describe(agents: list[DQNAgent]) -> str:
    return ", ".join(f"{a.hidden_sizes} {a.policy_net.activation}" for a in agents)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--members", type=int, nargs="+", default=[4, 10, 20])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--lineage", type=Path, help="a SEARL-DQN run directory: time its populations")
    parser.add_argument("--points", type=int, default=5)
    args = parser.parse_args()
    cfg = DQNConfig()
    replay = replay_of()
    trainers = {"sequential": DQNTrainer(cfg), "stacked": StackedDQNTrainer(cfg)}
    print("| threads | members | networks | sequential (member-updates/s) | stacked | speed-up | stacked: % of peak |")
    print("|---|---|---|---|---|---|---|")
    for threads in args.threads:
        torch.set_num_threads(threads)
        peak = matmul_gflops(5)
        print(f"<!-- {threads} thread(s): FP32 matmul peak {peak:.1f} GFLOP/s -->", flush=True)
        if args.lineage is not None:
            cases = [
                (len(a), f"generation {g}: " + describe(a), a)
                for g, a in from_lineage(args.lineage / "lineage.jsonl", args.points, cfg)
            ]
        else:
            cases = [
                (n, "mixed 96-192, 1-2 layers" if mixed else "[128]", population(n, mixed, cfg))
                for n in args.members
                for mixed in (False, True)
            ]
        for n, label, agents in cases:
            flops = statistics.mean(update_flops(a, cfg.dqn_batch_size) for a in agents)
            for trainer in trainers.values():  # warm-up
                timed_rate(trainer, agents, replay, 5, 0)
            rates = {name: [] for name in trainers}
            for r in range(args.repeats):
                for name, trainer in trainers.items():
                    rates[name].append(timed_rate(trainer, agents, replay, args.steps, r + 1))
            seq, stk = (statistics.median(rates[name]) for name in trainers)
            share = 100 * stk * flops / 1e9 / peak
            print(f"| {threads} | {n} | {label} | {seq:,.0f} | {stk:,.0f} | {stk / seq:.2f}x | {share:.1f} % "
                  f"(peak {peak:.0f}) |", flush=True)  # fmt: skip
    print(f"\n{time.strftime('%Y-%m-%d %H:%M')}, steps {args.steps}, repeats {args.repeats}")


if __name__ == "__main__":
    main()
