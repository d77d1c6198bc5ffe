"""Meta-steps per second of the vectorised meta-environment against M one-at-a-time SEARLEnvs.

At the controller preset (``agents.CHEAP_META_EPISODE``: 4 members of [32], Pendulum-v1), one torch thread: for M
runs, ``--generations`` meta-steps after a reset, (a) one ``gym.make_vec(..., num_envs=M)`` and (b) M
``SEARLEnv``s stepped one after another; the two interleaved over ``--repeats`` rounds, medians printed. The share
of the vector env's step time in training (the backend's calls), evaluation (the rollouts) and the rest
(mutation, selection, bookkeeping: Python) is measured by timing those calls.

    python benchmarks/speed/vector_env.py --sizes 1 8 32 64

``--full``: whole meta-episodes at the controller benchmark's preset (``autorl_gym.app.benchmark.BENCHMARK``: 4 members
of [32] that grow as mutations make them, 20,000 interactions, about 23 generations), the uniform controller
(SEARL), M runs as one vector env against the same M runs one after another, on the shapes real runs reach. The
time is process CPU time (so a machine shared with other work does not inflate it; with one thread it is the
wall time of a quiet core), and training's useful matmul FLOPs (``paper_scale.update_flops`` of every member's
shape and steps) are given per CPU second and as a share of the FP32 matmul peak measured in the same run.

    python benchmarks/speed/vector_env.py --full --sizes 8 32 --task Pendulum-v1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import autorl_gym  # noqa: F401
from agents import CHEAP_META_EPISODE
from autorl_gym import SEARLEnv
from autorl_gym import vector_env as vector_module
from autorl_gym.algorithms.td3 import TD3Config
from autorl_gym.app.benchmark import BENCHMARK

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_scale import update_flops  # noqa: E402
from trainer_speed import matmul_gflops  # noqa: E402

SETTINGS = {**CHEAP_META_EPISODE, "task": "Pendulum-v1", "budget": 10**7}


class Timed:
    """Wraps a function, adding its wall time to ``total``."""

    def __init__(self, fn):
        self.fn, self.total = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - start


def vector_rate(m: int, generations: int, seed: int) -> tuple[float, float, float]:
    """(meta-steps/s, training share, evaluation share) of one vector env of ``m`` runs."""
    venv = gym.make_vec("autorl_gym/SEARL-v0", num_envs=m, **SETTINGS)
    venv.reset(seed=seed)
    evaluate = Timed(vector_module.evaluate_members)
    vector_module.evaluate_members = evaluate
    trainer = venv.envs[0].searl.trainer
    train = Timed(trainer.train)
    for env in venv.envs:
        env.searl.trainer.train = train
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(generations):
        venv.step(rng.integers(0, 5, size=(m, SETTINGS["population_size"])))
    wall = time.perf_counter() - start
    vector_module.evaluate_members = evaluate.fn
    venv.close()
    return m * generations / wall, train.total / wall, evaluate.total / wall


def serial_rate(m: int, generations: int, seed: int) -> float:
    """Meta-steps/s of ``m`` SEARLEnvs stepped one after another."""
    envs = [SEARLEnv(**SETTINGS) for _ in range(m)]
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(generations):
        for env in envs:
            env.step(rng.integers(0, 5, size=SETTINGS["population_size"]))
    wall = time.perf_counter() - start
    for env in envs:
        env.close()
    return m * generations / wall


class CountedTraining:
    """Wraps a trainer's ``train``: the process CPU time it took and the useful matmul FLOPs of the updates it
    ran (each member's shape at the time, times the phase's steps)."""

    def __init__(self, fn, obs_dim: int, act_dim: int) -> None:
        self.fn, self.obs_dim, self.act_dim = fn, obs_dim, act_dim
        self.cpu = self.flops = 0.0
        self.widths: list[int] = []

    def __call__(self, agents, replays, steps, seeds, *args, **kwargs):
        batch = TD3Config().batch_size
        self.flops += steps * sum(update_flops(a.hidden_sizes, self.obs_dim, self.act_dim, batch) for a in agents)
        self.widths += [sum(a.hidden_sizes) for a in agents]
        start = time.process_time()
        try:
            return self.fn(agents, replays, steps, seeds, *args, **kwargs)
        finally:
            self.cpu += time.process_time() - start


def counted(envs) -> CountedTraining:
    """One :class:`CountedTraining` patched into every env's trainer."""
    spec = envs[0].searl.spec
    counter = CountedTraining(envs[0].searl.trainer.train, spec.obs_dim, spec.action_dim)
    for env in envs:
        env.searl.trainer.train = counter
    return counter


def action_streams(m: int, seed: int) -> list[np.random.Generator]:
    """Run i's uniform actions, the same stream whichever way it is stepped: how much a run's networks grow, and
    so what its generations cost, depends on them (one run's last generation 1.6, another's 49 GFLOP)."""
    return [np.random.default_rng([seed, i]) for i in range(m)]


def full_vector(m: int, task: str, seed: int) -> dict:
    """M whole meta-episodes as one vector env: useful run-generations (those of a run's first meta-episode; a
    run that ends early is restarted and stepped along, which counts as time but not as generations)."""
    settings = {**BENCHMARK.settings, "task": task}
    venv = gym.make_vec("autorl_gym/SEARL-v0", num_envs=m, **settings)
    venv.reset(seed=seed)
    counter = counted(venv.envs)
    rngs = action_streams(m, seed)
    finished, generations = np.zeros(m, dtype=bool), 0
    start = time.process_time()
    while not finished.all():
        actions = np.stack([rng.integers(0, 5, size=settings["population_size"]) for rng in rngs])
        _, _, terminated, truncated, _ = venv.step(actions)
        generations += int((~finished).sum())
        finished |= terminated | truncated
    cpu = time.process_time() - start
    venv.close()
    return {"generations": generations, "cpu": cpu, "train_cpu": counter.cpu, "flops": counter.flops,
            "width": statistics.median(counter.widths)}  # fmt: skip


