"""Training speed at the paper's scale: wide, grown populations, against the machine's measured FP32 matmul peak.

The speed work before this script was measured on [128]-[192] networks; real runs grow (a Pendulum run's elite
reaches [500, 500, 500]; the paper's final elites, its table 4, have 1.3-2.8 layers of 357-432 units). This
script times every training backend on populations shaped like that:

- ``wide mix``: N=20 members of 1-3 hidden layers of 256-500 units, mixed activations and learning rates (the
  paper's final architectures);
- ``trajectory``: with ``--lineage DIR``, the architectures of a real run along its generations, read from
  ``DIR/lineage.jsonl`` (anyone can replay their own run); ``--points`` generations evenly spaced are timed.

For each population, backend (sequential reference, stacked autograd, fused C kernels) and torch thread count it
prints member-updates/s (one TD3 gradient step of one member, batch 100, HalfCheetah-sized transitions: 17-d
observations, 6-d actions), the FLOPs of one update counted from the shapes (:func:`update_flops`), the achieved
GFLOP/s and that as a share of the FP32 matmul peak measured in the same run at the same thread count. The
backends are timed in turn within each repeat (interleaved), so a drift of the machine's speed hits all alike.

With a trajectory it then projects the training time of the paper's HalfCheetah run: N=20, 2M interactions,
about 100 generations of 20 x 1,000 steps, each training 20 x 10,000 = 200,000 member-updates; generation k of
the paper's run takes the architectures of the trajectory at the same fraction of its run (members tiled to 20).

    python benchmarks/speed/paper_scale.py --threads 1 2
    python benchmarks/speed/paper_scale.py --lineage runs/cheetah --points 5 --threads 1 2

With a trajectory it also times one generation's evaluation at each point on ``--eval-task`` (HalfCheetah-v5: 20
members x 1,000 lockstep steps with noise, then 10 noise-free validation episodes of the elite) and prints its share
of the generation next to the fused backend's measured training time.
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
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from trainer_speed import ACT_DIM, OBS_DIM, make_replay, matmul_gflops, timed_rate  # noqa: E402

from autorl_gym.algorithms.td3 import (
    TD3Agent,  # noqa: E402
    TD3Config,  # noqa: E402
    make_trainer,  # noqa: E402
)
from autorl_gym.config import ACTIVATIONS  # noqa: E402
from autorl_gym.evaluation import make_task, noise_free_returns, rollout_lockstep  # noqa: E402

BATCH = TD3Config().batch_size
POLICY_DELAY = TD3Config().policy_delay
PAPER_N, PAPER_GENERATIONS, PAPER_UPDATES_PER_MEMBER = 20, 100, 10_000
PAPER_EVAL_STEPS = 1_000  # HalfCheetah: one 1,000-step episode per member and generation (min_eval_steps 250)


def layer_dims(in_dim: int, hidden: list[int], out_dim: int) -> list[tuple[int, int]]:
    sizes = [in_dim, *hidden, out_dim]
    return list(zip(sizes[:-1], sizes[1:]))


def update_flops(hidden: list[int], obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, batch: int = BATCH) -> float:
    """Matmul FLOPs of one TD3 update of one member, averaged over the ``policy_delay`` cycle.

    A linear layer ``i -> o`` on ``B`` rows costs ``2 B i o`` forward, ``2 B i o`` for its weight gradient and
    ``2 B i o`` for its input gradient (not needed at the first layer when the input is data). Per update:

    - critic step: the target actor and both target critics forward on the next observations; both critics
      forward and backward (weights) on the batch;
    - every ``policy_delay``-th update, the actor step: actor forward, critic 1 forward and backward to its
      action input (input gradients only, every layer), actor backward (weights).

    Only what the algorithm needs: elementwise work (LayerNorm, activations, Adam) and the extra work a backend
    may do (padding of stacked members, critic weight gradients of the actor step in autograd) are not counted,
    so the percentage of peak is of useful work.
    """
    actor = layer_dims(obs_dim, hidden, act_dim)
    critic = layer_dims(obs_dim + act_dim, hidden, 1)

    def forward(dims):
        return sum(2 * batch * i * o for i, o in dims)

    def backward_weights(dims):  # weight gradients, and input gradients of every layer but the first
        return sum(2 * batch * i * o for i, o in dims) + sum(2 * batch * i * o for i, o in dims[1:])

    critic_step = forward(actor) + 2 * forward(critic) + 2 * (forward(critic) + backward_weights(critic))
    actor_step = forward(actor) + forward(critic) + forward(critic) + backward_weights(actor)
    return critic_step + actor_step / POLICY_DELAY


def wide_mix(n: int = PAPER_N, seed: int = 0) -> list[tuple[list[int], str, float, float]]:
    """The paper's final architectures: 1-3 layers of 256-500 units, mixed activations and learning rates."""
    rng = np.random.default_rng(seed)
    members = []
    for i in range(n):
        depth = (1, 2, 3, 2)[i % 4]  # 2 layers on average, as the paper's 1.3-2.8
        hidden = [int(rng.integers(256, 501)) for _ in range(depth)]
        hidden[0] = 500 if i == 0 else hidden[0]  # at least one member at the cap
        lr = float(np.exp(rng.uniform(np.log(1e-4), np.log(3e-3))))
        members.append((hidden, ACTIVATIONS[i % 3], lr, lr * float(rng.uniform(0.5, 2.0))))
    return members


