"""How replay data reaches Ray workers: the executor's mirrors against a replay actor and a FIFO of object refs.

One generation of the paper's HalfCheetah configuration (N=20 members, 2 workers, so 10 members per worker; each
member trains 10,000 updates of batch 100; the population stores 20,000 new transitions; the replay holds
``--replay-rows`` rows) with HalfCheetah-sized rows (17-d observations, 6-d actions: 43 float32, 172 bytes). Per
design it prints the seconds per generation a worker spends getting its data, and the bytes that cross from the
driver (or the replay's process) to each worker:

- ``mirror`` (what ``executor="ray"`` does): the driver sends each worker the generation's new rows once; the
  worker writes them into its own copy of the replay and samples its members' batches locally;
- ``replay actor``: one actor holds the replay; a worker asks it for each member's batches of a block of 100
  updates in one call (bulk sampling, ``phase.DRAW_BLOCK``), 10 x 100 calls per worker and generation (timed on
  ``--calls`` of them and scaled);
- ``FIFO of refs``: the driver keeps one object ref per generation's chunk; a worker gets all of them (zero-copy
  from the local object store) and joins them into one array to sample from.

The local sampling itself (a gather of 100 rows per update), which the mirror and the FIFO both do inside the
worker, is timed once and printed beside them.

    python benchmarks/ray_replay.py
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

ROW_FLOATS = 17 + 6 + 1 + 17 + 1 + 1  # obs, action, reward, next obs, terminated, discount
MEMBERS_PER_WORKER, UPDATES, BATCH, BLOCK, NEW_ROWS = 10, 10_000, 100, 100, 20_000


def timed(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--replay-rows", type=int, default=200_000, help="rows in the replay (10 generations)")
    parser.add_argument("--calls", type=int, default=50, help="replay-actor calls timed (then scaled)")
    args = parser.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=tempfile.mkdtemp(prefix="rr-"), configure_logging=False)
    rng = np.random.default_rng(0)
    replay = rng.standard_normal((args.replay_rows, ROW_FLOATS), dtype=np.float32)
    chunk = rng.standard_normal((NEW_ROWS, ROW_FLOATS), dtype=np.float32)
    row_bytes = ROW_FLOATS * 4

    @ray.remote(num_cpus=1)
    class Worker:
        def __init__(self, rows: int) -> None:
            self.mirror = np.zeros((rows, ROW_FLOATS), np.float32)

        def sync(self, rows: np.ndarray) -> int:  # the mirror: write the new rows into the ring
            self.mirror[: len(rows)] = rows
            return len(rows)

        def from_actor(self, store, calls: int) -> int:  # the replay actor: bulk batches, one call per block
            got = 0
            for k in range(calls):
                got += len(ray.get(store.sample.remote(k)))
            return got

        def from_refs(self, refs: list) -> int:  # the FIFO of refs: every chunk, joined to sample from
            chunks = ray.get(refs)
            return len(np.concatenate(chunks))

        def gather(self, updates: int) -> float:  # local sampling, as a training phase does it
            g = np.random.default_rng(1)
            start = time.perf_counter()
            for _ in range(updates):
                self.mirror[g.integers(0, len(self.mirror), BATCH)]
            return time.perf_counter() - start

    @ray.remote(num_cpus=1)
    class ReplayActor:
        def __init__(self, rows: np.ndarray) -> None:
            self.rows = rows
            self.rng = np.random.default_rng(2)

        def sample(self, _k: int) -> np.ndarray:
            return self.rows[self.rng.integers(0, len(self.rows), BLOCK * BATCH)]

    worker = Worker.remote(args.replay_rows)
    ray.get(worker.sync.remote(replay[:10]))  # started
    calls_per_generation = MEMBERS_PER_WORKER * UPDATES // BLOCK

    mirror_s = timed(lambda: ray.get(worker.sync.remote(chunk)))
    gather_s = ray.get(worker.gather.remote(2_000)) * MEMBERS_PER_WORKER * UPDATES / 2_000

    store = ReplayActor.remote(ray.put(replay))
    ray.get(store.sample.remote(0))
    actor_s = timed(lambda: ray.get(worker.from_actor.remote(store, args.calls))) * calls_per_generation / args.calls

    refs = [ray.put(replay[k : k + NEW_ROWS]) for k in range(0, args.replay_rows, NEW_ROWS)]
    refs_s = timed(lambda: ray.get(worker.from_refs.remote(refs)))
    ray.shutdown()

    mb = 1 / 2**20
    print(f"\nReplay of {args.replay_rows:,} rows of {row_bytes} bytes; per worker and generation: "
          f"{MEMBERS_PER_WORKER} members x {UPDATES:,} updates x batch {BATCH}; {NEW_ROWS:,} new rows.\n")  # fmt: skip
    print("| design | data to each worker per generation | seconds per generation | ")
    print("|---|---|---|")
    print(f"| mirror (kept): the new rows, once | {NEW_ROWS * row_bytes * mb:.1f} MiB | {mirror_s:.3f} |")
    print(f"| replay actor, bulk batches per 100 updates ({calls_per_generation:,} calls; {args.calls} timed) | "
          f"{calls_per_generation * BLOCK * BATCH * row_bytes * mb:,.0f} MiB | {actor_s:.2f} |")  # fmt: skip
    print(f"| FIFO of refs: every chunk, joined | {args.replay_rows * row_bytes * mb:.1f} MiB (zero-copy on one "
          f"node) | {refs_s:.3f} |")  # fmt: skip
    print(f"\nLocal sampling inside the worker (mirror and FIFO): {gather_s:.2f} s per generation "
          f"({MEMBERS_PER_WORKER * UPDATES:,} gathers of {BATCH} rows).")  # fmt: skip


if __name__ == "__main__":
    main()
