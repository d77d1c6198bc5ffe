"""Benchmark: mutation controllers on held-out tasks, at equal interactions, median and IQR over seeds.

Every controller runs the same SEARL configuration (population, budget,
start architecture) on tasks the learned controller never saw in training
(``agents.HELD_OUT_TASKS``), for the same interaction budget and the same
seeds. Reported per task: the final elite's fitness (best fitness of the
last evaluation, with exploration noise, as SEARL measures it) and its
noise-free test return, as median [25th, 75th percentile] over seeds, in a
markdown table. The learned controller is trained first on
``agents.TRAIN_TASKS`` (or loaded with ``--learned``).

    python benchmarks/controllers.py  # full: 4 controllers x 2 tasks x 5 seeds, ~30 min on one core
    python benchmarks/controllers.py --seeds 1 --budget 2500 --train-episodes 1 \\
        --train-budget 2500 --tasks InvertedDoublePendulum-v5  # smoke test, ~1-2 min

Not part of CI. A generation always completes, so runs overshoot the budget
by up to one generation; the ``interactions`` column shows the mean spent.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agents import (
    CHEAP_META_EPISODE,
    HELD_OUT_TASKS,
    TRAIN_TASKS,
    make_controller,
    run_meta_episode,
    train_learned_controller,
    trained_tasks,
)
from autorl_gym import SEARLEnv
from autorl_gym.evaluation import noise_free_return


def elite_test_return(env: SEARLEnv, episodes: int, seed: int) -> float:
    """Noise-free return of the final elite (slot 0 after the last selection)."""
    searl = env.unwrapped.searl
    return noise_free_return(searl.population[0].agent, searl.envs[0], episodes, np.random.default_rng(seed))


def median_iqr(values: list[float]) -> str:
    q25, q50, q75 = np.percentile(values, [25, 50, 75])
    return f"{q50:.1f} [{q25:.1f}, {q75:.1f}]"


def markdown_table(results: list[dict], controllers: list[str], tasks: list[str], metric: str) -> str:
    lines = ["| controller | " + " | ".join(tasks) + " | interactions |", "|---" * (len(tasks) + 2) + "|"]
    for name in controllers:
        cells, spent = [], []
        for task in tasks:
            runs = [r for r in results if r["controller"] == name and r["task"] == task]
            cells.append(median_iqr([r[metric] for r in runs]))
            spent += [r["interactions"] for r in runs]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {np.mean(spent):,.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(HELD_OUT_TASKS), help="held-out tasks to compare on")
    parser.add_argument(
        "--controllers",
        nargs="+",
        default=["noop", "uniform", "bandit", "learned"],
        help="names as in agents.CONTROLLERS",
    )
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..n-1 per (controller, task)")
    parser.add_argument("--budget", type=int, default=10_000, help="interactions per run (every controller alike)")
    parser.add_argument(
        "--test-episodes", type=int, default=3, help="noise-free test episodes of the final elite (0: skip)"
    )
    parser.add_argument(
        "--learned", default=None, help="directory of a trained controller (default: train one into --out)"
    )
    parser.add_argument("--train-tasks", nargs="+", default=list(TRAIN_TASKS))
    parser.add_argument("--train-episodes", type=int, default=30)
    parser.add_argument("--train-budget", type=int, default=CHEAP_META_EPISODE["budget"])
    parser.add_argument(
        "--out", default="runs/benchmarks/controllers", help="directory for results.json (and the trained controller)"
    )
    args = parser.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {**CHEAP_META_EPISODE, "budget": args.budget}
    learned = args.learned
    if "learned" in args.controllers and learned is None:
        learned = str(out / "learned_controller")
        print(
            f"training the learned controller on {', '.join(args.train_tasks)} "
            f"({args.train_episodes} meta-episodes) ...",
            flush=True,
        )
        start = time.perf_counter()
        train_learned_controller(
            learned,
            tasks=args.train_tasks,
            episodes=args.train_episodes,
            settings={**CHEAP_META_EPISODE, "budget": args.train_budget},
        )
        print(f"trained in {time.perf_counter() - start:.0f} s -> {learned}", flush=True)
    if "learned" in args.controllers:
        overlap = sorted(set(trained_tasks(learned) or []) & set(args.tasks))
        if overlap:
            parser.error(f"the learned controller was trained on {overlap}: benchmark tasks must be held out")

    results = []
    for task in args.tasks:
        env = SEARLEnv(**{**settings, "task": task})
        for name in args.controllers:
            for seed in range(args.seeds):
                policy = make_controller(name, env, seed=seed, learned=learned)
                summary = run_meta_episode(env, policy, seed=seed)
                test = elite_test_return(env, args.test_episodes, seed) if args.test_episodes > 0 else float("nan")
                results.append({"controller": name, "seed": seed, "test_return": test, **summary})
                print(
                    f"{task:<26} {name:<15} seed {seed}: final best {summary['final_best']:8.1f}, test {test:8.1f}, "
                    f"{summary['interactions']:,} interactions, {summary['seconds']:.0f} s",
                    flush=True,
                )
        env.close()

    (out / "results.json").write_text(
        json.dumps({"settings": settings, "args": vars(args), "runs": results}, indent=2, default=list)
    )
    print(
        f"\n### Final elite fitness (with exploration noise), median [IQR] over {args.seeds} seeds, "
        f"budget {args.budget:,}\n"
    )
    print(markdown_table(results, args.controllers, args.tasks, "final_best"))
    if args.test_episodes > 0:
        print(
            f"\n### Final elite noise-free test return ({args.test_episodes} episodes), "
            f"median [IQR] over {args.seeds} seeds\n"
        )
        print(markdown_table(results, args.controllers, args.tasks, "test_return"))
    print(f"\nresults: {out / 'results.json'}")


if __name__ == "__main__":
    main()
