"""Training a :class:`~agents.slot_policy.SlotPolicy` on the vectorised meta-environment.

:func:`train_slot_policy` trains it with a clipped policy-gradient step (PPO's surrogate, one step per decision)
on a lineage credit (:func:`lineage_credit`: the best fitness of the decision's offspring's descendants some
generations later), less the mean credit of the same run's decisions in that generation. Rounds run M
meta-episodes of one task in lockstep on :class:`~autorl_gym.vector_env.SEARLVectorEnv`. :func:`imitate` with
:func:`pbt_targets` starts a policy from the PBT-explore rule.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from agents.slot_policy import SlotPolicy
from autorl_gym import EXPLORE_OPERATORS, OPERATOR_CODES, SEARLVectorEnv


def _fitness(records: list[dict[str, Any]], n_slots: int) -> np.ndarray:
    """Each slot's offspring fitness in one generation's records (NaN where missing or not finite)."""
    fitness = np.full(n_slots, np.nan)
    for record in records:
        value = record.get("fitness")
        if value is not None:
            fitness[int(record["slot"])] = float(value)
    fitness[~np.isfinite(fitness)] = np.nan
    return fitness


def lineage_credit(fitness: Sequence[np.ndarray], selected: Sequence[Sequence[int]], horizon: int) -> np.ndarray:
    """One run's credit of every decision, ``(generations, slots)``.

    The decision of slot ``s`` in generation ``t`` made an offspring; its credit is the best fitness among that
    offspring's descendants ``horizon`` generations later (in the run's last generation if that comes sooner),
    following selection's copies; a lineage that died out gets that generation's worst fitness (NaN: none).
    ``horizon=0`` credits the offspring's own fitness.

    :param fitness: per generation, each slot's offspring fitness (NaN: not finite).
    :param selected: per generation, for each slot of the next population, the slot it was copied from.
    """
    generations, slots = len(fitness), len(fitness[0])
    credit = np.full((generations, slots), np.nan)
    for t in range(generations):
        end = min(t + horizon, generations - 1)
        values = np.asarray(fitness[end], dtype=np.float64)
        worst = np.nanmin(values) if np.isfinite(values).any() else np.nan
        for s in range(slots):
            alive = {s}
            for u in range(t, end):
                alive = {j for j, parent in enumerate(selected[u]) if parent in alive}
            kept = [values[j] for j in alive if np.isfinite(values[j])]
            credit[t, s] = max(kept) if kept else worst
    return credit


def _batch(
    feats: list[torch.Tensor], acts: list[torch.Tensor], advantages: list[np.ndarray], empty: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The decisions' features, codes and advantages as tensors, the advantages over their standard deviation
    (unscaled if 0); ``ValueError(empty)`` where there are none."""
    if not feats:
        raise ValueError(empty)
    advantage = np.concatenate(advantages)
    scale = float(np.std(advantage))
    advantage = advantage / scale if scale > 0 else advantage
    return torch.cat(feats), torch.cat(acts), torch.from_numpy(advantage.astype(np.float32))


def round_batch(
    steps: Sequence[tuple[torch.Tensor, np.ndarray, np.ndarray, np.ndarray, np.ndarray]], horizon: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A round's decisions as one batch: features, operator codes and advantages.

    :param steps: per generation ``(features (M, N, F), actions (M, N), fitness (M, N), selected (M, N), active
        (M,))``; a run's decisions count while it was still going.
    :param horizon: generations of :func:`lineage_credit`.
    :returns: the decisions' features ``(D, F)``, codes ``(D,)`` and advantages ``(D,)``: a decision's lineage
        credit minus the mean credit of its run's decisions in the same generation (so seeds and tasks of other
        fitness levels count alike), over the standard deviation of all of them (unscaled if 0).
    """
    feats, acts, advantages = [], [], []
    runs = steps[0][1].shape[0] if steps else 0
    for i in range(runs):
        mine = [step for step in steps if step[4][i]]
        if not mine:
            continue
        credit = lineage_credit([step[2][i] for step in mine], [step[3][i] for step in mine], horizon)
        for (features, actions, *_), row in zip(mine, credit):
            valid = np.isfinite(row)
            if valid.sum() < 2:  # nothing to compare within the generation
                continue
            feats.append(features[i][torch.from_numpy(valid)])
            acts.append(torch.from_numpy(actions[i][valid]))
            advantages.append(row[valid] - row[valid].mean())
    return _batch(feats, acts, advantages, "the round made no two decisions with finite credit to compare")


def run_batch(
    steps: Sequence[tuple[torch.Tensor, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    outcome: np.ndarray,
    seeds: Sequence[int],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A round's decisions credited with their run's outcome: features, operator codes and advantages.

    Every decision of run ``i`` gets ``outcome[i]`` less the mean outcome of the round's runs with the same seed
    (the same start population and task, other sampled operators), over the standard deviation of all of them.
    Unlike :func:`round_batch`'s lineage credit, this prices what a decision does for the whole population (such
    as the experience a member adds to the shared replay), at the cost of one number for a run's many decisions.

    :param steps: as :func:`round_batch`'s.
    :param outcome: ``(M,)`` each run's result (its best fitness at the end).
    :param seeds: ``(M,)`` each run's seed; runs whose seed no other run shares have no baseline and are left out.
    """
    outcome = np.asarray(outcome, dtype=np.float64)
    seeds = np.asarray(seeds)
    feats, acts, advantages = [], [], []
    for i in range(len(seeds)):
        twins = seeds == seeds[i]
        if twins.sum() < 2 or not np.isfinite(outcome[twins]).all():
            continue
        advantage = outcome[i] - outcome[twins].mean()
        for features, actions, *_, active in steps:
            if active[i]:
                feats.append(features[i])
                acts.append(torch.from_numpy(actions[i]))
                advantages.append(np.full(len(actions[i]), advantage))
    return _batch(feats, acts, advantages, "the round has no two runs of one seed with finite outcomes to compare")


