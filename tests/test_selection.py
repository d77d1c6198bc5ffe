"""tournament_select: elitism, tournaments with replacement by fitness rank, nan/-inf handling, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from autorl_gym.selection import tournament_select


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def many_selections(fitness, k, calls=600, seed=0, elitism=True) -> np.ndarray:
    """Winners of the non-elite slots over many calls (one generator, so deterministic)."""
    g = rng(seed)
    start = 1 if elitism else 0
    return np.concatenate([tournament_select(fitness, k, g, elitism=elitism)[start:] for _ in range(calls)])


def test_elite_is_argmax_in_slot_zero():
    fitness = np.array([1.0, 7.0, -3.0, 2.0, 6.9])
    for seed in range(20):
        selected = tournament_select(fitness, 3, rng(seed))
        assert selected[0] == 1


def test_elite_is_first_best_on_ties():
    fitness = np.array([0.0, 5.0, 2.0, 5.0, 5.0])
    for seed in range(20):
        assert tournament_select(fitness, 2, rng(seed))[0] == 1


def test_output_shape_dtype_and_indices_from_population():
    fitness = rng(99).normal(size=7)
    for seed in range(50):
        selected = tournament_select(fitness, 3, rng(seed))
        assert selected.shape == (7,)
        assert np.issubdtype(selected.dtype, np.integer)
        assert selected.min() >= 0 and selected.max() < 7


def test_tournament_size_n_is_with_replacement():
    """k == N draws N entrants WITH replacement (spec: "tournament picks by fitness rank, with
    replacement"), so a slot is the best member with probability 1 - (1 - 1/N)^N, not always."""
    n = 4
    fitness = np.array([3.0, 1.0, 4.0, 2.0])
    winners = many_selections(fitness, n, calls=1000)
    p_best = 1 - (1 - 1 / n) ** n  # 0.684
    assert abs(np.mean(winners == 2) - p_best) < 0.03
    assert np.mean(winners == 1) < 0.01  # the worst wins only if drawn N times: 1/256


def test_tournament_winner_distribution_matches_rank_formula():
    """P(rank r wins) = ((N - r)^k - (N - r - 1)^k) / N^k for k draws with replacement (r = 0 best)."""
    n, k = 5, 3
    fitness = np.array([0.5, 2.0, -1.0, 10.0, 3.0])  # ranks: idx3=0, idx4=1, idx1=2, idx0=3, idx2=4
    rank_of = {3: 0, 4: 1, 1: 2, 0: 3, 2: 4}
    winners = many_selections(fitness, k, calls=1500, seed=3)
    counts = np.bincount([rank_of[int(w)] for w in winners], minlength=n) / len(winners)
    expected = np.array([((n - r) ** k - (n - r - 1) ** k) / n**k for r in range(n)])
    np.testing.assert_allclose(counts, expected, atol=0.025)


def test_tournament_size_one_is_uniform():
    fitness = np.array([1.0, 2.0, 3.0, 4.0])
    winners = many_selections(fitness, 1, calls=1000, seed=5)
    np.testing.assert_allclose(np.bincount(winners, minlength=4) / len(winners), 0.25, atol=0.03)


def test_without_elitism_slot_zero_is_a_tournament_too():
    fitness = np.array([1.0, 2.0, 3.0, 4.0])
    firsts = [tournament_select(fitness, 1, g, elitism=False)[0] for g in [rng(s) for s in range(200)]]
    assert set(firsts) == {0, 1, 2, 3}


def test_nan_and_minus_inf_rank_lowest():
    fitness = np.array([np.nan, -np.inf, -1e9, np.nan, -np.inf])
    assert tournament_select(fitness, 2, rng(0))[0] == 2
    # with k = 2, a non-finite member wins only if both entrants are non-finite: (4/5)^2 = 0.64
    # ... unless it meets index 2, which always wins
    winners = many_selections(fitness, 2, calls=1000, seed=1)
    assert abs(np.mean(winners == 2) - (1 - 0.8**2)) < 0.03


@pytest.mark.parametrize("bad_value", [np.nan, -np.inf])
def test_non_finite_behaves_like_lowest_finite_value(bad_value):
    """A nan (or -inf) member behaves exactly like one with a fitness below every finite value."""
    bad = np.array([2.0, bad_value, 5.0, bad_value, 1.0, bad_value])
    low = np.array([2.0, -1e300, 5.0, -1e300, 1.0, -1e300])
    for seed in range(20):
        np.testing.assert_array_equal(tournament_select(bad, 3, rng(seed)), tournament_select(low, 3, rng(seed)))


def test_nan_ranks_below_minus_inf():
    """The docstring: "nan fitness ranks below everything, -inf below every finite value"."""
    fitness = np.array([np.nan, -np.inf])
    assert tournament_select(fitness, 2, rng(0))[0] == 1


def test_all_non_finite_still_selects_valid_indices():
    fitness = np.array([np.nan, np.nan, np.nan])
    selected = tournament_select(fitness, 3, rng(0))
    assert selected[0] == 0  # first on ties
    assert selected.min() >= 0 and selected.max() < 3


def test_seeded_reproducibility():
    fitness = rng(7).normal(size=10)
    a = tournament_select(fitness, 3, rng(11))
    b = tournament_select(fitness, 3, rng(11))
    np.testing.assert_array_equal(a, b)
    others = [tournament_select(fitness, 3, rng(s)) for s in range(12, 22)]
    assert any(not np.array_equal(a, o) for o in others)


def test_does_not_modify_input():
    fitness = np.array([3.0, np.nan, 1.0])
    copy = fitness.copy()
    tournament_select(fitness, 2, rng(0))
    np.testing.assert_array_equal(fitness, copy)


@pytest.mark.parametrize("k", [0, -1, 6, 100])
def test_bad_tournament_size_raises(k):
    with pytest.raises(ValueError, match=f"tournament_size={k}"):
        tournament_select(np.arange(5.0), k, rng(0))


def test_empty_population_raises():
    with pytest.raises(ValueError, match="empty"):
        tournament_select(np.array([]), 1, rng(0))
