"""Run controller studies: build controllers by name, run meta-episodes, train and save a learned controller.

::

    env = SEARLEnv(task="Hopper-v5", **CHEAP_META_EPISODE)
    summary = run_meta_episode(env, make_controller("bandit", env, seed=0), seed=0)
    print(summary["final_best"], summary["operators"])
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.bandit import BanditMutationPolicy
from agents.fixed import FixedOperatorPolicy
from agents.learned import LearnedMutationPolicy
from agents.pbt import PBTExplorePolicy
from agents.presets import CHEAP_META_EPISODE, TRAIN_TASKS
from agents.slot_policy import SlotPolicy, is_saved_slot_policy
from agents.uniform import UniformMutationPolicy
from autorl_gym import OPERATORS, SEARLEnv

PACKAGED_LEARNED = Path(__file__).parent / "trained" / "slot-policy-v2"
"""The learned controller shipped with the package (a :class:`~agents.slot_policy.SlotPolicy` trained on TD3
populations with the run-outcome credit; its training commands and settings are in its ``policy.json``). The
earlier ``slot-policy-v1`` is kept in ``benchmarks/controllers/`` of the repository."""

CONTROLLERS: tuple[str, ...] = ("uniform", "pbt", "bandit", "bandit-softmax", "bandit-slot", "learned", *OPERATORS)
"""Names :func:`make_controller` knows; an operator name means :class:`FixedOperatorPolicy` (``"noop"``...)."""


def make_controller(
    name: str, env: Any, seed: int | None = None, learned: str | None = None, operators: Sequence[str] | None = None
) -> Callable:
    """A fresh controller by name, for ``env``'s spaces.

    :param name: ``"uniform"`` (SEARL), ``"pbt"`` (modified PBT's explore: only selection's copies mutate),
        ``"bandit"`` (UCB1, shared statistics), ``"bandit-softmax"``,
        ``"bandit-slot"`` (UCB1 per slot), ``"learned"`` (the packaged controller, or the one saved in
        ``learned``), or an operator name
        (``"noop"``: a plain TD3 population with shared replay).
    :param env: the meta-env the controller will act on.
    :param seed: the controller's seed.
    :param learned: directory of a saved :class:`~agents.slot_policy.SlotPolicy` or :class:`LearnedMutationPolicy`
        (for ``"learned"``; ``None``: the packaged one, :data:`PACKAGED_LEARNED`).
    :param operators: the operators ``"uniform"`` (an ablation) or ``"pbt"`` (explore) draws from; ``None`` or all
        five for the others.
    :raises ValueError: an unknown name, a saved controller that does not fit ``env``, or an operator subset for a
        controller other than ``"uniform"``.
    """
    space = env.action_space
    if name == "uniform":
        return UniformMutationPolicy(space, seed=seed, operators=operators)
    if name == "pbt":
        return PBTExplorePolicy(space, seed=seed, operators=operators)
    if operators is not None and set(operators) != set(OPERATORS):
        raise ValueError(
            f"operators={list(operators)!r} restricts the 'uniform' and 'pbt' controllers only, not {name!r}"
        )
    if name == "bandit":
        return BanditMutationPolicy(space, method="ucb", seed=seed)
    if name == "bandit-softmax":
        return BanditMutationPolicy(space, method="softmax", seed=seed)
    if name == "bandit-slot":
        return BanditMutationPolicy(space, method="ucb", per_slot=True, seed=seed)
    if name == "learned":
        return load_learned(env, learned, seed)
    if name in OPERATORS:
        return FixedOperatorPolicy(space, name)
    raise ValueError(f"unknown controller {name!r}: must be one of {CONTROLLERS}")


def load_learned(env: Any, directory: str | os.PathLike | None = None, seed: int | None = None) -> Any:
    """The saved controller in ``directory`` (``None``: the packaged one), checked against ``env``'s spaces.

    :raises ValueError: the directory holds no saved controller, or it does not fit ``env``.
    """
    path = PACKAGED_LEARNED if directory is None else Path(directory)
    if is_saved_slot_policy(path):
        policy: Any = SlotPolicy.load(path, seed=seed)
    else:
        policy = LearnedMutationPolicy.load(path, seed=seed)
    try:
        policy.check_env(env)
    except ValueError as error:
        if directory is not None:
            raise
        raise ValueError(
            f"the packaged learned controller does not fit this meta-env: {error}; train one for it "
            "(agents.train_slot_policy) and pass its directory (controller_path)"
        ) from None
    return policy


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


HISTORY_FILE = "history.json"


def train_learned_controller(
    directory: str | os.PathLike,
    tasks: Sequence[str] = TRAIN_TASKS,
    episodes: int = 30,
    settings: dict[str, Any] | None = None,
    policy_hidden_sizes: Sequence[int] = (64, 64),
    seed: int = 0,
    callback: Callable[[dict[str, Any]], None] | None = None,
    **train_kwargs: Any,
) -> LearnedMutationPolicy:
    """Train a :class:`LearnedMutationPolicy` on ``tasks`` and save it (plus ``history.json``) in ``directory``.

    :param directory: where the controller and its training log are written.
    :param tasks: inner tasks, cycled; one gradient step per round over them unless
        ``episodes_per_update`` is given.
    :param episodes: meta-episodes to train for.
    :param settings: ``SEARLEnv`` keyword arguments (default :data:`CHEAP_META_EPISODE`).
    :param policy_hidden_sizes: the controller's MLP.
    :param seed: the controller's seed.
    :param callback: called with each meta-episode's summary (progress output).
    :param train_kwargs: passed on to :func:`agents.reinforce.train_reinforce` (``lr``, ``entropy_coef``...).
    """
    settings = dict(CHEAP_META_EPISODE if settings is None else settings)
    tasks = list(tasks)
    env = SEARLEnv(**{**settings, "task": tasks[0]})
    try:
        policy = LearnedMutationPolicy(
            env.observation_space, env.action_space, hidden_sizes=tuple(policy_hidden_sizes), seed=seed
        )
        train_kwargs.setdefault("episodes_per_update", len(tasks))
        history = policy.train(env, episodes, tasks=tasks, callback=callback, **train_kwargs)
    finally:
        env.close()
    policy.save(directory)
    log = {"tasks": tasks, "settings": settings, "seed": seed, "history": history}
    (Path(directory) / HISTORY_FILE).write_text(json.dumps(log, indent=2, default=list))
    return policy


def trained_tasks(directory: str | os.PathLike) -> list[str] | None:
    """The tasks a controller saved by :func:`train_learned_controller` was trained on (``None`` if unknown)."""
    path = Path(directory) / HISTORY_FILE
    if not path.is_file():
        return None
    return list(json.loads(path.read_text()).get("tasks", [])) or None
