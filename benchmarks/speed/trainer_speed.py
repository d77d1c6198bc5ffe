"""Trainer and evaluator throughput: the sequential reference vs the stacked backends.

Prints member-updates/s (one member-update = one TD3 gradient step of one
member) for N = 5, 10, 20 members and several architectures, with torch
threads 1 and 2, the median of ``--repeats`` runs, next to the machine's
FP32 matmul GFLOP/s, for the sequential reference, the stacked autograd update
(``StackedTrainer``, ``trainer="stacked"``) and the fused C-kernel update
(``FusedTrainer``, what ``trainer="auto"`` picks on a CPU); then evaluation
steps/s of 20 members, lockstep vs member by member. A plain CleanRL-style TD3 update is timed too, as the
reference point for "a TD3 update on this machine".

    python benchmarks/speed/trainer_speed.py              # full table (~20 min on 2 cores)
    python benchmarks/speed/trainer_speed.py --quick      # N=20, [128] mixed widths, 1 thread
    python benchmarks/speed/trainer_speed.py --interleaved --threads 1 2 --repeats 7   # backends in turn, N=20
    python benchmarks/speed/trainer_speed.py --lone       # one member alone: reference vs a fused stack of 1
    python benchmarks/speed/trainer_speed.py --preset --repeats 5   # the controller preset's update vs its bmms
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from autorl_gym.algorithms.td3 import TD3Agent, TD3Config
from autorl_gym.algorithms.td3.fused import FusedTrainer
from autorl_gym.algorithms.td3.sequential import SequentialTrainer
from autorl_gym.algorithms.td3.stacked import StackedTrainer
from autorl_gym.evaluation import make_task, rollout, rollout_lockstep
from autorl_gym.replay import ReplayMemory

OBS_DIM, ACT_DIM = 17, 6  # HalfCheetah-sized transitions


ACTIVATIONS = ("relu", "elu", "tanh")


def architectures(n: int) -> dict[str, tuple[list[list[int]], list[str]]]:
    """name -> (hidden sizes, activation) per member."""
    relu = ["relu"] * n
    mixed = [ACTIVATIONS[i % 3] for i in range(n)]
    return {
        "[16]": ([[16]] * n, relu),  # next to no arithmetic: the fixed cost of a step alone
        "[128]": ([[128]] * n, relu),
        "[128] mixed widths": ([[128 + 16 * (i % 5)] for i in range(n)], relu),
        "[128] mixed widths + activations": ([[128 + 16 * (i % 5)] for i in range(n)], mixed),
        "[256,256]": ([[256, 256]] * n, relu),
        "[400,300]": ([[400, 300]] * n, relu),
        "mixed depths + activations": ([[[128], [160, 64], [128, 128, 64], [192]][i % 4] for i in range(n)], mixed),
    }


def make_replay(rng: np.random.Generator, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> ReplayMemory:
    replay = ReplayMemory(20_000, (obs_dim,), (act_dim,))
    n = 20_000
    replay.add(
        rng.normal(size=(n, obs_dim)),
        rng.uniform(-1, 1, (n, act_dim)),
        rng.normal(size=n),
        rng.normal(size=(n, obs_dim)),
        (rng.random(n) < 0.01).astype(np.float32),
    )
    return replay


def make_agents(
    hidden: list[list[int]], activations: list[str], seed: int = 0, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM
) -> list[TD3Agent]:
    g = torch.Generator().manual_seed(seed)
    low, high = -np.ones(act_dim, np.float32), np.ones(act_dim, np.float32)
    return [TD3Agent(obs_dim, low, high, h, activation=a, generator=g) for h, a in zip(hidden, activations)]


def first_call_s(trainer, agents, replay) -> float:
    """Seconds of a 5-update warm-up phase (the first fused call also loads or builds the kernels)."""
    t0 = time.perf_counter()
    trainer.train([a.clone() for a in agents], replay, 5, list(range(len(agents))))
    return time.perf_counter() - t0


def timed_rate(trainer, agents, replay, steps: int, r: int) -> float:
    """Member-updates/s of one phase of ``steps`` updates on copies of ``agents`` (seeds of repeat ``r``)."""
    batch = [a.clone() for a in agents]
    t0 = time.perf_counter()
    trainer.train(batch, replay, steps, [100 * r + i for i in range(len(agents))])
    return len(agents) * steps / (time.perf_counter() - t0)


def member_updates_per_s(trainer, agents, replay, steps: int, repeats: int) -> float:
    first_call_s(trainer, agents, replay)  # warm-up
    return statistics.median(timed_rate(trainer, agents, replay, steps, r) for r in range(repeats))


def matmul_gflops(repeats: int, clock=time.perf_counter) -> float:
    """The FP32 matmul peak (1024x1024, the median of ``repeats``), per second of ``clock`` (wall time; or
    ``time.process_time`` on a machine shared with other work)."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    rates = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(10):
            a @ b
        rates.append(10 * 2 * 1024**3 / (clock() - t0) / 1e9)
    return statistics.median(rates)