def trajectory(lineage: Path, points: int) -> list[tuple[float, list[tuple[list[int], str, float, float]]]]:
    """``points`` generations evenly spaced along a run: (fraction of the run, its members), from lineage.jsonl."""
    records = [json.loads(line) for line in lineage.read_text().splitlines() if line.strip()]
    generations = sorted({r["generation"] for r in records})
    last = generations[-1]
    chosen = sorted({generations[round(k * (len(generations) - 1) / max(points - 1, 1))] for k in range(points)})
    out = []
    for g in chosen:
        members = [
            (r["hidden_sizes"], r["activation"]["actor"], r["actor_lr"], r["critic_lr"])
            for r in records
            if r["generation"] == g
        ]
        out.append((g / max(last, 1), members))
    return out


def build(members, n: int) -> list[TD3Agent]:
    """Agents of the given members, tiled to ``n``."""
    g = torch.Generator().manual_seed(0)
    low, high = -np.ones(ACT_DIM, np.float32), np.ones(ACT_DIM, np.float32)
    agents = []
    for k in range(n):
        hidden, activation, actor_lr, critic_lr = members[k % len(members)]
        agents.append(
            TD3Agent(OBS_DIM, low, high, hidden, activation=activation, actor_lr=actor_lr, critic_lr=critic_lr,
                     generator=g)
        )  # fmt: skip
    return agents


def time_backends(agents, replay, steps: int, repeats: int) -> dict[str, float]:
    """Member-updates/s per backend, the median of ``repeats`` interleaved rounds (after one warm-up each)."""
    trainers = {name: make_trainer(name, TD3Config()) for name in ("sequential", "stacked", "fused")}
    rates: dict[str, list[float]] = {name: [] for name in trainers}
    for trainer in trainers.values():
        trainer.train([a.clone() for a in agents], replay, 3, list(range(len(agents))))
    for r in range(repeats):
        for name, trainer in trainers.items():
            rates[name].append(timed_rate(trainer, agents, replay, steps, r))
    return {name: statistics.median(v) for name, v in rates.items()}