def policy_update(
    policy: SlotPolicy,
    optimizer: torch.optim.Optimizer,
    features: torch.Tensor,
    actions: torch.Tensor,
    advantages: torch.Tensor,
    epochs: int,
    clip: float,
    entropy_coef: float,
) -> float:
    """``epochs`` Adam steps on PPO's clipped surrogate of one batch of decisions (operator codes ``(D,)``, or
    ``(D, 2)`` operator and argument bin: :meth:`SlotPolicy.log_prob`); returns the last entropy."""
    with torch.no_grad():
        old = policy.log_prob(policy.net(features), actions)
    entropy = torch.zeros(())
    for _ in range(epochs):
        scores = policy.net(features)
        ratio = torch.exp(policy.log_prob(scores, actions) - old)
        surrogate = torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages)
        entropy = policy.entropy(scores)
        loss = -surrogate.mean() - entropy_coef * entropy
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return float(entropy.detach())


def pbt_targets(copies: torch.Tensor, n_ops: int, keep: float = 0.9) -> torch.Tensor:
    """Soft targets of the PBT-explore rule (:class:`agents.PBTExplorePolicy`): a copy explores (activation,
    architecture or hyperparameter alike), any other slot keeps going (``noop``); ``1 - keep`` of the mass is spread
    over every operator so that the cloned policy still explores."""
    rule = torch.zeros(len(copies), n_ops)
    rule[~copies, OPERATOR_CODES["noop"]] = 1.0
    for name in EXPLORE_OPERATORS:
        rule[copies, OPERATOR_CODES[name]] = 1.0 / len(EXPLORE_OPERATORS)
    return keep * rule + (1 - keep) / n_ops


