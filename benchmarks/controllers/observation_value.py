"""Measure, before adding them, whether candidate observation keys would tell a controller anything it does not know.

A controller that names arguments (``argument_actions=True``) wants to predict what a decision does. This script
runs uniform SEARL with every argument drawn uniformly (each slot an operator and one of its arguments, all named)
on the benchmark's train tasks, and records for every decision its slot's features as a ``SlotPolicy`` sees them
(the observation's row of the slot, the run's progress, the copy flag), the decision (operator and argument,
one-hot), and what came of it: the offspring's fitness minus its parent's, standardised per task. It then asks
whether three candidate additions predict that outcome better, out of sample:

- ``value_loss``: log10 of the parent's last critic loss (records hold it; the observation does not);
- ``last_change``: the parent's own fitness change at its last mutation (its fitness minus its parent's);
- ``last_decision``: which operator and argument made the parent (one-hot; the observation has the operator only).

and, as a control, ``observed_change`` (:data:`DERIVED`): ``last_change`` as the observation already gives it.

The score is the cross-validated R^2 (folds by run, so no run is both trained and tested on) of scikit-learn's
``HistGradientBoostingRegressor``, on the base features and on the base features plus each candidate and all three;
the gain's 95 % interval is a bootstrap over runs of the per-run squared errors.

    python benchmarks/controllers/observation_value.py --seeds 10

Not part of CI.
"""

from __future__ import annotations

import argparse

import numpy as np

from agents import SlotPolicy
from autorl_gym import SEARLEnv
from autorl_gym.app.benchmark import BENCHMARK

CANDIDATES = ("value_loss", "last_change", "last_decision")

DERIVED = ("observed_change",)
"""Not a candidate key but computed from the observation as it is: the lineage's last fitness change,
``symexp(fitness[0]) - symexp(fitness[1])`` (the ``fitness`` key is the symlog of the lineage's history, newest
first). Where it predicts as well as ``last_change``, the observation already holds that information."""


def decision_index(code: int, argument_bin: int, counts: list[int]) -> int:
    """A joint (operator, argument bin) one-hot index: noop 0, then each operator's bins 1..count in turn."""
    return int(sum(1 + c for c in counts[:code]) + argument_bin)


def collect(task: str, seed: int, settings: dict) -> list[dict]:
    """One uniform SEARL run with every argument drawn uniformly and named; one row per decision with an outcome."""
    env = SEARLEnv(**{**settings, "task": task, "argument_actions": True})
    policy = SlotPolicy(env.observation_space, env.action_space, (8,), arguments=env.arguments)
    counts = [max(1, n) for n in policy.argument_counts]
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    previous: list[dict] = []
    rows: list[dict] = []
    done = False
    while not done:
        codes = rng.integers(0, policy.n_ops, size=len(obs["age"]))
        bins = np.array(
            [0 if policy.argument_counts[c] == 0 else 1 + rng.integers(policy.argument_counts[c]) for c in codes]
        )
        features = policy.features(obs, info).numpy()
        history = np.asarray(obs["fitness"], dtype=np.float64)
        symexp = np.sign(history) * np.expm1(np.abs(history))
        selected = info.get("selected")
        obs, _, terminated, truncated, info = env.step(np.stack([codes, bins], -1).reshape(-1))
        done = bool(terminated or truncated)
        by_slot = {int(r["slot"]): r for r in info["records"]}
        for s, record in by_slot.items():
            fitness, parent = record.get("fitness"), record.get("parent_fitness")
            if fitness is None or parent is None or not np.isfinite(fitness - parent):
                continue
            source = previous[int(selected[s])] if selected is not None and previous else None
            loss = source.get("value_loss") if source else None
            last_change = (source["fitness"] - source["parent_fitness"]) if source else None
            rows.append(
                {
                    "run": f"{task}/{seed}",
                    "task": task,
                    "base": features[s],
                    "decision": decision_index(int(codes[s]), int(bins[s]), counts),
                    "outcome": float(fitness - parent),
                    "value_loss": np.log10(loss) if loss and loss > 0 and np.isfinite(loss) else np.nan,
                    "last_change": float(last_change)
                    if last_change is not None and np.isfinite(last_change)
                    else np.nan,
                    "last_decision": source["decision"] if source else -1,
                    "observed_change": float(symexp[s, 0] - symexp[s, 1]),
                }
            )
        previous = [
            {**by_slot[s], "decision": decision_index(int(codes[s]), int(bins[s]), counts)} for s in sorted(by_slot)
        ]
    env.close()
    return rows


