"""Train the learned controller (REINFORCE over meta-episodes) on a list of tasks and save it.

    python examples/train_controller.py  # 30 cheap meta-episodes on agents.TRAIN_TASKS, ~5-10 min on one core
    python examples/train_controller.py --episodes 3 --out runs/tiny_controller
    python examples/train_controller.py --tasks Pendulum-v1 Reacher-v5 --budget 8000

Every meta-episode is one cheap SEARL run (``agents.CHEAP_META_EPISODE``:
4 members, [32] units, 5,000 interactions); tasks are cycled in order and
each gradient step uses one run of each (``--episodes-per-update``). The
controller is written to ``--out`` (``policy.pt``, a tensor-only state dict,
``policy.json``, its metadata, and ``history.json``, the training log);
load it with ``agents.LearnedMutationPolicy.load(path)``.
"""

from __future__ import annotations

import argparse

from agents import CHEAP_META_EPISODE, TRAIN_TASKS, train_learned_controller


def report(entry: dict) -> None:
    loss = f"  loss {entry['loss']:+.3f}" if "loss" in entry else ""
    print(
        f"episode {entry['episode']:3d}  {entry['task']:<26} "
        f"best {entry['initial_best']:8.1f} -> {entry['final_best']:8.1f}"
        f"  ({entry['generations']} generations, {entry['seconds']:4.0f} s){loss}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TRAIN_TASKS), help="inner tasks to train on (cycled)")
    parser.add_argument("--episodes", type=int, default=30, help="meta-episodes (SEARL runs) to train for")
    parser.add_argument(
        "--episodes-per-update", type=int, default=None, help="meta-episodes per gradient step (default: one per task)"
    )
    parser.add_argument(
        "--budget", type=int, default=CHEAP_META_EPISODE["budget"], help="interactions per meta-episode"
    )
    parser.add_argument("--population-size", type=int, default=CHEAP_META_EPISODE["population_size"])
    parser.add_argument("--policy-hidden-sizes", type=int, nargs="+", default=[64, 64], help="the controller's MLP")
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--entropy-coef", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/learned_controller", help="directory to save the controller in")
    args = parser.parse_args()

    settings = {**CHEAP_META_EPISODE, "budget": args.budget, "population_size": args.population_size}
    print(
        f"training the learned controller on {', '.join(args.tasks)} for {args.episodes} meta-episodes "
        f"of {args.budget:,} interactions"
    )
    train_learned_controller(
        args.out,
        tasks=args.tasks,
        episodes=args.episodes,
        settings=settings,
        policy_hidden_sizes=args.policy_hidden_sizes,
        seed=args.seed,
        callback=report,
        lr=args.lr,
        entropy_coef=args.entropy_coef,
        episodes_per_update=args.episodes_per_update or len(args.tasks),
    )
    print(f"saved the controller to {args.out}/ (agents.LearnedMutationPolicy.load({args.out!r}))")


if __name__ == "__main__":
    main()
