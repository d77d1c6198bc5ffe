"""Tournament selection with elitism."""

from __future__ import annotations

import numpy as np


def tournament_select(
    fitness: np.ndarray, tournament_size: int, rng: np.random.Generator, elitism: bool = True
) -> np.ndarray:
    """Indices of the selected members, one per slot.

    Slot 0 is the elite (the best member; the first one on ties) when
    ``elitism``; every other slot is the winner of a tournament among
    ``tournament_size`` members drawn uniformly with replacement. A tournament
    is won by fitness rank; ``nan`` fitness ranks below everything, ``-inf``
    below every finite value.

    :param fitness: fitness of each member, shape ``(N,)``.
    :param tournament_size: k, between 1 and N.
    :param rng: the selection generator.
    :param elitism: keep the best member in slot 0.
    :return: integer array of shape ``(N,)`` with values in ``0..N-1``.
    """
    fitness = np.asarray(fitness, dtype=np.float64)
    n = len(fitness)
    if n < 1:
        raise ValueError("cannot select from an empty population")
    if not 1 <= tournament_size <= n:
        raise ValueError(f"invalid tournament_size={tournament_size}: must be between 1 and the population size {n}")
    # Rank once. numpy sorts nan last, so nan ranks below -inf; the stable sort keeps the first index on ties.
    order = np.argsort(-fitness, kind="stable")
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)  # 0 = best
    selected = np.empty(n, dtype=np.int64)
    start = 0
    if elitism:
        selected[0] = order[0]
        start = 1
    for slot in range(start, n):
        entrants = rng.integers(0, n, size=tournament_size)
        selected[slot] = entrants[np.argmin(rank[entrants])]
    return selected


def truncation_select(fitness: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """PBT's exploit step (truncation selection): indices of the selected members, one per slot.

    Members are ranked by fitness (ranked as in :func:`tournament_select`; the first on ties). The best
    ``N - b`` keep their place in rank order (slot 0 is the best member), and each of the last ``b`` slots is a
    copy of a member drawn uniformly from the top ``b``, where ``b = max(1, floor(fraction * N))``: the bottom
    ``fraction`` is replaced by copies of the top ``fraction``.

    :param fitness: fitness of each member, shape ``(N,)``, ``N >= 2``.
    :param fraction: in (0, 0.5].
    :param rng: the selection generator.
    """
    fitness = np.asarray(fitness, dtype=np.float64)
    n = len(fitness)
    if n < 2:
        raise ValueError(f"truncation selection needs at least 2 members, got {n}")
    if not 0 < fraction <= 0.5:
        raise ValueError(f"invalid truncation fraction={fraction}: must be in (0, 0.5]")
    order = np.argsort(-fitness, kind="stable")
    b = max(1, int(np.floor(fraction * n + 1e-9)))
    copies = order[rng.integers(0, b, size=b)]
    return np.concatenate([order[: n - b], copies]).astype(np.int64)