def design(rows: list[dict], extra: tuple[str, ...], n_decisions: int) -> np.ndarray:
    cols = [np.stack([r["base"] for r in rows]), np.eye(n_decisions)[[r["decision"] for r in rows]]]
    if "value_loss" in extra:
        cols.append(np.array([[r["value_loss"]] for r in rows]))
    if "last_change" in extra:
        cols.append(np.array([[r["last_change"]] for r in rows]))
    if "observed_change" in extra:
        cols.append(np.array([[r["observed_change"]] for r in rows]))
    if "last_decision" in extra:
        cols.append(np.eye(n_decisions + 1)[[r["last_decision"] + 1 for r in rows]])
    return np.concatenate(cols, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10, help="runs per train task (seeds 0 .. N-1)")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--bootstrap", type=int, default=2000)
    args = parser.parse_args()
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.model_selection import GroupKFold

    rows = [
        row
        for task in BENCHMARK.train_tasks
        for seed in range(args.seeds)
        for row in collect(task, seed, dict(BENCHMARK.settings))
    ]
    for task in BENCHMARK.train_tasks:  # standardise the outcome per task: a Pendulum and a Reacher run count alike
        mine = [r for r in rows if r["task"] == task]
        values = np.array([r["outcome"] for r in mine])
        scale = values.std() or 1.0
        for r in mine:
            r["outcome"] = (r["outcome"] - values.mean()) / scale
    y = np.array([r["outcome"] for r in rows])
    groups = np.array([r["run"] for r in rows])
    n_decisions = 1 + max(r["decision"] for r in rows)
    runs = sorted(set(groups))
    print(f"{len(rows)} decisions of {len(runs)} runs ({args.seeds} seeds x {len(BENCHMARK.train_tasks)} train tasks)")
    errors = {}
    for extra in ((), *((c,) for c in (*CANDIDATES, *DERIVED)), CANDIDATES):
        x = design(rows, extra, n_decisions)
        prediction = np.zeros_like(y)
        for train, test in GroupKFold(n_splits=args.folds).split(x, y, groups):
            model = HistGradientBoostingRegressor(max_iter=200, learning_rate=0.05, random_state=0)
            prediction[test] = model.fit(x[train], y[train]).predict(x[test])
        errors[extra] = (y - prediction) ** 2
    rng = np.random.default_rng(0)
    index = {run: np.flatnonzero(groups == run) for run in runs}
    total = float(((y - y.mean()) ** 2).sum())
    base = errors[()]
    print("| features | CV R^2 | R^2 gain over the observation [95 % CI] |")
    print("|---|---|---|")
    for extra, err in errors.items():
        r2 = 1 - err.sum() / total
        gains = []
        for _ in range(args.bootstrap):
            pick = np.concatenate([index[runs[i]] for i in rng.integers(len(runs), size=len(runs))])
            ss = ((y[pick] - y[pick].mean()) ** 2).sum()
            gains.append((base[pick].sum() - err[pick].sum()) / ss)
        low, high = np.percentile(gains, [2.5, 97.5])
        name = "observation + decision" + "".join(f" + {e}" for e in extra)
        gain = "" if not extra else f"{(base.sum() - err.sum()) / total:+.3f} [{low:+.3f}, {high:+.3f}]"
        print(f"| {name} | {r2:.3f} | {gain} |")


if __name__ == "__main__":
    main()
