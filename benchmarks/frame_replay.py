"""The pixel replay: whole frame stacks (``ReplayMemory`` of uint8) against frames stored once (``FrameReplay``).

Fills both with the same episodes of Atari-shaped stacks (4 x 84 x 84, one new screen per step, as
``FrameStackObservation`` makes them), as n-step transitions the way a SEARL-DQN rollout is stored, and prints the
memory each holds per transition, the time to add one rollout and the time to gather one DQN batch; then checks
that both give the same batches.

    python benchmarks/frame_replay.py --transitions 20000 --rollout 1000 --batch 128
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from autorl_gym.algorithms.dqn import n_step_transitions
from autorl_gym.replay import FrameReplay, ReplayMemory, transition_bytes

SHAPE = (4, 84, 84)


def rollout(rng: np.random.Generator, length: int) -> dict[str, np.ndarray]:
    """One episode of ``length`` steps: the reset screen repeated, then one new screen per step."""
    screens = rng.integers(0, 256, size=(length + 1, *SHAPE[1:]), dtype=np.uint8)
    padded = np.concatenate([np.repeat(screens[:1], SHAPE[0] - 1, axis=0), screens])
    stacks = np.lib.stride_tricks.sliding_window_view(padded, SHAPE[0], axis=0).transpose(0, 3, 1, 2)
    end = np.zeros(length, np.float32)
    end[-1] = 1.0
    return {
        "obs": stacks[:-1], "next_obs": stacks[1:], "actions": rng.integers(0, 6, length),
        "rewards": rng.normal(size=length).astype(np.float32), "terminated": end, "truncated": np.zeros(length),
    }  # fmt: skip


def stored_bytes(replay: ReplayMemory) -> int:
    """Bytes of the filled arrays: every field, and for ``FrameReplay`` the frames written so far."""
    total = sum(getattr(replay, name)[: len(replay)].nbytes for name in replay.fields)
    if isinstance(replay, FrameReplay):
        total += replay.frames[: min(replay.frame_count, replay.frame_capacity)].nbytes
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--transitions", type=int, default=20_000)
    parser.add_argument("--rollout", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    replays = {
        "whole stacks (ReplayMemory, uint8)": ReplayMemory(args.transitions, SHAPE, (), True, np.uint8),
        "frames once (FrameReplay)": FrameReplay(args.transitions, SHAPE),
    }
    add_s: dict[str, list[float]] = {name: [] for name in replays}
    for _ in range(args.transitions // args.rollout):
        t = n_step_transitions(rollout(rng, args.rollout), 3, 0.99)
        for name, replay in replays.items():
            start = time.perf_counter()
            replay.add(t["obs"], t["actions"], t["rewards"], t["next_obs"], t["terminated"], t["discounts"])
            add_s[name].append(time.perf_counter() - start)
    print(f"{args.transitions:,} transitions in rollouts of {args.rollout:,} steps; batches of {args.batch}\n")
    print("| replay | bytes per transition (touched) | add one rollout (ms) | gather one batch (ms) |")
    print("|---|---|---|---|")
    indices = next(iter(replays.values())).sample_indices((args.repeats, args.batch), rng)
    for name, replay in replays.items():
        for idx in indices[:3]:  # warm-up
            replay.gather(idx)
        times = []
        for idx in indices:
            start = time.perf_counter()
            replay.gather(idx)
            times.append(time.perf_counter() - start)
        per = stored_bytes(replay) / len(replay)
        print(f"| {name} | {per:,.0f} | {statistics.median(add_s[name]) * 1e3:.1f} | "
              f"{statistics.median(times) * 1e3:.2f} |")  # fmt: skip
    a, b = (r.gather(indices[0]) for r in replays.values())
    assert all(np.array_equal(a[k], b[k]) for k in a), "the two replays disagree"
    print(f"\nSame batches from both: yes. transition_bytes (the memory check's estimate for pixels): "
          f"{transition_bytes(SHAPE, 1, pixels=True):,.0f} bytes")  # fmt: skip


if __name__ == "__main__":
    main()
