"""What every algorithm's stacked backends share: grouping members into stacks, and the allocator setting they
measured."""

from __future__ import annotations

import ctypes
import logging
import math
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

from autorl_gym.trainers.phase import Replays, TrainStats, member_replays

logger = logging.getLogger(__name__)


def _limit(name: str, value, auto: int | None) -> int | None:
    """A positive int or None; ``"auto"`` means ``auto``. Anything else: one ValueError naming ``name``."""
    if value == "auto":
        return auto
    if value is not None and not (isinstance(value, int) and value > 0):
        raise ValueError(f"invalid {name}={value!r}: must be a positive int, None or 'auto'")
    return value


MIN_WASTE_FLOPS = 30e6
"""Padding waste per update below which a stack is not split by width (about what one more stack's calls cost per
update at a CPU's matmul rate; docs/speed.md, "What a paper-scale run costs")."""


def _padded_and_useful_flops(agents: Sequence[Any], batch: int) -> tuple[float, float]:
    """Matmul FLOPs of one update of these same-depth agents stacked (padded to the widest) and alone (their own
    widths): forward and two backward matmuls of every network, ``6 x batch x in x out`` a layer."""
    first = agents[0]
    nets = [(net.in_dim, net.out_dim) for net in first.networks.values()]

    def work(hidden: Sequence[int]) -> float:
        return sum(6 * batch * sum(a * b for a, b in zip([i, *hidden], [*hidden, o])) for i, o in nets)

    widest = [max(a.hidden_sizes[l] for a in agents) for l in range(len(first.hidden_sizes))]
    return len(agents) * work(widest), sum(work(a.hidden_sizes) for a in agents)


class SequentialTrainer:
    """A reference backend (``trainer="sequential"``): one member's phase (:attr:`phase`, the algorithm's reference)
    after another, each from its own replay (or the shared one).

    :param cfg: the algorithm's settings.
    :param keep_learner: keep each member's target networks and optimisers between phases
        (``RunConfig.reset_learner=False``).
    """

    name = "sequential"
    phase: Callable[..., TrainStats]
    """One member's phase, ``(agent, replay, steps, cfg, seed, keep)`` (a ``staticmethod``)."""

    def __init__(self, cfg: Any, keep_learner: bool = False) -> None:
        self.cfg = cfg
        self.keep_learner = keep_learner

    def train(self, agents: Sequence[Any], replay: Replays, steps: int, seeds: Sequence[int]) -> list[TrainStats]:
        replays = member_replays(replay, len(agents))
        keep = self.keep_learner
        return [self.phase(a, r, steps, self.cfg, seed, keep) for a, r, seed in zip(agents, replays, seeds)]