def plain_td3_updates_per_s(hidden: int, steps: int, repeats: int) -> float:
    """A CleanRL-style TD3 update with nn.Sequential networks (no LayerNorm), the machine's reference point."""

    def mlp(i, o):
        return nn.Sequential(nn.Linear(i, hidden), nn.ReLU(), nn.Linear(hidden, o))

    actor, q1, q2 = mlp(OBS_DIM, ACT_DIM), mlp(OBS_DIM + ACT_DIM, 1), mlp(OBS_DIM + ACT_DIM, 1)
    actor_t, q1_t, q2_t = (copy.deepcopy(m) for m in (actor, q1, q2))
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    q_opt = torch.optim.Adam([*q1.parameters(), *q2.parameters()], lr=1e-3)
    n = 20_000
    obs, act, rew = torch.randn(n, OBS_DIM), torch.rand(n, ACT_DIM) * 2 - 1, torch.randn(n)
    nxt, done = torch.randn(n, OBS_DIM), torch.zeros(n)
    online = [*actor.parameters(), *q1.parameters(), *q2.parameters()]
    target = [*actor_t.parameters(), *q1_t.parameters(), *q2_t.parameters()]

    def step(i):
        idx = torch.randint(0, n, (100,))
        o, a, r, no, d = obs[idx], act[idx], rew[idx], nxt[idx], done[idx]
        with torch.no_grad():
            noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
            na = (torch.tanh(actor_t(no)) + noise).clamp(-1, 1)
            nin = torch.cat([no, na], 1)
            tq = r + 0.99 * (1 - d) * torch.min(q1_t(nin), q2_t(nin)).view(-1)
        qin = torch.cat([o, a], 1)
        loss = nn.functional.mse_loss(q1(qin).view(-1), tq) + nn.functional.mse_loss(q2(qin).view(-1), tq)
        q_opt.zero_grad()
        loss.backward()
        q_opt.step()
        if i % 2 == 0:
            actor_loss = -q1(torch.cat([o, torch.tanh(actor(o))], 1)).mean()
            actor_opt.zero_grad()
            actor_loss.backward()
            actor_opt.step()
            with torch.no_grad():
                for p, tp in zip(online, target):
                    tp.lerp_(p, 0.005)

    for i in range(20):
        step(i)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(steps):
            step(i)
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def evaluation_steps_per_s(n: int, hidden: list[int], repeats: int) -> tuple[float, float]:
    env0 = gym.make("Pendulum-v1")
    g = torch.Generator().manual_seed(0)
    agents = [
        TD3Agent(3, env0.action_space.low, env0.action_space.high, [hidden[0] + 16 * (i % 3)], generator=g)
        for i in range(n)
    ]
    envs = [make_task("Pendulum-v1") for _ in range(n)]
    seq, lock = [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        steps = sum(
            rollout(a, e, np.random.default_rng(r * n + i), 250, 0.1).steps
            for i, (a, e) in enumerate(zip(agents, envs))
        )
        seq.append(steps / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        results = rollout_lockstep(agents, envs, [np.random.default_rng(r * n + i) for i in range(n)], 250, 0.1)
        lock.append(sum(x.steps for x in results) / (time.perf_counter() - t0))
    return statistics.median(seq), statistics.median(lock)


def compare_interleaved(trainers: dict, agents, replay, repeats: int, label: str = "") -> dict[str, float]:
    """Median member-updates/s of each ``name -> (trainer, steps)``, all run in turn in each of ``repeats`` rounds.

    Interleaving makes a drift of the VM's speed hit every backend alike, so
    the ratios are trustworthy even when the absolute rates are not.
    """
    for name, (trainer, _) in trainers.items():
        print(f"{label}{name}: first call {first_call_s(trainer, agents, replay):.0f} s", flush=True)
    rates: dict[str, list[float]] = {name: [] for name in trainers}
    for r in range(repeats):
        for name, (trainer, steps) in trainers.items():
            rates[name].append(timed_rate(trainer, agents, replay, steps, r))
        print(f"{label}round {r + 1}: " + ", ".join(f"{name} {v[-1]:,.0f}" for name, v in rates.items()), flush=True)
    medians = {name: statistics.median(v) for name, v in rates.items()}
    base_name, base = next(iter(medians.items()))
    for name, v in medians.items():
        print(f"{label}median {name}: {v:,.0f} member-updates/s ({v / base:.2f}x {base_name})")
    return medians


def compare_backends(args) -> None:
    """Sequential, autograd and fused in turn, per architecture in ``--archs``, N=20, ``--threads``."""
    replay = make_replay(np.random.default_rng(0))
    cfg = TD3Config()
    for threads in args.threads:
        torch.set_num_threads(threads)
        for name in args.archs or ["[128] mixed widths"]:
            agents = make_agents(*architectures(20)[name])
            trainers = {
                "sequential": (SequentialTrainer(cfg), args.seq_steps),
                "autograd": (StackedTrainer(cfg), args.batched_steps),
                "fused": (FusedTrainer(cfg), args.batched_steps),
            }
            compare_interleaved(trainers, agents, replay, args.repeats, label=f"[threads {threads}, N=20, {name}] ")


def compare_chunk_cap(args) -> None:
    """N=20, [128] mixed widths, one thread: a chunk cap of 2^19 floats (two chunks) vs one stack per depth.

    Sequential, autograd and fused, each with and without the cap, run in turn
    in each of ``--repeats`` rounds; prints every round and the medians.
    """
    torch.set_num_threads(1)
    replay = make_replay(np.random.default_rng(0))
    cfg = TD3Config()
    agents = make_agents(*architectures(20)["[128] mixed widths"])
    trainers = {"sequential": (SequentialTrainer(cfg), args.seq_steps)}
    for backend, trainer_class in (("autograd", StackedTrainer), ("fused", FusedTrainer)):
        for cap in (2**19, None):
            trainers[f"{backend}, chunk_floats={cap}"] = (trainer_class(cfg, chunk_floats=cap), args.batched_steps)
    compare_interleaved(trainers, agents, replay, args.repeats)


LONE_SHAPES = ([32], [64], [32, 32], [64, 64], [128, 128], [128, 128, 128], [256, 256], [400, 300])
"""A member alone at its depth, on the shapes SEARL's runs reach (a [32] start grown by the architecture operator)."""


def compare_lone(args) -> None:
    """One member alone (what a stacked backend meets when no other member has its depth), one thread: the
    reference update against the fused update of a one-member stack, in turn, per shape in :data:`LONE_SHAPES`;
    member-updates/s and useful matmul GFLOP/s (``paper_scale.update_flops``) as a share of the FP32 peak."""
    from paper_scale import update_flops

    torch.set_num_threads(1)
    replay = make_replay(np.random.default_rng(0))
    cfg = TD3Config()
    peak = matmul_gflops(args.repeats)
    print(f"FP32 matmul peak {peak:.1f} GFLOP/s (1024x1024, 1 thread)\n")
    print("| shape | reference (updates/s) | of peak | fused, stack of 1 | of peak | speed-up |")
    print("|---|---|---|---|---|---|")
    for hidden in LONE_SHAPES:
        agents = make_agents([hidden], ["relu"])
        flops = update_flops(hidden, OBS_DIM, ACT_DIM, cfg.batch_size)
        trainers = {"reference": (SequentialTrainer(cfg), args.seq_steps), "fused": (FusedTrainer(cfg), args.seq_steps)}
        rates = compare_interleaved(trainers, agents, replay, args.repeats, label=f"[{hidden}] ")
        ref, fus = rates["reference"], rates["fused"]
        shares = [100 * rate * flops / 1e9 / peak for rate in (ref, fus)]
        print(f"| {hidden} | {ref:,.0f} | {shares[0]:.1f} % | {fus:,.0f} | {shares[1]:.1f} % | {fus / ref:.2f}x |")


PRESET_SHAPES = {
    "[32] (the start)": [[32]] * 4,
    "[128]": [[128]] * 4,
    "[224]": [[224]] * 4,
    "[144, 144]": [[144, 144]] * 4,
    "[176, 160, 176]": [[176, 160, 176]] * 4,
    "3 layers, mixed widths": [[144, 208, 176], [208, 208, 176], [144, 160, 176], [144, 208, 176]],
}
"""The controller preset's 4 TD3 members on Pendulum-v1, at the start and at shapes its meta-episodes grow to (the
last generations of seeds 0-7 of ``vector_env.py --full``)."""


def recorded_bmms(trainer, agents, replay) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]]:
    """The ``torch.bmm`` calls of a 2-update phase (one critic and one actor step), as ``(a, b, out)`` with the
    operands' own layouts (transposed views stay transposed)."""
    calls, bmm = [], torch.bmm

    def record(a, b, out=None):
        calls.append((a.clone().as_strided(a.shape, a.stride()), b.clone().as_strided(b.shape, b.stride()), out))
        return bmm(a, b, out=out) if out is not None else bmm(a, b)

    torch.bmm = record
    try:
        trainer.train([a.clone() for a in agents], replay, 2, list(range(len(agents))))
    finally:
        torch.bmm = bmm
    return [(a, b, None if out is None else torch.empty_like(out)) for a, b, out in calls]