def full_serial(m: int, task: str, seed: int) -> dict:
    """The same M meta-episodes (seeds ``seed .. seed + M - 1``), one ``SEARLEnv`` after another."""
    settings = {**BENCHMARK.settings, "task": task}
    rngs = action_streams(m, seed)
    generations, cpu, train_cpu, flops = 0, 0.0, 0.0, 0.0
    for i, rng in enumerate(rngs):
        env = SEARLEnv(**settings)
        env.reset(seed=seed + i)
        counter = counted([env])
        done = False
        start = time.process_time()
        while not done:
            _, _, terminated, truncated, _ = env.step(rng.integers(0, 5, size=settings["population_size"]))
            generations += 1
            done = terminated or truncated
        cpu += time.process_time() - start
        train_cpu, flops = train_cpu + counter.cpu, flops + counter.flops
        env.close()
    return {"generations": generations, "cpu": cpu, "train_cpu": train_cpu, "flops": flops}


def shape_gflops(rows: int, width: int, members: int, repeats: int = 7) -> float:
    """The matmul rate at a training update's own shape: ``members`` products of ``[rows, width] @ [width, width]``
    in one ``torch.bmm`` (a stacked backend's layer), per CPU second, the median of ``repeats``: the ceiling of
    training's rate on these shapes, next to the 1024x1024 peak."""
    a, b = torch.randn(members, rows, width), torch.randn(members, width, width)
    calls = max(1, int(2e8 // (2 * members * rows * width * width)))
    for _ in range(3):
        torch.bmm(a, b)
    rates = []
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(calls):
            torch.bmm(a, b)
        rates.append(calls * 2 * members * rows * width * width / (time.process_time() - t0) / 1e9)
    return statistics.median(rates)


def full_table(sizes: list[int], task: str, seed: int) -> None:
    peak = matmul_gflops(7, clock=time.process_time)
    batch, members = TD3Config().batch_size, BENCHMARK.settings["population_size"]
    print(f"\n{task}, FP32 matmul peak {peak:.1f} GFLOP/s per CPU second (1024x1024, median of 7, 1 thread)")
    for width in (32, 64, 128):
        for m in sorted({1, *sizes}):
            rate = shape_gflops(batch, width, m * members)
            print(f"- at an update's shape, {m * members} x [{batch}, {width}] @ [{width}, {width}] in one bmm: "
                  f"{rate:.1f} GFLOP/s ({100 * rate / peak:.0f} % of peak)")  # fmt: skip
    print()
    print("| M | way | run-generations per CPU s | meta-episodes per CPU hour | training share | training GFLOP/s "
          "| of peak | speed-up |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for m in sizes:
        rows = {"one at a time": full_serial(m, task, seed), "vector env": full_vector(m, task, seed)}
        base = rows["one at a time"]["generations"] / rows["one at a time"]["cpu"]
        per_episode = rows["one at a time"]["generations"] / m
        for way, r in rows.items():
            rate = r["generations"] / r["cpu"]
            gflops, share = r["flops"] / r["train_cpu"] / 1e9, r["train_cpu"] / r["cpu"]
            print(f"| {m} | {way} | {rate:.2f} | {3600 * rate / per_episode:,.0f} | {100 * share:.0f} % "
                  f"| {gflops:.2f} | {100 * gflops / peak:.1f} % | {rate / base:.2f}x |", flush=True)  # fmt: skip
        print(
            f"<!-- M={m}: {per_episode:.1f} generations per meta-episode; median member width "
            f"{rows['vector env']['width']:.0f} units summed over layers; training's useful work "
            f"{rows['one at a time']['flops'] / 1e9:,.0f} GFLOP one at a time, "
            f"{rows['vector env']['flops'] / 1e9:,.0f} GFLOP as a vector env -->",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32, 64])
    parser.add_argument("--generations", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--full", action="store_true", help="whole meta-episodes at the benchmark's preset")
    parser.add_argument("--task", default="Pendulum-v1", help="--full: the task")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.full:
        full_table(args.sizes, args.task, seed=0)
        return
    print(f"<!-- torch {torch.__version__}, 1 thread; CHEAP_META_EPISODE on Pendulum-v1 -->")
    header = "| M | one at a time (meta-steps/s) | vector env (meta-steps/s) | speed-up | vector: training "
    print(header + "| evaluation | rest |")
    print("|---|---|---|---|---|---|---|")
    for m in args.sizes:
        serial, vector, train, evaluate = [], [], [], []
        for round_ in range(args.repeats):
            serial.append(serial_rate(m, args.generations, seed=round_))
            rate, tr, ev = vector_rate(m, args.generations, seed=round_)
            vector.append(rate)
            train.append(tr)
            evaluate.append(ev)
        s, v = statistics.median(serial), statistics.median(vector)
        tr, ev = statistics.median(train), statistics.median(evaluate)
        print(f"| {m} | {s:.2f} | {v:.2f} | {v / s:.1f}x | {100 * tr:.0f} % | {100 * ev:.0f} % | "
              f"{100 * (1 - tr - ev):.0f} % |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
