"""Meta-steps per second of the vectorised meta-environment against M one-at-a-time SEARLEnvs.

At the controller preset (``agents.CHEAP_META_EPISODE``: 4 members of [32], Pendulum-v1), one torch thread: for M
runs, ``--generations`` meta-steps after a reset, (a) one ``gym.make_vec(..., num_envs=M)`` and (b) M
``SEARLEnv``s stepped one after another; the two interleaved over ``--repeats`` rounds, medians printed. The share
of the vector env's step time in training (the backend's calls), evaluation (the rollouts) and the rest
(mutation, selection, bookkeeping: Python) is measured by timing those calls.

    python benchmarks/vector_env.py --sizes 1 8 32 64
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

import autorl_gym  # noqa: F401
from agents import CHEAP_META_EPISODE
from autorl_gym import SEARLEnv
from autorl_gym import vector_env as vector_module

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32, 64])
    parser.add_argument("--generations", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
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
