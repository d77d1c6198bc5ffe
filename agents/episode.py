"""One meta-episode of a controller, run to its end, summarised::

env = SEARLEnv(task="Hopper-v5", **CHEAP_META_EPISODE)
summary = run_meta_episode(env, make_controller("bandit", env, seed=0), seed=0)
print(summary["final_best"], summary["operators"])
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from autorl_gym import OPERATORS


def run_meta_episode(
    env: Any,
    policy: Callable[[Any, dict[str, Any]], Any],
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    reset_policy: bool = True,
) -> dict[str, Any]:
    """Run one meta-episode (``reset`` to termination) with ``policy``; returns a summary.

    :param env: a ``SEARLEnv`` (possibly wrapped; a flattened observation is fine for policies that take it).
    :param policy: any :class:`agents.MutationPolicy`.
    :param seed: the meta-episode's seed (``env.reset(seed=...)``).
    :param options: reset options, e.g. ``{"task": "Hopper-v5"}``.
    :param reset_policy: call ``policy.reset()`` first if it has one (a bandit then starts afresh).
    :returns: ``task``, ``return`` (sum of meta-rewards), ``initial_best``, ``final_best`` (raw best
        fitness of the last evaluation), ``generations``, ``interactions``, ``operators`` (how often
        each operator was applied), ``curve`` (``[interactions, best fitness]`` after reset and every
        generation: the fair-evaluation curve) and ``seconds``.
    """
    if reset_policy and callable(getattr(policy, "reset", None)):
        policy.reset()
    start = time.perf_counter()
    obs, info = env.reset(seed=seed, options=options)
    initial_best = float(info["best_fitness"])
    curve = [[int(info["interactions"]), initial_best]]
    total, generations, used = 0.0, 0, Counter()
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += float(reward)
        generations += 1
        used.update(r["operator"] for r in info["records"])
        curve.append([int(info["interactions"]), float(info["best_fitness"])])
    return {
        "task": str(env.unwrapped.task),
        "return": total,
        "initial_best": initial_best,
        "final_best": float(info["best_fitness"]),
        "generations": generations,
        "interactions": int(info["interactions"]),
        "operators": {name: used.get(name, 0) for name in OPERATORS},
        "curve": curve,
        "seconds": time.perf_counter() - start,
    }