def imitate(
    policy: SlotPolicy, features: torch.Tensor, targets: torch.Tensor, steps: int = 300, lr: float = 3e-3
) -> float:
    """Fit the policy's operator distribution to ``targets`` ``(D, n_ops)`` on ``features`` ``(D, F)``
    (cross-entropy, Adam, full batch; an argument head is left as it is); returns the last loss."""
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=lr)
    loss = torch.zeros(())
    for _ in range(steps):
        loss = -(targets * policy.operator_log_probs(policy.net(features))).sum(-1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return float(loss.detach())


def train_slot_policy(
    policy: SlotPolicy,
    tasks: Sequence[str],
    rounds: int,
    settings: dict[str, Any],
    num_envs: int = 8,
    lr: float = 1e-3,
    epochs: int = 4,
    clip: float = 0.2,
    entropy_coef: float = 0.01,
    horizon: int = 5,
    callback: Callable[[dict[str, Any]], None] | None = None,
    credit: str = "lineage",
) -> list[dict[str, Any]]:
    """Train ``policy`` for ``rounds`` rounds of ``num_envs`` meta-episodes each, the task cycling over ``tasks``.

    Each round: M runs of one task from fresh seeds (drawn from the policy's generator) in one vector env,
    every slot's operator sampled from the policy; then ``epochs`` Adam steps on the clipped surrogate of the
    round's decisions, each credited with how its offspring's lineage fares ``horizon`` generations on
    (:func:`lineage_credit`, :func:`round_batch`). A myopic credit (the offspring's gain over its parent, which
    the bandit controllers use) favours operators that cost nothing now, such as ``noop``, over growing a
    network, which pays later.

    ``credit="run"`` instead credits every decision with its run's best fitness at the end against the round's
    other run of the same seed (:func:`run_batch`): the round's M runs are M / 2 seeds, each run twice.

    :param settings: the ``SEARLEnv`` keyword arguments of every run (task aside).
    :param credit: ``"lineage"`` (:func:`round_batch`) or ``"run"`` (:func:`run_batch`; ``num_envs`` even).
    :returns: one dict per round: ``round``, ``task``, ``seeds``, ``final_best`` (per run), ``generations``,
        ``operator_shares``, ``entropy`` and ``seconds``; for a policy that names arguments (``settings`` must then
        have ``argument_actions=True``), ``argument_shares`` (:func:`argument_shares`).
    """
    if rounds < 1 or num_envs < 1 or epochs < 1:
        raise ValueError(f"rounds ({rounds}), num_envs ({num_envs}) and epochs ({epochs}) must be >= 1")
    if credit not in ("lineage", "run"):
        raise ValueError(f"invalid credit={credit!r}: must be 'lineage' or 'run'")
    if credit == "run" and num_envs % 2:
        raise ValueError(f"credit='run' pairs the runs of each seed: num_envs must be even, got {num_envs}")
    # One vector env per task: a run that ends before the others restarts (NEXT_STEP autoreset) on its env's task.
    envs: dict[str, SEARLVectorEnv] = {}
    history: list[dict[str, Any]] = []
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=lr)
    try:
        for round_index in range(rounds):
            start = time.perf_counter()
            task = tasks[round_index % len(tasks)]
            if task not in envs:
                envs[task] = SEARLVectorEnv(num_envs, **{**settings, "task": task})
                policy.check_env(envs[task].envs[0])
            env = envs[task]
            twins = 2 if credit == "run" else 1  # the run credit: each seed twice, side by side
            seeds = [int(s) for s in np.repeat(policy.rng.integers(2**31 - 1, size=num_envs // twins), twins)]
            obs, info = env.reset(seed=seeds)
            active = np.ones(num_envs, dtype=bool)
            steps: list[tuple[torch.Tensor, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
            final = np.zeros(num_envs)
            while active.any():
                features = policy.features(obs, info)
                with torch.no_grad():
                    actions = policy.choose(policy.net(features), greedy=False)
                obs, _, terminated, truncated, info = env.step(policy.env_action(actions))
                fitness = np.stack([_fitness(info["records"][i], actions.shape[1]) for i in range(num_envs)])
                selected = np.stack([np.asarray(info["selected"][i], dtype=np.int64) for i in range(num_envs)])
                steps.append((features, actions, fitness, selected, active.copy()))
                ended = active & (terminated | truncated)
                final[ended] = np.asarray(info["best_fitness"])[ended]
                active &= ~ended
            if credit == "run":
                feature_batch, action_batch, advantage = run_batch(steps, final, seeds)
            else:
                feature_batch, action_batch, advantage = round_batch(steps, horizon)
            update = (epochs, clip, entropy_coef)
            entropy = policy_update(policy, optimizer, feature_batch, action_batch, advantage, *update)
            policy.trained_episodes += num_envs
            decisions = action_batch.numpy().reshape(len(action_batch), -1)
            shares = np.bincount(decisions[:, 0], minlength=policy.n_ops) / len(decisions)
            entry = {
                "round": round_index,
                "task": task,
                "seeds": seeds,
                "final_best": final.tolist(),
                "generations": len(steps),
                "operator_shares": shares.tolist(),
                "entropy": entropy,
                "seconds": time.perf_counter() - start,
            }
            if policy.arguments is not None:
                entry["argument_shares"] = argument_shares(policy, decisions)
            history.append(entry)
            if callback is not None:
                callback(entry)
    finally:
        for env in envs.values():
            env.close()
    return history


def argument_shares(policy: SlotPolicy, decisions: np.ndarray) -> dict[str, list[float]]:
    """For each operator with arguments, the share of its decisions ``(D, 2)`` that named each argument (empty
    where the operator was not chosen)."""
    shares = {}
    for op, (name, values) in enumerate(policy.arguments.items()):
        if values:
            bins = decisions[decisions[:, 0] == op, 1]
            shares[name] = (np.bincount(bins - 1, minlength=len(values)) / len(bins)).tolist() if len(bins) else []
    return shares


__all__ = [
    "argument_shares",
    "imitate",
    "lineage_credit",
    "pbt_targets",
    "policy_update",
    "round_batch",
    "run_batch",
    "train_slot_policy",
]
