"""The Ray executor's overhead: per-generation wall time of ``executor="ray"`` against ``executor="serial"``.

Both run the same SEARL config (the paper's defaults; the task, population size and trainer as given) with the same
seed and the same operator codes per generation, so both do the same work; the Ray run starts a local Ray instance
with ``--num-workers`` actors (or joins ``--ray-address``). Timed per run: the executor's start (for Ray:
``ray.init`` and the actors), the first evaluation (``SEARL.start``), then each of ``--generations`` generations
(``SEARL.generation``: mutate, train, evaluate, select) with its train and evaluate phases. With ``--repeats`` > 1
the runs are interleaved (serial, ray, ray, serial, ...), so a drift of the machine's speed hits both alike. Printed:
a Markdown table of the mean times, the overhead of Ray per generation in percent (negative: Ray was faster, its
workers running in parallel), and the resident memory (RSS, now and peak) of each worker actor after the last
generation, read inside the actor (``psutil`` if installed, else ``/proc/self/status``) through a remote call that
also returns its ``os.getpid()``. Torch threads are the config's (serially torch's default, all cores; 1 per worker)
unless ``--torch-threads`` sets them for both: ``--torch-threads 1`` compares one thread against one per worker.

    python benchmarks/speed/ray_overhead.py                                   # HalfCheetah-v5, N=20, 3 generations
    python benchmarks/speed/ray_overhead.py --repeats 3 --num-workers 2       # interleaved repeats
    python benchmarks/speed/ray_overhead.py --population-size 4 --generations 1 --task Pendulum-v1   # a quick check
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import statistics
import sys
import time

import numpy as np
import torch

from autorl_gym.config import SEARLConfig
from autorl_gym.searl import SEARL


def own_memory(_worker=None) -> dict[str, float]:
    """This process's pid and resident memory in MiB, now and peak: run inside a worker actor (``__ray_call__``
    passes the actor's instance as ``_worker``)."""
    pid = os.getpid()
    status = {}
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            status = {key: value.split()[0] for key, _, value in (line.partition(":") for line in f) if value.strip()}
    except OSError:  # not Linux
        pass
    try:
        import psutil

        rss = psutil.Process(pid).memory_info().rss / 2**20
    except ImportError:
        rss = int(status["VmRSS"]) / 1024 if "VmRSS" in status else float("nan")
    if "VmHWM" in status:
        peak = int(status["VmHWM"]) / 1024
    else:
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (2**20 if sys.platform == "darwin" else 1024)
    return {"pid": pid, "rss": rss, "peak": peak}


def one_run(args: argparse.Namespace, executor: str) -> dict:
    """One run of ``--generations`` generations; its times (s) and, for Ray, its workers' memory."""
    kwargs = dict(task=args.task, population_size=args.population_size, executor=executor)
    if args.trainer is not None:
        kwargs["trainer"] = args.trainer
    if args.evaluator is not None:
        kwargs["evaluator"] = args.evaluator
    if args.torch_threads is not None:
        kwargs["torch_threads"] = args.torch_threads
    if executor == "ray":
        kwargs["num_workers"] = args.num_workers
        if args.ray_address is not None:
            kwargs["ray_address"] = args.ray_address
    cfg = SEARLConfig.from_kwargs(**kwargs)
    t0 = time.perf_counter()
    searl = SEARL(cfg, seed=args.seed)
    try:
        startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        searl.start()
        first = time.perf_counter() - t0
        codes = np.random.default_rng(args.seed)
        generations, train, evaluate = [], [], []
        for _ in range(args.generations):
            t0 = time.perf_counter()
            result = searl.generation(codes.integers(0, 5, size=args.population_size))
            generations.append(time.perf_counter() - t0)
            train.append(result.timings["train"])
            evaluate.append(result.timings["evaluate"])
        workers = []
        if executor == "ray":
            ray = searl.executor.ray
            for w, actor in enumerate(searl.executor.actors):
                memory = ray.get(actor.__ray_call__.remote(own_memory))
                workers.append({"worker": w, "slots": searl.executor.slots[w], **memory})
        return {
            "startup": startup,
            "first": first,
            "generations": generations,
            "train": train,
            "evaluate": evaluate,
            "best": max(m.fitness for m in searl.population),
            "trainer": searl.trainer_backend,
            "workers": workers,
        }
    finally:
        searl.close()


def mean_sd(values: list[float]) -> str:
    if len(values) < 2:
        return f"{statistics.fmean(values):.2f}"
    return f"{statistics.fmean(values):.2f} ± {statistics.stdev(values):.2f}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="HalfCheetah-v5")
    parser.add_argument("--population-size", type=int, default=20)
    parser.add_argument("--generations", type=int, default=3, help="timed generations per run (after the first eval)")
    parser.add_argument("--num-workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1, help="runs of each executor, interleaved")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trainer", default=None, help="the config's trainer (default: auto)")
    parser.add_argument("--evaluator", default=None, help="the config's evaluator (default: lockstep)")
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="torch threads (default: torch's own serially, 1 per worker)"
    )
    parser.add_argument("--ray-address", default=None, help="join this Ray cluster instead of starting one")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    serial_threads = args.torch_threads if args.torch_threads is not None else torch.get_num_threads()

    runs: dict[str, list[dict]] = {"serial": [], "ray": []}
    for r in range(args.repeats):
        order = ("serial", "ray") if r % 2 == 0 else ("ray", "serial")
        for executor in order:
            print(f"repeat {r + 1}/{args.repeats}: {executor} ...", file=sys.stderr, flush=True)
            runs[executor].append(one_run(args, executor))

    def pooled(executor: str, key: str) -> list[float]:
        values = [run[key] for run in runs[executor]]
        return [v for vs in values for v in vs] if isinstance(values[0], list) else values

    serial_gen = statistics.fmean(pooled("serial", "generations"))
    ray_gen = statistics.fmean(pooled("ray", "generations"))
    print(f"\n`python {' '.join(shlex.quote(a) for a in sys.argv)}`\n")
    print(
        f"{args.task}, N={args.population_size}, trainer {runs['serial'][0]['trainer']}, "
        f"{args.generations} generation(s) x {args.repeats} repeat(s), seed {args.seed}; torch threads: "
        f"serial {serial_threads}, each Ray worker {args.torch_threads or 1}; {os.cpu_count()} CPU cores\n"
    )
    print("| executor | start (s) | first evaluation (s) | generation (s) | train (s) | evaluate (s) | overhead |")
    print("|---|---|---|---|---|---|---|")
    for executor in ("serial", "ray"):
        label = "serial" if executor == "serial" else f"ray, {args.num_workers} workers"
        overhead = "-" if executor == "serial" else f"{100 * (ray_gen / serial_gen - 1):+.1f} %"
        cells = [mean_sd(pooled(executor, k)) for k in ("startup", "first", "generations", "train", "evaluate")]
        print(f"| {label} | {' | '.join(cells)} | {overhead} |")
    print("\nRay workers after the last generation (last repeat):\n")
    print("| worker | pid | slots | RSS (MiB) | peak RSS (MiB) |")
    print("|---|---|---|---|---|")
    for w in runs["ray"][-1]["workers"]:
        slots = ",".join(map(str, w["slots"]))
        print(f"| {w['worker']} | {w['pid']} | {slots} | {w['rss']:.0f} | {w['peak']:.0f} |")
    best = {e: [f"{run['best']:.1f}" for run in runs[e]] for e in runs}
    print(f"\nbest fitness at the end (serial / ray, per repeat): {best['serial']} / {best['ray']}")


if __name__ == "__main__":
    main()
