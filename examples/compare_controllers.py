"""Compare controllers (uniform SEARL, bandit, learned, noop) on held-out tasks over several seeds.

    python examples/compare_controllers.py  # 4 controllers x 2 held-out tasks x 3 seeds, ~5-10 min on one core
    python examples/compare_controllers.py --tasks Hopper-v5 --seeds 2 --controllers uniform bandit noop

Prints a table of the final best fitness (mean +- std over seeds) and saves
the fair-evaluation curves (best fitness against all interactions spent) to
``--plot`` if matplotlib is installed (``pip install matplotlib``). The
learned controller is the packaged one, or the one saved in ``--learned DIR``;
if nothing is there, a small REINFORCE controller is trained into it first on
``agents.TRAIN_TASKS``, at ``--budget`` (see ``examples/train_controller.py`` for a longer run).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from agents import CHEAP_META_EPISODE, HELD_OUT_TASKS, make_controller, run_meta_episode, train_learned_controller
from autorl_gym import SEARLEnv


def plot_curves(results: list[dict], controllers: list[str], tasks: list[str], path: Path) -> None:
    """Mean best-fitness curve per controller (min-max band over seeds), one panel per task."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install matplotlib): no plot")
        return
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for name in controllers:
            curves = [np.array(r["curve"]) for r in results if r["task"] == task and r["controller"] == name]
            grid = np.linspace(max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves), 50)
            values = np.array([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])
            ax.plot(grid, values.mean(axis=0), label=name)
            ax.fill_between(grid, values.min(axis=0), values.max(axis=0), alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel("environment interactions (whole population)")
        ax.set_ylabel("best fitness")
    axes[0][0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"saved the plot to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(HELD_OUT_TASKS))
    parser.add_argument("--controllers", nargs="+", default=["uniform", "bandit", "learned", "noop"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--budget", type=int, default=CHEAP_META_EPISODE["budget"])
    parser.add_argument(
        "--learned", metavar="DIR", help="a saved controller (trained here if missing); default: the packaged one"
    )
    parser.add_argument(
        "--train-episodes", type=int, default=9, help="meta-episodes to train the learned controller if it is missing"
    )
    parser.add_argument("--plot", default="runs/compare_controllers.png")
    args = parser.parse_args()

    if "learned" in args.controllers and args.learned and not (Path(args.learned) / "policy.json").is_file():
        print(f"no controller in {args.learned}: training one for {args.train_episodes} meta-episodes ...", flush=True)
        train_learned_controller(
            args.learned, episodes=args.train_episodes, settings={**CHEAP_META_EPISODE, "budget": args.budget}
        )

    results = []
    for task in args.tasks:
        env = SEARLEnv(**{**CHEAP_META_EPISODE, "task": task, "budget": args.budget})
        for name in args.controllers:
            for seed in range(args.seeds):
                summary = run_meta_episode(env, make_controller(name, env, seed=seed, learned=args.learned), seed=seed)
                results.append({"controller": name, **summary})
                print(
                    f"  {task:<26} {name:<10} seed {seed}: final best {summary['final_best']:8.1f} "
                    f"({summary['seconds']:.0f} s)",
                    flush=True,
                )
        env.close()

    print(f"\nfinal best fitness, mean +- std over {args.seeds} seeds, {args.budget:,} interactions per run")
    print(f"{'controller':<12}" + "".join(f"{task:>30}" for task in args.tasks))
    for name in args.controllers:
        cells = []
        for task in args.tasks:
            values = [r["final_best"] for r in results if r["task"] == task and r["controller"] == name]
            cells.append(f"{np.mean(values):>20.1f} +- {np.std(values):6.1f}")
        print(f"{name:<12}" + "".join(cells))
    plot_curves(results, args.controllers, args.tasks, Path(args.plot))


if __name__ == "__main__":
    main()
