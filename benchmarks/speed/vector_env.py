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

A meta-episode's cost is heavy-tailed (one seed's run grows to three layers and costs five times another's), so
``--seeds K`` (8) seeds are measured: one at a time seeds ``0 .. K - 1``, and as ``ceil(K / M)`` vector envs of M runs
(run i of the one from seed s: seed ``s + i``), so both ways cover the same ``ceil(K / M) * M`` seeds; ``--ways``
keeps one way only. Per row: meta-episodes per CPU hour (all of them over all the CPU time), the shares of training
and evaluation, training's GFLOP/s, and the ceiling: the meta-episodes per CPU hour if training's useful FLOPs ran at
the FP32 peak with the rest of the time unchanged (how far training speed alone can go). The CPU seconds per seed
follow in HTML comments.

    python benchmarks/speed/vector_env.py --full --sizes 8 32 --task Pendulum-v1

``--before REV``: the same measurement of the code of git revision ``REV`` beside today's code in the same run. REV
is checked out in a temporary worktree (removed at the end); this script, from this tree, measures each code in its
own process, with the code's folder first on ``PYTHONPATH`` (the process refuses to measure if ``autorl_gym`` or
``agents`` were imported from anywhere else), alternating before and after over ``--repeats`` rounds (1) so drift
falls on both. Each run's fingerprint (a hash of every generation's fitness) shows whether both codes ran the same
meta-episodes ("same results").

    python benchmarks/speed/vector_env.py --full --sizes 1 --seeds 8 --ways serial --before 838a39d
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import agents
import autorl_gym
from agents import CHEAP_META_EPISODE
from autorl_gym import SEARLEnv
from autorl_gym import vector_env as vector_module
from autorl_gym.algorithms.td3 import TD3Config
from autorl_gym.app.benchmark import BENCHMARK
from autorl_gym.executors import serial as serial_executor

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_scale import update_flops  # noqa: E402
from trainer_speed import matmul_gflops  # noqa: E402

SETTINGS = {**CHEAP_META_EPISODE, "task": "Pendulum-v1", "budget": 10**7}


class Timed:
    """Wraps a function, adding the time it took by ``clock`` (wall time; or ``time.process_time``) to ``total``."""

    def __init__(self, fn, clock=time.perf_counter):
        self.fn, self.clock, self.total = fn, clock, 0.0

    def __call__(self, *args, **kwargs):
        start = self.clock()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total += self.clock() - start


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


class TrainingCount:
    """The process CPU time of every patched trainer's ``train`` and the useful matmul FLOPs of the updates it
    ran (each member's shape at the time, times the phase's steps)."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.cpu = self.flops = 0.0
        self.widths: list[int] = []

    def patch(self, envs) -> None:
        """Count the training of every env's trainer not patched yet (a run restarted by the vector env has a new
        one, and the vector env trains every run with run 0's)."""
        for env in envs:
            trainer = env.searl.trainer
            if "train" not in vars(trainer):
                trainer.train = self._counted(trainer.train)

    def _counted(self, fn):
        batch = TD3Config().batch_size

        def train(agents, replays, steps, seeds, *args, **kwargs):
            self.flops += steps * sum(update_flops(a.hidden_sizes, self.obs_dim, self.act_dim, batch) for a in agents)
            self.widths += [sum(a.hidden_sizes) for a in agents]
            start = time.process_time()
            try:
                return fn(agents, replays, steps, seeds, *args, **kwargs)
            finally:
                self.cpu += time.process_time() - start

        return train


def count_evaluation() -> Timed | None:
    """``evaluate_members`` timed where the serial executor and the vector env call it (``None`` where a code
    has none: its evaluation share is not known)."""
    fn = getattr(serial_executor, "evaluate_members", None)
    if fn is None:
        return None
    timed = Timed(fn, clock=time.process_time)
    for module in (serial_executor, vector_module):
        if getattr(module, "evaluate_members", None) is fn:
            module.evaluate_members = timed
    return timed


