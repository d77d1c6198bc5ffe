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
