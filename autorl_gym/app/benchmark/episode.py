"""One benchmark run (a meta-episode of one controller on one task and seed, its elite validated) and a task's
random-policy return."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from agents import make_controller, needs_argument_actions
from autorl_gym.app.benchmark.controllers import ControllerFactory
from autorl_gym.app.benchmark.spec import BENCHMARK, BenchmarkSpec


def anytime_score(curve: Sequence[Sequence[float]], budget: int) -> float:
    """Mean of the best validated return so far over ``[first validation, budget]`` interactions.

    :param curve: ``[interactions, validated return]`` pairs in order (NaN: a failed validation, skipped).
    :param budget: where the curve ends (a run's last generation may overshoot it; that part is not counted).
    """
    points = [(float(x), float(v)) for x, v in curve]
    if not points:
        return math.nan
    start = points[0][0]
    if budget <= start:
        return max((v for _, v in points if not math.isnan(v)), default=math.nan)
    area, best = 0.0, -math.inf
    for (x, value), (x_next, _) in zip(points, [*points[1:], (math.inf, math.nan)]):
        if not math.isnan(value):
            best = max(best, value)
        width = min(x_next, budget) - min(x, budget)
        if width > 0:
            if best == -math.inf:
                return math.nan
            area += best * width
    return area / (budget - start)


FRESH_SEED_OFFSET = 2**31
"""The episode seeds of a run's final score start here: every validation episode's seed is drawn below it."""


class FreshEpisodeSeeds(gym.Wrapper):
    """A task whose ``reset(seed=s)`` starts the episode of seed ``FRESH_SEED_OFFSET + s``: episodes that no
    validation (seeds below the offset) plays."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        return self.env.reset(seed=None if seed is None else FRESH_SEED_OFFSET + int(seed), options=options)


def final_return(agent: Any, task: str, episodes: int, seed: int) -> float:
    """Mean return of ``agent`` on ``episodes`` fresh noise-free episodes of ``task`` (a run's ``final`` from
    ``controllers-v3`` on), seeded from ``seed``; NaN for no agent or a task that raised."""
    from autorl_gym.evaluation import noise_free_return
    from autorl_gym.tasks import make_task

    if agent is None:
        return math.nan
    env = FreshEpisodeSeeds(make_task(task))
    try:
        return noise_free_return(agent, env, episodes, np.random.default_rng(seed))
    finally:
        env.close()


def run_one(
    controller: str | ControllerFactory,
    task: str,
    seed: int,
    spec: BenchmarkSpec = BENCHMARK,
    learned: str | None = None,
) -> dict[str, Any]:
    """One benchmark run: a meta-episode of ``controller`` on ``task`` with ``seed``, its elite validated.

    :param controller: a name :func:`agents.make_controller` knows, or ``factory(env, seed) -> controller``.
    :param learned: the saved controller's directory for ``"learned"`` (``None``: the packaged one).
    :returns: ``controller``, ``task``, ``seed``, ``final`` (on fresh episodes where ``spec.final_episodes``, else
        the best validated return), ``best_validated``, ``anytime``, ``curve`` (``[interactions, validated
        return]``), ``decisions`` (``[budget spent, fitness rank, operator code]`` per slot and generation),
        ``generations``, ``interactions`` and ``seconds``.
    """
    from autorl_gym import SEARLEnv
    from autorl_gym.elite import EliteValidator

    start = time.perf_counter()
    name = controller if isinstance(controller, str) else getattr(controller, "__name__", type(controller).__name__)
    if isinstance(controller, str):
        named = needs_argument_actions(controller, learned)
    else:
        named = bool(getattr(controller, "argument_actions", False))
    arguments = {"argument_actions": True} if named else {}  # pb2 (and a learned controller may) names arguments
    env = SEARLEnv(**{**spec.settings, "task": task, **arguments})
    validator = EliteValidator(task, spec.validation_episodes, seed, every=spec.validate_every)
    try:
        if isinstance(controller, str):
            policy = make_controller(controller, env, seed=seed, learned=learned)
        else:
            policy = controller(env, seed)
        obs, info = env.reset(seed=seed)
        searl = env.unwrapped.searl
        curve: list[list[float]] = []
        decisions: list[list[float]] = []

        def validate(finished: bool) -> None:
            result = validator(searl.population[0], searl.generation_count, finished)
            if result is not None:
                curve.append([int(searl.interactions), result.mean])

        validate(False)
        done = False
        while not done:
            action = np.asarray(policy(obs, info)).reshape(-1)
            spent = float(obs["budget_spent"][0])
            codes = action[0::2] if arguments else action  # each slot's operator
            decisions += [[spent, float(rank), int(code)] for rank, code in zip(obs["fitness_rank"], codes)]
            obs, _, terminated, truncated, info = env.step(action)
            done = bool(terminated or truncated)
            validate(done)
        best_validated = float(validator.best_return)
        final = best_validated
        if spec.final_episodes:
            final = final_return(validator.best_agent, task, spec.final_episodes, seed)
        return {
            "controller": name,
            "task": task,
            "seed": int(seed),
            "final": final,
            "best_validated": best_validated,
            "anytime": anytime_score(curve, env.config.run.budget),
            "curve": curve,
            "decisions": decisions,
            "generations": int(searl.generation_count),
            "interactions": int(searl.interactions),
            "seconds": time.perf_counter() - start,
        }
    finally:
        validator.close()
        env.close()


def random_return(task: str, episodes: int, seed: int = 0) -> float:
    """Mean return of uniform-random actions on ``task`` over ``episodes`` seeded episodes (a task's 0)."""
    from autorl_gym.tasks import make_task

    env = make_task(task)
    rng = np.random.default_rng(seed)
    env.action_space.seed(int(rng.integers(2**31 - 1)))
    total = []
    try:
        for _ in range(episodes):
            env.reset(seed=int(rng.integers(2**31 - 1)))
            ret, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                ret += float(reward)
                done = terminated or truncated
            total.append(ret)
    finally:
        env.close()
    return float(np.mean(total))