def bmm_seconds(calls, repeats: int) -> float:
    """CPU seconds of the recorded ``bmm`` s run alone, one after another, per update (median of ``repeats``)."""
    times = []
    for _ in range(repeats + 1):
        t0 = time.process_time()
        for _ in range(20):
            for a, b, out in calls:
                torch.bmm(a, b, out=out) if out is not None else torch.bmm(a, b)
        times.append((time.process_time() - t0) / 20 / 2)
    return statistics.median(times[1:])


def compare_preset(args) -> None:
    """The fused update of the controller preset's 4 members (Pendulum-v1: 3-d observations, 1-d actions), one
    thread, at :data:`PRESET_SHAPES`: ms per update, useful matmul GFLOP/s (``paper_scale.update_flops``) as a share
    of the FP32 peak, and the update's own ``bmm`` s timed alone (the same calls and layouts): their rate, their
    share of the update's time and the update's useful rate as a share of theirs."""
    from paper_scale import update_flops

    torch.set_num_threads(1)
    obs_dim, act_dim = 3, 1
    replay = make_replay(np.random.default_rng(0), obs_dim, act_dim)
    cfg = TD3Config()
    peak = matmul_gflops(7, clock=time.process_time)
    print(f"FP32 matmul peak {peak:.1f} GFLOP/s per CPU second (1024x1024, 1 thread)\n")
    print("| members | ms per update | useful GFLOP/s | of peak | its bmms alone: GFLOP/s | bmm share of the update "
          "| update rate / bmm rate |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, hidden in PRESET_SHAPES.items():
        agents = make_agents(hidden, ["relu"] * len(hidden), obs_dim=obs_dim, act_dim=act_dim)
        trainer = FusedTrainer(cfg)
        first_call_s(trainer, agents, replay)
        steps, times = args.batched_steps, []
        for r in range(args.repeats):
            batch = [a.clone() for a in agents]
            t0 = time.process_time()
            trainer.train(batch, replay, steps, [100 * r + i for i in range(len(agents))])
            times.append((time.process_time() - t0) / steps)
        update = statistics.median(times)
        useful = sum(update_flops(h, obs_dim, act_dim, cfg.batch_size) for h in hidden)
        calls = recorded_bmms(trainer, agents, replay)
        bmm_flops = sum(2 * a.shape[0] * a.shape[1] * a.shape[2] * b.shape[2] for a, b, _ in calls) / 2
        alone = bmm_seconds(calls, args.repeats)
        rate, bmm_rate = useful / update / 1e9, bmm_flops / alone / 1e9
        print(f"| {name} | {1e3 * update:.2f} | {rate:.1f} | {100 * rate / peak:.0f} % | {bmm_rate:.1f} "
              f"| {100 * alone / update:.0f} % | {100 * rate / bmm_rate:.0f} % |", flush=True)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seq-steps", type=int, default=40, help="updates per member per timed sequential run")
    parser.add_argument("--batched-steps", type=int, default=150, help="updates per member per timed batched run")
    parser.add_argument("--quick", action="store_true", help="N=20, [128] mixed widths, 1 thread only")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--ns", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--archs", nargs="+", help="only these architectures (names as in the table)")
    parser.add_argument(
        "--interleaved",
        action="store_true",
        help="only N=20: all backends in turn per round (for --archs, --threads); trustworthy ratios",
    )
    parser.add_argument(
        "--chunks",
        action="store_true",
        help="only compare chunk cap vs one stack per depth, autograd and fused (N=20, 1 thread)",
    )
    parser.add_argument(
        "--lone", action="store_true", help="only one member alone: the reference against a fused stack of one"
    )
    parser.add_argument(
        "--preset",
        action="store_true",
        help="only the controller preset's fused update (4 members, Pendulum-v1) at its start and grown shapes",
    )
    args = parser.parse_args()
    if args.preset:
        compare_preset(args)
        return
    if args.lone:
        compare_lone(args)
        return
    if args.chunks:
        compare_chunk_cap(args)
        return
    if args.interleaved:
        compare_backends(args)
        return
    rng = np.random.default_rng(0)
    replay = make_replay(rng)
    cfg = TD3Config()
    thread_counts = [1] if args.quick else args.threads
    ns = [20] if args.quick else args.ns
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads available by default")
    for threads in thread_counts:
        torch.set_num_threads(threads)
        gflops = matmul_gflops(args.repeats)
        plain = plain_td3_updates_per_s(128, 300, args.repeats)
        print(
            f"\n## torch threads = {threads}: FP32 matmul {gflops:.1f} GFLOP/s; "
            f"plain CleanRL-style TD3 [128] update: {plain:.0f} updates/s\n"
        )
        print("| N | architecture | sequential | autograd | speed-up | fused | speed-up |")
        print("|---|---|---|---|---|---|---|")
        for n in ns:
            for name, (hidden, activations) in architectures(n).items():
                if args.quick and name != "[128] mixed widths" or args.archs and name not in args.archs:
                    continue
                agents = make_agents(hidden, activations)
                seq = member_updates_per_s(SequentialTrainer(cfg), agents, replay, args.seq_steps, args.repeats)
                bat = member_updates_per_s(StackedTrainer(cfg), agents, replay, args.batched_steps, args.repeats)
                fus = member_updates_per_s(FusedTrainer(cfg), agents, replay, args.batched_steps, args.repeats)
                row = f"| {n} | {name} | {seq:,.0f} | {bat:,.0f} | {bat / seq:.1f}x | {fus:,.0f} | {fus / seq:.1f}x |"
                print(row, flush=True)
        seq_eval, lock_eval = evaluation_steps_per_s(20, [128], args.repeats)
        print(
            f"\nevaluation, 20 members on Pendulum-v1 ([128]-[160] actors): member by member {seq_eval:,.0f} steps/s, "
            f"lockstep {lock_eval:,.0f} steps/s ({lock_eval / seq_eval:.1f}x)"
        )


if __name__ == "__main__":
    main()