def time_evaluation(agents, task: str) -> float:
    """Seconds of one generation's evaluation work for ``agents`` on ``task`` with the paper's settings: every member
    steps its own task copy for at least 1,000 steps in lockstep (whole episodes, exploration noise 0.1, as
    ``evaluator="lockstep"``), then the elite is validated on 10 noise-free episodes (``test_episodes``)."""
    envs = [make_task(task) for _ in agents]
    rngs = [np.random.default_rng(i) for i in range(len(agents))]
    start = time.perf_counter()
    with torch.no_grad():
        rollout_lockstep(agents, envs, rngs, min_steps=PAPER_EVAL_STEPS, noise=0.1)
        noise_free_returns(agents[0], envs[0], 10, np.random.default_rng(99))
    seconds = time.perf_counter() - start
    for env in envs:
        env.close()
    return seconds


def report(label: str, agents, replay, steps: int, repeats: int, peak: float) -> dict[str, float]:
    flops = statistics.mean(update_flops(a.hidden_sizes) for a in agents)
    rates = time_backends(agents, replay, steps, repeats)
    for name, rate in rates.items():
        achieved = rate * flops / 1e9
        print(
            f"| {label} | {name} | {rate:,.0f} | {flops / 1e6:.2f} | {achieved:.1f} | {100 * achieved / peak:.0f} % | "
            f"{rate / rates['sequential']:.2f}x |",
            flush=True,
        )
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--lineage", type=Path, help="a run directory: time its architectures along the run")
    parser.add_argument("--points", type=int, default=5, help="generations of the trajectory to time")
    parser.add_argument("--steps", type=int, default=40, help="updates per timed phase")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--eval-task", default="HalfCheetah-v5", help="with --lineage: time one generation's evaluation here ('' off)"
    )
    args = parser.parse_args()
    replay = make_replay(np.random.default_rng(0))
    for threads in args.threads:
        torch.set_num_threads(threads)
        peak = matmul_gflops(7)
        print(f"\n### {threads} thread(s): FP32 matmul peak {peak:.1f} GFLOP/s (1024x1024, median of 7)\n")
        print("| population | backend | member-updates/s | MFLOP/update | GFLOP/s | of peak | vs sequential |")
        print("|---|---|---|---|---|---|---|")
        report("wide mix, N=20", build(wide_mix(), PAPER_N), replay, args.steps, args.repeats, peak)
        if args.lineage is None:
            continue
        along, shares = [], []
        for fraction, members in trajectory(args.lineage / "lineage.jsonl", args.points):
            agents = build(members, PAPER_N)
            units = statistics.mean(sum(a.hidden_sizes) for a in agents)
            label = f"{fraction:.0%} of the run, mean hidden units {units:.0f}"
            rates = report(label, agents, replay, args.steps, args.repeats, peak)
            along.append((fraction, rates))
            if args.eval_task:
                evaluation = time_evaluation(agents, args.eval_task)
                training = PAPER_N * PAPER_UPDATES_PER_MEMBER / rates["fused"]
                shares.append((label, evaluation, training))
        for label, evaluation, training in shares:
            print(
                f"\nEvaluation on {args.eval_task}, {label}: {evaluation:.1f} s per generation (20 x 1,000 lockstep "
                f"steps + 10 validation episodes) against {training:.0f} s of fused training: "
                f"{100 * evaluation / (evaluation + training):.1f} % of the generation"
            )
        per_generation = PAPER_N * PAPER_UPDATES_PER_MEMBER
        print(
            f"\nProjected training time of the paper's HalfCheetah run ({PAPER_N} members, {PAPER_GENERATIONS} "
            f"generations of {per_generation:,} member-updates), {threads} thread(s):"
        )
        for name in ("sequential", "stacked", "fused"):
            seconds = 0.0
            for k in range(PAPER_GENERATIONS):
                nearest = min(along, key=lambda point: abs(point[0] - k / (PAPER_GENERATIONS - 1)))
                seconds += PAPER_N * PAPER_UPDATES_PER_MEMBER / nearest[1][name]
            print(f"  {name}: {seconds / 3600:.1f} h")


if __name__ == "__main__":
    main()
