"""What every trainer backend shares about a training phase: the per-member random draws and the statistics.

A member's batches and target-policy noise come from its own seed through
:func:`phase_draws`, whichever backend trains it, so a backend changes speed,
never results (up to float rounding).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from autorl_gym.replay import ReplayMemory

Replays = ReplayMemory | Sequence[ReplayMemory]
"""What a trainer samples from: one replay that every member shares, or one per member (in member order)."""


def member_replays(replay: Replays, n: int) -> list[ReplayMemory]:
    """``replay`` as one replay per member: the shared one ``n`` times, or the given list (checked: ``n`` long)."""
    if isinstance(replay, ReplayMemory):
        return [replay] * n
    replays = list(replay)
    if len(replays) != n:
        raise ValueError(f"{len(replays)} replays for {n} members: give one shared replay or one per member")
    return replays


@dataclass
class TrainStats:
    """What one member's training phase did."""

    steps: int
    value_loss: float
    """The mean loss of the value function: TD3's twin-critic loss, DQN's TD (or C51 cross-entropy) loss."""
    actor_loss: float
    """The mean actor loss (an algorithm without an actor: 0)."""
    diverged: bool


def phase_stats(
    agents, steps: int, critic_sum: torch.Tensor, actor_sum: torch.Tensor, actor_updates: int
) -> list[TrainStats]:
    """Per-member :class:`TrainStats` of a stacked phase from its per-member loss sums ``(M,)``."""
    critic_mean = (critic_sum / max(steps, 1)).cpu().numpy()
    actor_mean = (actor_sum / max(actor_updates, 1)).cpu().numpy()
    stats = []
    for i, agent in enumerate(agents):
        finite = bool(np.isfinite(critic_mean[i]) and np.isfinite(actor_mean[i]))
        stats.append(
            TrainStats(
                steps=steps,
                value_loss=float(critic_mean[i]),
                actor_loss=float(actor_mean[i]),
                diverged=not (finite and agent.parameters_finite()),
            )
        )
    return stats


def batch_to_torch(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v).to(device, non_blocking=True) for k, v in batch.items()}


DRAW_BLOCK = 100  # updates whose batch indices and noise are drawn in one call


def phase_draws(
    replay: ReplayMemory, seed: int, steps: int, batch_size: int, action_dim: int, device: torch.device
) -> Iterator[tuple[int, np.ndarray, torch.Tensor]]:
    """One member's random draws for a training phase of ``steps`` updates, from ``seed``.

    Yields ``(first update, batch indices (n, batch_size), raw target-policy
    noise (n, batch_size, action_dim))`` per block of ``n <= DRAW_BLOCK``
    updates: one numpy and one torch call per block. Every trainer backend
    draws through this, so a member's batches and noise do not depend on the
    backend.
    """
    rng = np.random.default_rng(seed)
    generator = torch.Generator(device=device).manual_seed(int(seed))
    for start in range(0, steps, DRAW_BLOCK):
        n = min(DRAW_BLOCK, steps - start)
        noise = torch.randn((n, batch_size, action_dim), generator=generator, device=device)
        yield start, replay.sample_indices((n, batch_size), rng), noise


GATHER_BYTES = 4 * 2**20  # the observations that one gather of a stacked phase may copy at most


def updates_per_gather(replay: ReplayMemory, rows: int) -> int:
    """How many updates' batches (of ``rows`` transitions each) one gather copies: a few calls for a block of
    small transitions instead of one per update, one per update where an update's observations near
    :data:`GATHER_BYTES` (pixels, large populations)."""
    obs_bytes = 2 * int(np.prod(replay.obs_shape)) * replay.obs_dtype.itemsize  # obs and next_obs
    return max(1, min(DRAW_BLOCK, GATHER_BYTES // max(1, rows * obs_bytes)))


def stacked_draws(
    replay: Replays, seeds, steps: int, batch_size: int, action_dim: int, device: torch.device
) -> Iterator[tuple[int, dict[str, torch.Tensor], torch.Tensor]]:
    """The draws of a stacked phase, update by update: ``(update index, batch, raw noise)``.

    The batch's tensors and the noise ``(M, B, action_dim)`` have one row per
    member, each drawn by the member's own :func:`phase_draws` from its seed and
    its replay (``replay``: one shared by all, or one per member).
    """
    replays = member_replays(replay, len(seeds))
    shared = all(r is replays[0] for r in replays)
    draws = [phase_draws(r, s, steps, batch_size, action_dim, device) for r, s in zip(replays, seeds)]
    per_gather = updates_per_gather(replays[0], len(seeds) * batch_size)
    for blocks in zip(*draws):  # one block of updates, every member's draws
        start = blocks[0][0]
        indices = np.stack([idx for _, idx, _ in blocks], axis=1)  # (n, M, B)
        noises = torch.stack([noise for _, _, noise in blocks], dim=1)  # (n, M, B, act)
        for k in range(len(indices)):
            if shared:  # one gather of every member's rows, for several updates at a time
                if k % per_gather == 0:
                    gathered = batch_to_torch(replays[0].gather(indices[k : k + per_gather]), device)
                batch = {name: values[k % per_gather] for name, values in gathered.items()}
            else:
                rows = [r.gather(idx) for r, idx in zip(replays, indices[k])]
                batch = batch_to_torch({name: np.stack([row[name] for row in rows]) for name in rows[0]}, device)
            yield start + k, batch, noises[k]
