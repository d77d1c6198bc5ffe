"""Adaptive operator selection: a multi-armed bandit over the mutation operators."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import action_nvec

METHODS: tuple[str, ...] = ("ucb", "softmax")


def offspring_gain(record: dict[str, Any], parent_fitness_by_id: dict[int, float] | None = None) -> float | None:
    """Credit of one record: offspring fitness minus its parent's, or ``None`` if there is none.

    The parent is the member the offspring was copied from before mutation;
    its fitness is ``record["parent_fitness"]``, or, where a record lacks it,
    looked up by ``record["parent_id"]`` in ``parent_fitness_by_id`` (the
    fitness of every member of the previous evaluation). Start records
    (``code`` -1) and non-finite values give ``None``.
    """
    if int(record.get("code", -1)) < 0:
        return None
    parent = record.get("parent_fitness")
    if parent is None and parent_fitness_by_id is not None:
        parent = parent_fitness_by_id.get(record.get("parent_id"))
    fitness = record.get("fitness")
    if parent is None or fitness is None:
        return None
    gain = float(fitness) - float(parent)
    return gain if math.isfinite(gain) else None


class BanditMutationPolicy:
    """Adaptive operator selection: each operator is an arm, credited with its offspring's fitness gain.

    At every call the policy first learns from ``info["records"]`` (the
    offspring produced by its *previous* action: credit of operator ``o`` =
    ``fitness - parent_fitness`` of each record that applied ``o``;
    non-finite values and the start records are ignored), then picks one
    operator per slot:

    * ``method="ucb"`` (UCB1): ``argmax_o mean_o + exploration * scale *
      sqrt(2 ln n / n_o)``, every untried operator first. Because all slots
      choose at once, each pick counts as a provisional pull for the next
      slot's choice, so one call spreads over operators instead of giving
      every slot the same arm.
    * ``method="softmax"``: sample ``o`` with probability proportional to
      ``exp(mean_o / (temperature * scale))``.

    ``scale`` is the standard deviation of all credits seen so far (1 until
    there are two), which makes both rules independent of the task's reward
    scale. ``per_slot=True`` keeps separate statistics per slot index (slot 0
    is always the elite); the default shares one set over all slots.
    ``discount < 1`` forgets old credit geometrically (operators' usefulness
    drifts during a run). Passing the same ``info`` twice in a row is
    recognised and learned from once.

    :param action_space: the meta-env's ``MultiDiscrete`` action space.
    :param method: ``"ucb"`` or ``"softmax"``.
    :param per_slot: separate statistics per slot instead of shared ones.
    :param exploration: UCB's exploration constant ``c``.
    :param temperature: softmax temperature (in units of ``scale``).
    :param discount: factor applied to past statistics at every update, in (0, 1].
    :param seed: seed of the policy's own ``numpy.random.Generator``.
    """

    def __init__(
        self,
        action_space: spaces.MultiDiscrete,
        method: str = "ucb",
        per_slot: bool = False,
        exploration: float = 1.0,
        temperature: float = 1.0,
        discount: float = 1.0,
        seed: int | None = None,
    ) -> None:
        nvec = action_nvec(action_space, same_operators=True)
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}: must be one of {METHODS}")
        if exploration < 0:
            raise ValueError(f"exploration must be >= 0, got {exploration}")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if not 0 < discount <= 1:
            raise ValueError(f"discount must be in (0, 1], got {discount}")
        self.n_slots, self.n_ops = int(nvec.size), int(nvec[0])
        self.method, self.per_slot = method, per_slot
        self.exploration, self.temperature, self.discount = exploration, temperature, discount
        self.rng = np.random.default_rng(seed)
        self.reset()

    # ------------------------------------------------------------ statistics
    def reset(self) -> None:
        """Forget all statistics (call between meta-episodes if operators should be learned afresh)."""
        rows = self.n_slots if self.per_slot else 1
        # (row, operator) tables; a single row when statistics are shared over slots.
        self.counts = np.zeros((rows, self.n_ops))  # discounted number of credits
        self.sums = np.zeros((rows, self.n_ops))  # discounted sum of credits
        self._credits_n, self._credits_mean, self._credits_m2 = 0, 0.0, 0.0
        self._last_key: tuple | None = None
        self._parent_fitness_by_id: dict[int, float] = {}

    def state_dict(self) -> dict[str, Any]:
        """Plain-data statistics and RNG state (checkpointed by ``autorl-gym run`` so a resume is exact)."""
        return {
            "rng": self.rng.bit_generator.state,
            "counts": self.counts.tolist(),
            "sums": self.sums.tolist(),
            "credits": [self._credits_n, self._credits_mean, self._credits_m2],
            "last_key": None if self._last_key is None else [self._last_key[0], list(self._last_key[1])],
            "parent_fitness_by_id": {int(k): v for k, v in self._parent_fitness_by_id.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.counts = np.asarray(state["counts"], dtype=np.float64)
        self.sums = np.asarray(state["sums"], dtype=np.float64)
        self._credits_n, self._credits_mean, self._credits_m2 = state["credits"]
        key = state["last_key"]
        self._last_key = None if key is None else (key[0], tuple(key[1]))
        self._parent_fitness_by_id = {int(k): float(v) for k, v in state["parent_fitness_by_id"].items()}

    @property
    def means(self) -> np.ndarray:
        """Mean credit per (slot row, operator); 0 where an operator has no credit yet."""
        return np.divide(self.sums, self.counts, out=np.zeros_like(self.sums), where=self.counts > 0)

    @property
    def scale(self) -> float:
        """Standard deviation of all credits seen (1 until there are two distinct ones)."""
        if self._credits_n < 2:
            return 1.0
        std = math.sqrt(self._credits_m2 / (self._credits_n - 1))
        return std if std > 0 else 1.0

    def update(self, info: dict[str, Any]) -> int:
        """Learn from one step's ``info``; returns how many records gave credit.

        Called by :meth:`__call__`; call it directly only to learn without acting.
        """
        records = list(info.get("records", ()))
        key = (info.get("generation"), tuple(r.get("id") for r in records))
        if key == self._last_key:
            return 0
        self._last_key = key
        if self.discount < 1:
            self.counts *= self.discount
            self.sums *= self.discount
        credited = 0
        for record in records:
            gain = offspring_gain(record, self._parent_fitness_by_id)
            code = int(record.get("code", -1))
            if gain is None or not 0 <= code < self.n_ops:
                continue
            row = int(record.get("slot", 0)) if self.per_slot else 0
            self.counts[row, code] += 1
            self.sums[row, code] += gain
            self._add_to_scale(gain)
            credited += 1
        self._parent_fitness_by_id = {
            r["id"]: float(r["fitness"]) for r in records if r.get("id") is not None and r.get("fitness") is not None
        }
        return credited

    def _add_to_scale(self, gain: float) -> None:
        self._credits_n += 1
        delta = gain - self._credits_mean
        self._credits_mean += delta / self._credits_n
        self._credits_m2 += delta * (gain - self._credits_mean)

    # ---------------------------------------------------------------- acting
    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        self.update(info)
        if self.method == "softmax":
            return self._softmax_action()
        return self._ucb_action()

    def _softmax_action(self) -> np.ndarray:
        logits = self.means / (self.temperature * self.scale)
        logits = logits - logits.max(axis=1, keepdims=True)
        probs = np.exp(logits)
        probs /= probs.sum(axis=1, keepdims=True)
        rows = np.arange(self.n_slots) if self.per_slot else np.zeros(self.n_slots, dtype=np.int64)
        return np.array([self.rng.choice(self.n_ops, p=probs[row]) for row in rows], dtype=np.int64)

    def _ucb_action(self) -> np.ndarray:
        counts = self.counts.copy()  # provisional pulls of this call are added here
        means = self.means
        action = np.zeros(self.n_slots, dtype=np.int64)
        for slot in self.rng.permutation(self.n_slots):
            row = slot if self.per_slot else 0
            n = counts[row]
            untried = np.flatnonzero(n <= 0)
            if untried.size:
                choice = int(self.rng.choice(untried))
            else:
                bonus = self.exploration * self.scale * np.sqrt(2.0 * math.log(max(n.sum(), 1.0)) / n)
                score = means[row] + bonus
                best = np.flatnonzero(score >= score.max() - 1e-12)
                choice = int(self.rng.choice(best))
            action[slot] = choice
            counts[row, choice] += 1
        return action

    def __repr__(self) -> str:
        return f"BanditMutationPolicy(method={self.method!r}, per_slot={self.per_slot})"