def action_stream(seed: int) -> np.random.Generator:
    """The uniform actions of the run of ``seed``, the same stream whichever way it is stepped: how much a run's
    networks grow, and so what its generations cost, depends on them (one run's last generation 1.6, another's
    49 GFLOP)."""
    return np.random.default_rng([0, seed])


def fitness_bytes(env) -> bytes:
    """The float64 bytes of the run's members' latest fitness (``SEARL.fitness``): a run's fingerprint hashes
    those of its start population and of every generation."""
    return np.asarray(env.searl.fitness, dtype=np.float64).tobytes()


def serial_run(seed: int, task: str, evaluation: Timed | None) -> dict:
    """One whole meta-episode (seed ``seed``) in one ``SEARLEnv``."""
    settings = {**BENCHMARK.settings, "task": task}
    env = SEARLEnv(**settings)
    env.reset(seed=seed)
    spec = env.searl.spec
    training = TrainingCount(spec.obs_dim, spec.action_dim)
    training.patch([env])
    rng = action_stream(seed)
    digest = hashlib.sha256(fitness_bytes(env))
    generations, done = 0, False
    eval_start, start = evaluation.total if evaluation else 0.0, time.process_time()
    while not done:
        _, _, terminated, truncated, _ = env.step(rng.integers(0, 5, size=settings["population_size"]))
        digest.update(fitness_bytes(env))
        generations += 1
        done = terminated or truncated
    cpu = time.process_time() - start
    env.close()
    return {"seed": seed, "generations": generations, "cpu": cpu, "train_cpu": training.cpu,
            "eval_cpu": evaluation.total - eval_start if evaluation else None, "flops": training.flops,
            "fingerprint": digest.hexdigest()[:12]}  # fmt: skip


def vector_runs(m: int, first_seed: int, task: str, evaluation: Timed | None) -> dict:
    """The meta-episodes of seeds ``first_seed .. first_seed + m - 1`` as one vector env: useful run-generations
    (those of a run's first meta-episode; a run that ends early is restarted and stepped along, which counts as
    time but not as generations)."""
    settings = {**BENCHMARK.settings, "task": task}
    venv = gym.make_vec("autorl_gym/SEARL-v0", num_envs=m, **settings)
    venv.reset(seed=first_seed)  # run i: seed first_seed + i
    spec = venv.envs[0].searl.spec
    training = TrainingCount(spec.obs_dim, spec.action_dim)
    training.patch(venv.envs)
    rngs = [action_stream(first_seed + i) for i in range(m)]
    digests = [hashlib.sha256(fitness_bytes(env)) for env in venv.envs]
    finished, generations = np.zeros(m, dtype=bool), 0
    eval_start, start = evaluation.total if evaluation else 0.0, time.process_time()
    while not finished.all():
        actions = np.stack([rng.integers(0, 5, size=settings["population_size"]) for rng in rngs])
        _, _, terminated, truncated, _ = venv.step(actions)
        for i in np.flatnonzero(~finished):
            digests[i].update(fitness_bytes(venv.envs[i]))
        generations += int((~finished).sum())
        finished |= terminated | truncated
        training.patch(venv.envs)
    cpu = time.process_time() - start
    venv.close()
    return {"first_seed": first_seed, "runs": m, "generations": generations, "cpu": cpu,
            "train_cpu": training.cpu, "eval_cpu": evaluation.total - eval_start if evaluation else None,
            "flops": training.flops, "width": statistics.median(training.widths),
            "fingerprints": [d.hexdigest()[:12] for d in digests]}  # fmt: skip


