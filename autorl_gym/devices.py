"""Torch devices (one clear error for a device this machine lacks) and the CPU threads a run uses."""

from __future__ import annotations

import functools
import logging
import os

import torch

logger = logging.getLogger(__name__)


def check_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device`` that exists here; one ValueError naming it otherwise."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"invalid device={device!r}: not a torch device ({exc})") from exc
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (parsed.index is not None and parsed.index >= count):
            raise ValueError(f"invalid device={device!r}: this machine has {count} CUDA device(s)")
    elif parsed.type != "cpu":
        raise ValueError(f"invalid device={device!r}: must be 'cpu' or a CUDA device ('cuda', 'cuda:1', ...)")
    return parsed


def free_cores() -> int:
    """The cores this process may run on (its CPU affinity) that the machine's load leaves free, at least 1: the
    1-minute load average counts what else is running."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover - no load average on this platform
        load = 0.0
    return max(1, min(cores, round(cores - load)))


@functools.cache
def default_threads() -> int:
    """The torch threads a run uses where ``torch_threads`` is not set: the free cores when the first run of this
    process starts (:func:`free_cores`; chosen once, so that a run's own load never lowers its next reset's), never
    more than torch's own default. A busy machine gets one thread: an oversubscribed core makes small networks'
    updates many times slower (measured: docs/speed.md, "Threads")."""
    threads = min(free_cores(), torch.get_num_threads())
    logger.info("torch_threads=None: %d thread(s) (free cores at the start)", threads)
    return threads
