"""PB2's explore step as a controller (Parker-Holder et al., NeurIPS 2020, "Provably Efficient Online
Hyperparameter Optimization with Population-Based Bandits").

PBT explores by perturbing a copied member's hyperparameters at random; PB2 replaces that draw by a time-varying
Gaussian-process bandit: a GP over (time, hyperparameters) -> the change of fitness they brought, with a kernel
whose correlation decays with the time between two points (the reward surface drifts as the agents learn), and
the new hyperparameters maximise its upper confidence bound. Here the hyperparameters are the members' learning
rates (log10, the observation's own keys) and the candidates are the hyperparameter operator's arguments (which
rate, which factor), so each copy's change is the one the evidence points to. The GP is scikit-learn's
``GaussianProcessRegressor`` with the time-varying kernel :class:`TimeVaryingRBF`.

What departs from the paper is in the deviations table (docs/controllers.md, "PB2").
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.base import argument_actions_needed
from agents.pbt import copied_slots
from autorl_gym import OPERATOR_CODES, OPERATORS

try:  # the pb2 extra; the kernel class needs the base class at import time
    from sklearn.gaussian_process.kernels import Hyperparameter, Kernel
except ImportError:  # pragma: no cover - exercised where scikit-learn is missing
    Kernel, Hyperparameter = object, None

SKLEARN_MISSING = "controller='pb2' needs scikit-learn: pip install 'autorl-gym[pb2]'"


class TimeVaryingRBF(Kernel):
    """PB2's time-varying squared-exponential kernel on ``[t, x]`` rows (column 0 the time):
    ``k = exp(-|x - x'|^2 / (2 l^2)) * (1 - epsilon)^(|t - t'| / 2)``, a scikit-learn kernel whose
    ``length_scale`` and ``epsilon`` the regressor fits by marginal likelihood (analytic gradients).

    :param length_scale: of the squared exponential over the hyperparameters.
    :param epsilon: how fast two points' correlation decays per unit of time (0: not at all).
    :param length_scale_bounds: the fit's bounds.
    :param epsilon_bounds: the fit's bounds (PB2's: at most 0.5).
    """

    def __init__(
        self,
        length_scale: float = 0.3,
        epsilon: float = 0.1,
        length_scale_bounds: tuple[float, float] = (1e-2, 1e2),
        epsilon_bounds: tuple[float, float] = (1e-4, 0.5),
    ) -> None:
        self.length_scale = length_scale
        self.epsilon = epsilon
        self.length_scale_bounds = length_scale_bounds
        self.epsilon_bounds = epsilon_bounds

    @property
    def hyperparameter_length_scale(self) -> Hyperparameter:
        return Hyperparameter("length_scale", "numeric", self.length_scale_bounds)

    @property
    def hyperparameter_epsilon(self) -> Hyperparameter:
        return Hyperparameter("epsilon", "numeric", self.epsilon_bounds)

    def __call__(self, X, Y=None, eval_gradient: bool = False):
        X = np.atleast_2d(X)
        if Y is None:
            Y = X
        elif eval_gradient:
            raise ValueError("the gradient is defined only for Y=None")
        Y = np.atleast_2d(Y)
        diff = (X[:, None, 1:] - Y[None, :, 1:]) / self.length_scale
        d2 = np.sum(diff**2, axis=-1)
        dt = np.abs(X[:, None, 0] - Y[None, :, 0])
        K = np.exp(-0.5 * d2) * (1.0 - self.epsilon) ** (dt / 2.0)
        if not eval_gradient:
            return K
        # gradients with respect to the logs of the hyperparameters, in scikit-learn's order (by name)
        d_epsilon = K * (dt / 2.0) * (-self.epsilon / (1.0 - self.epsilon))
        d_length = K * d2
        return K, np.dstack([d_epsilon, d_length])

    def diag(self, X) -> np.ndarray:
        return np.ones(np.atleast_2d(X).shape[0])

    def is_stationary(self) -> bool:
        return False


class PB2Policy:
    """``controller="pb2"``: each slot that selection just filled with a copy gets the hyperparameter operator with
    the argument (rate and factor) that maximises PB2's GP-UCB; every other slot gets ``noop``, as in PBT. With
    more ``operators``, each copy draws its operator uniformly from them, as PBT's explore does, and the GP
    chooses the argument of the copies that drew ``hyperparameter`` (the others' argument is SEARL's draw). With
    ``every_slot``, every slot draws its operator so, as SEARL's uniform controller does (all five operators: SEARL
    whose learning-rate changes the GP chooses).

    Data: after each generation, every offspring gives one point, ``(generation, its log10 learning rates) ->
    fitness - parent fitness``. The GP (:class:`TimeVaryingRBF` times a constant, plus white noise; the inputs
    scaled to [0, 1], the targets standardised) is fitted on the newest ``window`` points; a candidate is scored
    at the next generation by ``mean + sqrt(beta_t) * std``, with GP-UCB's ``beta_t = 2 log(|C| t^2 pi^2 / (6
    delta))`` (Srinivas et al., 2010; ``|C|`` candidates). Several copies in one generation are chosen one after
    another, each after the previous choice was added at its predicted mean (GP-BUCB, as PB2's batch). Until
    ``min_points`` points exist, a copy's argument is drawn uniformly from the candidates.

    It needs the meta-env's argument actions (``argument_actions=True``). Seeded, its state (data and generator)
    checkpointed with the run; plain data only, so it pickles for the benchmark's workers.

    :param env: the meta-environment (its ``arguments``, ``learning_rates``, ``argument_bins`` and bounds).
    :param seed: seed of the policy's own generator (first draws, ties, the GP's optimiser).
    :param window: how many of the newest points the GP is fitted on (its cost grows with the cube of it).
    :param min_points: the points needed before the GP chooses.
    :param delta: GP-UCB's confidence parameter.
    :param operators: what a copy's operator is drawn from, ``hyperparameter`` among them; ``None``:
        ``("hyperparameter",)``.
    :param every_slot: every slot draws its operator, not only the copies.
    """

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        window: int = 120,
        min_points: int = 6,
        delta: float = 0.1,
        operators: Sequence[str] | None = None,
        every_slot: bool = False,
    ) -> None:
        try:
            import sklearn  # noqa: F401
        except ImportError:
            raise ImportError(SKLEARN_MISSING) from None
        cfg = env.config
        if not cfg.run.argument_actions:
            raise ValueError(argument_actions_needed("pb2"))
        if window < 2 or min_points < 2 or not 0 < delta < 1:
            raise ValueError(
                f"invalid window={window}, min_points={min_points}, delta={delta}: need >= 2, >= 2, (0, 1)"
            )
        names = ("hyperparameter",) if operators is None else tuple(operators)
        if "hyperparameter" not in names or not set(names) <= set(OPERATORS):
            raise ValueError(
                f"invalid operators={list(names)!r}: a subset of {list(OPERATORS)} with 'hyperparameter' in it "
                "(the operator whose argument PB2 chooses)"
            )
        self.codes = np.array(sorted({OPERATOR_CODES[name] for name in names}))
        self.every_slot = bool(every_slot)
        self.n = cfg.population.population_size
        self.rates = tuple(env.learning_rates)
        self.candidates = tuple(env.arguments["hyperparameter"])  # (rate, factor), bin = index + 1
        self.low, self.high = math.log10(cfg.mutation.lr_min), math.log10(cfg.mutation.lr_max)
        self.window, self.min_points, self.delta = int(window), int(min_points), float(delta)
        self.rng = np.random.default_rng(seed)
        self.points: list[list[float]] = []
        """``[t, log10 rate, ...]`` of each offspring seen."""
        self.gains: list[float] = []
        """Its fitness minus its parent's."""
        self.t = 0
        """Generations seen (the time of the next choice)."""

    # ---------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Plain data: the generator, the points, the time (a resumed run chooses the same arguments)."""
        return {"rng": self.rng.bit_generator.state, "points": self.points, "gains": self.gains, "t": self.t}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.points = [list(map(float, p)) for p in state["points"]]
        self.gains = [float(g) for g in state["gains"]]
        self.t = int(state["t"])

    def reset(self) -> None:
        """A new meta-episode: the data of the last one no longer describes these agents."""
        self.points, self.gains, self.t = [], [], 0

    # --------------------------------------------------------------- acting
    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        self._observe(info)
        self.t += 1
        copies = copied_slots(info.get("selected", [*range(self.n)]))
        if len(copies) != self.n:
            raise ValueError(f"info['selected'] has {len(copies)} slots, the population {self.n}")
        if self.every_slot:
            copies[:] = True
        action = np.zeros((self.n, 2), dtype=np.int64)  # noop, bin 0
        if len(self.codes) > 1:  # PBT's explore: each copy's operator drawn (one draw per slot, always)
            drawn = self.codes[self.rng.integers(0, len(self.codes), size=self.n)]
            action[:, 0] = np.where(copies, drawn, OPERATOR_CODES["noop"])
        else:  # hyperparameter alone: nothing to draw, and the generator is left to the GP's choices
            action[copies, 0] = OPERATOR_CODES["hyperparameter"]
        slots = [int(s) for s in np.flatnonzero(action[:, 0] == OPERATOR_CODES["hyperparameter"])]
        if slots:
            current = np.stack([np.asarray(observation[rate], dtype=np.float64) for rate in self.rates], axis=-1)
            for slot, choice in zip(slots, self._choose([current[s] for s in slots])):
                action[slot, 1] = choice + 1
        return action.reshape(-1)

    def _observe(self, info: dict[str, Any]) -> None:
        for record in info.get("records", []):
            parent, fitness = record.get("parent_fitness"), record.get("fitness")
            if parent is None or fitness is None or not (math.isfinite(parent) and math.isfinite(fitness)):
                continue
            self.points.append([float(self.t), *(math.log10(float(record[rate])) for rate in self.rates)])
            self.gains.append(float(fitness) - float(parent))
        del self.points[: -4 * self.window], self.gains[: -4 * self.window]  # bounded memory

    def _moved(self, logs: np.ndarray) -> np.ndarray:
        """Each candidate's log10 rates from a slot's ``logs`` (clipped to the bounds, as the operator clips)."""
        out = np.repeat(logs[None, :], len(self.candidates), axis=0)
        for k, (rate, factor) in enumerate(self.candidates):
            i = self.rates.index(rate)
            out[k, i] = np.clip(logs[i] + math.log10(factor), self.low, self.high)
        return out

    def _choose(self, slots_logs: list[np.ndarray]) -> list[int]:
        """The candidate index for each copied slot, in slot order (GP-BUCB)."""
        if len(self.gains) < self.min_points:
            return [int(self.rng.integers(len(self.candidates))) for _ in slots_logs]
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, WhiteKernel

        X = np.asarray(self.points[-self.window :], dtype=np.float64)
        y = np.asarray(self.gains[-self.window :], dtype=np.float64)
        t0, span = X[:, 0].min(), max(float(self.t) - X[:, 0].min(), 1.0)
        scale = self.high - self.low

        def scaled(rows: np.ndarray) -> np.ndarray:
            return np.column_stack([(rows[:, 0] - t0) / span, (rows[:, 1:] - self.low) / scale])

        kernel = ConstantKernel(1.0, (1e-3, 1e3)) * TimeVaryingRBF() + WhiteKernel(0.1, (1e-5, 1e1))
        seed = int(self.rng.integers(2**31))
        with warnings.catch_warnings():  # a fitted scale at its bound is an answer here, not a fault
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp = GaussianProcessRegressor(kernel, normalize_y=True, random_state=seed).fit(scaled(X), y)
        beta = 2.0 * math.log(len(self.candidates) * self.t**2 * math.pi**2 / (6.0 * self.delta))
        chosen = []
        for logs in slots_logs:
            rows = np.column_stack([np.full(len(self.candidates), float(self.t)), self._moved(logs)])
            mean, std = gp.predict(scaled(rows), return_std=True)
            ucb = mean + math.sqrt(max(beta, 0.0)) * std
            best = np.flatnonzero(ucb >= ucb.max() - 1e-12)
            k = int(best[int(self.rng.integers(len(best)))])
            chosen.append(k)
            # GP-BUCB: the choice joins the data at its predicted mean (the kernel as fitted), so the next copy's
            # uncertainty there shrinks and it explores elsewhere
            X, y = np.vstack([X, rows[k]]), np.append(y, mean[k])
            gp = GaussianProcessRegressor(gp.kernel_, normalize_y=True, optimizer=None).fit(scaled(X), y)
        return chosen