def seeds_of(m: int, seeds: int) -> int:
    """How many seeds size ``m`` covers: ``ceil(seeds / m)`` vector envs of ``m`` runs, and the same seeds one at
    a time."""
    return -(-seeds // m) * m


def imported_from(root: Path) -> dict[str, str]:
    """Where ``autorl_gym`` and ``agents`` were imported from; exits with one clear error unless under ``root``."""
    where = {name: Path(module.__file__).resolve() for name, module in (("autorl_gym", autorl_gym), ("agents", agents))}
    for name, path in where.items():
        if not path.is_relative_to(root.resolve()):
            raise SystemExit(
                f"error: the worker for {root} imported {name} from {path}, not from {root} (PYTHONPATH did not win "
                "over the installed package): its measurement would not be of that code"
            )
    return {name: str(path) for name, path in where.items()}


def worker(root: Path, sizes: list[int], seeds: int, ways: list[str], task: str) -> None:
    """The measurement of the code under ``root`` (this process imported it): one JSON line on stdout."""
    out: dict = imported_from(root)
    evaluation = count_evaluation()
    if "serial" in ways:
        out["serial"] = [serial_run(s, task, evaluation) for s in range(max(seeds_of(m, seeds) for m in sizes))]
    if "vector" in ways:
        out["vector"] = {
            str(m): [vector_runs(m, first, task, evaluation) for first in range(0, seeds_of(m, seeds), m)]
            for m in sizes
        }
    print(json.dumps(out), flush=True)


def git(root: Path, *args: str) -> str:
    """``git args`` in ``root``; exits with git's message if it fails."""
    proc = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"error: git {' '.join(args)} failed: {proc.stderr.strip()}")
    return proc.stdout.strip()


@contextlib.contextmanager
def checkout(root: Path, rev: str):
    """A detached worktree of ``rev`` in a temporary folder, removed at the end: ``(its path, the commit)``."""
    commit = git(root, "rev-parse", "--verify", f"{rev}^{{commit}}")
    tmp = Path(tempfile.mkdtemp(prefix="vector_env_before_"))
    tree = tmp / "tree"
    try:
        git(root, "worktree", "add", "--detach", str(tree), commit)
        yield tree, commit
    finally:
        if tree.exists():
            git(root, "worktree", "remove", "--force", str(tree))
        shutil.rmtree(tmp, ignore_errors=True)


def run_worker(root: Path, args: argparse.Namespace) -> dict:
    """This script, from this tree, measuring the code under ``root`` in a fresh process (``root`` first on
    ``PYTHONPATH``, so ahead of the editable install)."""
    path = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH", "")) if p)
    command = [sys.executable, str(Path(__file__).resolve()), "--full", "--worker-json", str(root),
               "--task", args.task, "--seeds", str(args.seeds), "--ways", *args.ways,
               "--sizes", *map(str, args.sizes)]  # fmt: skip
    proc = subprocess.run(command, env={**os.environ, "PYTHONPATH": path}, cwd=root, stdout=subprocess.PIPE, text=True)
    if proc.returncode:
        raise SystemExit(f"error: the worker for {root} failed (exit status {proc.returncode}; its errors are above)")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(result["autorl_gym"]).is_relative_to(root.resolve()):
        raise SystemExit(f"error: the worker for {root} measured autorl_gym from {result['autorl_gym']}")
    return result


def pooled(results: list[dict], way: str, m: int, n: int) -> dict:
    """The totals of one row over every round: ``n`` seeds one at a time, or as vector envs of ``m`` runs;
    ``fingerprints``: per seed, the set of fingerprints its rounds gave."""
    runs = [r for result in results for r in (result["serial"][:n] if way == "serial" else result["vector"][str(m)])]
    total = {key: sum(r[key] for r in runs) for key in ("generations", "cpu", "train_cpu", "flops")}
    evals = [r["eval_cpu"] for r in runs]
    total["eval_cpu"] = None if None in evals else sum(evals)
    total["episodes"] = n * len(results)
    fingerprints: dict[int, set[str]] = {}
    for r in runs:
        for seed, fingerprint in (
            [(r["seed"], r["fingerprint"])] if way == "serial" else enumerate(r["fingerprints"], r["first_seed"])
        ):
            fingerprints.setdefault(seed, set()).add(fingerprint)
    return {**total, "fingerprints": fingerprints, "runs": runs}


def same_results(a: dict, b: dict) -> int:
    """How many seeds gave one and the same fingerprint in every round of both."""
    return sum(
        len(a["fingerprints"][s]) == 1 and a["fingerprints"][s] == b["fingerprints"].get(s) for s in a["fingerprints"]
    )


