"""Torch devices: one clear error for a device this machine lacks."""

from __future__ import annotations

import torch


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