class GroupedTrainer:
    """Trains members of equal depth together (one stack per chunk); a member alone in its chunk trains with the
    reference, unless the backend's own update of a one-member stack is the faster (``STACK_LONE_MEMBERS``).

    Subclasses implement :meth:`train_chunk` (a list of same-depth agents at once) and set
    ``AUTO_CHUNK_FLOATS`` / ``AUTO_MAX_WIDTH``, the measured defaults of ``"auto"``.

    :param cfg: the algorithm's settings (its ``batch_size`` sizes the chunks).
    :param chunk_floats: cap on ``2 x members x batch x widest layer`` (the twin-critic stack's
        activation size) per chunk; ``None``: one stack per depth; ``"auto"``: the backend's default on the
        CPU, one stack per depth on a GPU.
    :param max_padding: split a depth's stack by width where its padded matmul work would exceed this multiple
        of the useful work (and waste more than ``MIN_WASTE_FLOPS`` per update); ``None``: never split;
        ``"auto"``: the backend's default.
    :param max_width: on the CPU, members with a hidden layer wider than this train alone
        (compute-bound, so stacking does not pay there); ``None``: always stack; ``"auto"``: the
        backend's default.
    """

    name = "grouped"
    reference: Callable[..., TrainStats]
    """The phase of a member that trains alone: the algorithm's reference, ``(agent, replay, steps, cfg, seed)``
    (a ``staticmethod``)."""
    AUTO_CHUNK_FLOATS: int | None = None
    AUTO_MAX_WIDTH: int | None = None
    AUTO_MAX_PADDING: float | None = None
    STACK_LONE_MEMBERS = False
    """Train a member alone in its chunk with :meth:`train_chunk` (a stack of one) instead of :attr:`reference`."""

    def __init__(
        self,
        cfg: Any,
        chunk_floats: int | None | str = "auto",
        max_width: int | None | str = "auto",
        max_padding: float | None | str = "auto",
    ) -> None:
        self.cfg = cfg
        if max_padding == "auto":
            max_padding = self.AUTO_MAX_PADDING
        if max_padding is not None and not (isinstance(max_padding, (int, float)) and max_padding >= 1):
            raise ValueError(f"invalid max_padding={max_padding!r}: must be a number >= 1, None or 'auto'")
        self.max_padding = max_padding
        self.chunk_floats = _limit("chunk_floats", chunk_floats, self.AUTO_CHUNK_FLOATS)
        self.chunk_floats_on_gpu = None if chunk_floats == "auto" else self.chunk_floats  # measured on the CPU only
        self.max_width = _limit("max_width", max_width, self.AUTO_MAX_WIDTH)

    def chunks(self, agents: Sequence[Any]) -> list[list[int]]:
        """Member indices trained together: same depth, at most ``chunk_floats`` of critic activations.

        Members wider than ``max_width`` train alone (with the reference
        update, or as a stack of one where ``STACK_LONE_MEMBERS``): their matmuls
        are large enough that stacking no longer pays on a CPU (docs/speed.md, "Results: the fused update against
        the reference").
        """
        groups: dict[int, list[int]] = defaultdict(list)
        chunks = []
        for i, agent in enumerate(agents):
            wide = self.max_width is not None and max(agent.hidden_sizes) > self.max_width
            if wide and agent.device.type == "cpu":
                chunks.append([i])
            else:
                groups[len(agent.hidden_sizes)].append(i)
        for depth_group in groups.values():
            for members in self.split_padding(agents, depth_group):
                chunks += self._cap(agents, members)
        return chunks

    def split_padding(self, agents: Sequence[Any], members: list[int]) -> list[list[int]]:
        """Same-depth ``members`` in stacks of similar widths where padding would waste much arithmetic.

        A stack pads every member to its widest layers. Members sorted by their total units join the current
        stack unless that would make the stack's padded matmul work more than ``max_padding`` times its useful
        work *and* waste more than ``MIN_WASTE_FLOPS`` per update (below that, one more stack costs more in calls
        than the padding does: [128]-[192] members stay one stack). ``max_padding=None``: one stack.
        """
        if self.max_padding is None or len(members) < 2:
            return [members]
        order = sorted(members, key=lambda i: (sum(agents[i].hidden_sizes), i))
        stacks, current = [], [order[0]]
        for i in order[1:]:
            trial = current + [i]
            padded, useful = _padded_and_useful_flops([agents[j] for j in trial], self.cfg.batch_size)
            if padded > self.max_padding * useful and padded - useful > MIN_WASTE_FLOPS:
                stacks.append(current)
                current = [i]
            else:
                current = trial
        return [*stacks, current]

    def _cap(self, agents: Sequence[Any], members: list[int]) -> list[list[int]]:
        """``members`` in chunks of at most ``chunk_floats`` twin-critic activations (balanced)."""
        cap = self.chunk_floats if agents[members[0]].device.type == "cpu" else self.chunk_floats_on_gpu
        if cap is None:
            return [members]
        width = max(max(agents[i].hidden_sizes) for i in members)
        size = max(1, cap // (2 * self.cfg.batch_size * width))
        n_chunks = math.ceil(len(members) / size)
        per = math.ceil(len(members) / n_chunks)  # balanced chunks
        return [members[k : k + per] for k in range(0, len(members), per)]

    def train_chunk(self, agents: Sequence[Any], replay: Replays, steps: int, seeds: Sequence[int]) -> list[TrainStats]:
        raise NotImplementedError

    def train(self, agents: Sequence[Any], replay: Replays, steps: int, seeds: Sequence[int]) -> list[TrainStats]:
        stats: list[TrainStats | None] = [None] * len(agents)
        replays = member_replays(replay, len(agents))
        for members in self.chunks(agents):
            if len(members) == 1 and not self.STACK_LONE_MEMBERS:  # nothing to stack: the reference is faster
                i = members[0]
                stats[i] = self.reference(agents[i], replays[i], steps, self.cfg, seeds[i])
                continue
            chunk = [agents[i] for i in members]
            chunk_stats = self.train_chunk(chunk, [replays[i] for i in members], steps, [seeds[i] for i in members])
            for i, s in zip(members, chunk_stats):
                stats[i] = s
        return stats  # type: ignore[return-value]


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed blocks of up to 32 MB in the heap instead of returning them.

    The stacked updates allocate many tensors of 0.1-10 MB per step. By default
    glibc serves each from fresh pages (``mmap``) and gives them back on free, so
    every step pays page faults, a large share of a phase's time
    (measured: docs/speed.md, "Memory allocator"). It
    changes the allocator of the whole process, so it is opt-in
    (``RunConfig.keep_freed_memory``). Only on glibc Linux; returns whether the
    settings were applied.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    # Both, or neither: setting one turns off glibc's adaptive threshold.
    ok = (
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024) == 1 and libc.mallopt(m_trim_threshold, 512 * 1024 * 1024) == 1
    )
    logger.debug("mallopt(M_MMAP_THRESHOLD=32 MB, M_TRIM_THRESHOLD=512 MB): %s", ok)
    return ok