def per_seed(label: str, row: dict, way: str) -> str:
    """The CPU seconds of every run (one at a time) or vector env, mean over rounds: the heavy tail."""
    key = "seed" if way == "serial" else "first_seed"
    cells = []
    for k in sorted({r[key] for r in row["runs"]}):
        runs = [r for r in row["runs"] if r[key] == k]
        cpu = statistics.mean(r["cpu"] for r in runs)
        if way == "serial":
            cells.append(f"{k}: {cpu:.1f} s, {runs[0]['generations']} gen, {'/'.join(sorted(row['fingerprints'][k]))}")
        else:
            cells.append(f"seeds {k}-{k + runs[0]['runs'] - 1}: {cpu:.1f} s, median width {runs[0]['width']:.0f}")
    return f"<!-- {label}, {'per seed' if way == 'serial' else 'per vector env'}: " + "; ".join(cells) + " -->"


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


def matmul_peak(sizes: list[int], task: str) -> float:
    """The FP32 matmul peak per CPU second, printed with the rate at training updates' own shapes."""
    peak = matmul_gflops(7, clock=time.process_time)
    batch, members = TD3Config().batch_size, BENCHMARK.settings["population_size"]
    print(f"\n{task}, FP32 matmul peak {peak:.1f} GFLOP/s per CPU second (1024x1024, median of 7, 1 thread)")
    for width in (32, 64, 128):
        for m in sorted({1, *sizes}):
            rate = shape_gflops(batch, width, m * members)
            print(f"- at an update's shape, {m * members} x [{batch}, {width}] @ [{width}, {width}] in one bmm: "
                  f"{rate:.1f} GFLOP/s ({100 * rate / peak:.0f} % of peak)")  # fmt: skip
    return peak


def full_comparison(args: argparse.Namespace) -> None:
    root = Path(git(Path(__file__).resolve().parent, "rev-parse", "--show-toplevel"))
    with contextlib.ExitStack() as stack:
        codes = {"after": root}
        if args.before:
            tree, commit = stack.enter_context(checkout(root, args.before))
            codes = {"before": tree, "after": root}
        peak = matmul_peak(args.sizes, args.task)
        results: dict[str, list[dict]] = {code: [] for code in codes}
        for round_ in range(args.repeats):
            for code in list(codes)[:: 1 if round_ % 2 == 0 else -1]:  # alternate, so drift falls on both
                start = time.perf_counter()
                results[code].append(run_worker(codes[code], args))
                wall = time.perf_counter() - start
                print(f"round {round_ + 1}/{args.repeats}, {code}: {wall:.0f} s", file=sys.stderr, flush=True)
    names = {"after": "this tree" if not args.before else "after"}
    print()
    if args.before:
        names["before"] = f"before ({commit[:7]})"
        print(f"<!-- before: {commit} (autorl_gym from {results['before'][0]['autorl_gym']}); after: this tree, "
              f"{'with' if git(root, 'status', '--porcelain') else 'no'} uncommitted changes (autorl_gym from "
              f"{results['after'][0]['autorl_gym']}) -->")  # fmt: skip
    print(f"<!-- {args.seeds} seeds (size M covers ceil(seeds / M) * M), {args.repeats} round(s) pooled: totals over "
          "all; the ceiling: training's useful FLOPs at the FP32 peak, the rest of the time unchanged -->")  # fmt: skip
    header = ["code", "way", "seeds", "meta-episodes per CPU hour", "run-generations per CPU s", "training share",
              "evaluation share", "training GFLOP/s", "of peak", "ceiling (meta-episodes per CPU hour)",
              "ceiling speed-up", "vs one at a time"]  # fmt: skip
    if args.before:
        header += ["after/before", "same results"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    specs = []  # (way, M, seeds): one-at-a-time rows once per number of seeds
    for m in args.sizes:
        n = seeds_of(m, args.seeds)
        if "serial" in args.ways and ("serial", 1, n) not in specs:
            specs.append(("serial", 1, n))
        if "vector" in args.ways:
            specs.append(("vector", m, n))
    notes = []
    for way, m, n in specs:
        rows = {code: pooled(results[code], way, m, n) for code in codes}
        for code, r in rows.items():
            rate = r["episodes"] / r["cpu"]
            gflops, ceiling = r["flops"] / r["train_cpu"] / 1e9, r["cpu"] - r["train_cpu"] + r["flops"] / peak / 1e9
            evaluation = "n/a" if r["eval_cpu"] is None else f"{100 * r['eval_cpu'] / r['cpu']:.0f} %"
            serial = pooled(results[code], "serial", 1, n) if way == "vector" and "serial" in args.ways else None
            cells = [names[code], "one at a time" if way == "serial" else f"vector env, M={m}", str(n),
                     f"{3600 * rate:,.0f}", f"{r['generations'] / r['cpu']:.2f}",
                     f"{100 * r['train_cpu'] / r['cpu']:.0f} %", evaluation, f"{gflops:.2f}",
                     f"{100 * gflops / peak:.1f} %", f"{3600 * r['episodes'] / ceiling:,.0f}",
                     f"{r['cpu'] / ceiling:.2f}x",
                     f"{serial['cpu'] / r['cpu']:.2f}x" if serial else "—"]  # fmt: skip
            if args.before:
                before = rows["before"]
                after_before = f"{before['cpu'] / r['cpu']:.2f}x" if code == "after" else "—"
                same = f"{same_results(before, r)}/{n}" if code == "after" else "—"
                cells += [after_before, same]
            print("| " + " | ".join(cells) + " |", flush=True)
            label = f"{names[code]}, {'one at a time' if way == 'serial' else f'vector env M={m}'}"
            notes.append(per_seed(label, r, way))
            notes.append(f"<!-- {label}: {r['generations'] / r['episodes']:.1f} generations per meta-episode, "
                         f"training's useful work {r['flops'] / 1e9 / len(results[code]):,.0f} GFLOP per round"
                         + (f", results as one at a time: {same_results(serial, r)}/{n} seeds" if serial else "")
                         + " -->")  # fmt: skip
            unstable = [s for s, f in r["fingerprints"].items() if len(f) > 1]
            if unstable:
                notes.append(f"<!-- {label}: seeds {unstable} gave different results in different rounds -->")
    if args.before:
        summary = []
        for way, m, n in specs:
            count = same_results(pooled(results["before"], way, m, n), pooled(results["after"], way, m, n))
            summary.append(f"{'one at a time' if way == 'serial' else f'vector env M={m}'} {count}/{n} seeds")
        print(f"\nsame results before and after: {', '.join(summary)}")
    print("\n".join(notes), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32, 64])
    parser.add_argument("--generations", type=int, default=3)
    parser.add_argument("--repeats", type=int, help="rounds (default 2; --full: 1)")
    parser.add_argument("--full", action="store_true", help="whole meta-episodes at the benchmark's preset")
    parser.add_argument("--task", default="Pendulum-v1", help="--full: the task")
    parser.add_argument("--seeds", type=int, help="--full: seeds (8); size M covers ceil(seeds / M) * M")
    parser.add_argument("--ways", nargs="+", choices=["serial", "vector"], help="--full: the ways (both)")
    parser.add_argument("--before", metavar="REV", help="--full: also measure the code of git revision REV")
    parser.add_argument("--worker-json", type=Path, metavar="ROOT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if not args.full and (args.seeds or args.ways or args.before):
        parser.error("--seeds, --ways and --before need --full")
    if min(args.sizes) < 1 or min(args.seeds or 1, args.repeats or 1) < 1:
        parser.error("--sizes, --seeds and --repeats must be positive")
    args.repeats = args.repeats or (1 if args.full else 2)
    args.seeds, args.ways = args.seeds or 8, args.ways or ["serial", "vector"]
    torch.set_num_threads(1)
    if args.worker_json:
        worker(args.worker_json, args.sizes, args.seeds, args.ways, args.task)
        return
    if args.full:
        full_comparison(args)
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
