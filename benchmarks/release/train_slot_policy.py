"""Train the learned controller (a ``SlotPolicy``) on the controller benchmark's train tasks.

Rounds of ``--num-envs`` meta-episodes of one train task each (the task cycling), run in lockstep on the vector
env, at the benchmark's settings (``autorl_gym.app.benchmark.BENCHMARK``). The policy is saved after every round into
``--out`` (so it can be stopped at any time), with this command, its settings and the per-round history in
``policy.json``. The packaged controller (``agents/trained/slot-policy-v2``) was made by this script, 16 rounds
and then 8 more with ``--resume``. Its ``policy.json`` holds both commands as they ran (``training.start.resumed``
has the first), which asked for 40 and 24 rounds and were stopped; a round draws its run seeds when it starts, so
asking for the rounds done is the same:

    python benchmarks/release/train_slot_policy.py --out DIR --rounds 16 --num-envs 8 --lr 1e-3 --epochs 4 \
        --credit run --init pbt
    python benchmarks/release/train_slot_policy.py --out DIR --resume DIR --rounds 8 --num-envs 8 --lr 1e-3 --epochs 4 \
        --credit run --seed 1

Not part of CI.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

import torch

from agents import SlotPolicy, make_controller
from agents.training import imitate, pbt_targets, train_slot_policy
from autorl_gym import SEARLEnv
from autorl_gym.app.benchmark import BENCHMARK


def clone_pbt(policy: SlotPolicy, settings: dict, generations: int, seed: int) -> dict:
    """Start from the PBT-explore rule: collect slot features from uniform SEARL runs on the train tasks (one per
    task, ``generations`` generations), then fit the policy to the rule's soft targets on them."""
    features = []
    for k, task in enumerate(BENCHMARK.train_tasks):
        env = SEARLEnv(**{**settings, "task": task})
        controller = make_controller("uniform", env, seed=seed + k)  # with argument actions: SEARL's draws
        obs, info = env.reset(seed=seed + k)
        for _ in range(generations):
            features.append(policy.features(obs, info))
            obs, _, terminated, _, info = env.step(controller(obs, info))
            if terminated:
                break
        env.close()
    batch = torch.cat(features)
    copies = batch[:, -1] > 0  # the copy flag is the last feature
    loss = imitate(policy, batch, pbt_targets(copies, policy.n_ops))
    return {"decisions": len(batch), "copies": int(copies.sum()), "loss": loss}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="directory of the saved policy (written after every round)")
    parser.add_argument("--rounds", type=int, default=24)
    parser.add_argument("--num-envs", type=int, default=8, help="meta-episodes per round, in lockstep")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--epochs", type=int, default=4, help="gradient steps per round")
    parser.add_argument("--entropy-coef", type=float, default=0.01)
    parser.add_argument("--horizon", type=int, default=5, help="generations a decision's lineage is followed")
    parser.add_argument(
        "--credit",
        choices=["lineage", "run"],
        default="lineage",
        help="a decision's lineage fitness (--horizon), or its run's final best against a run of the same seed",
    )
    parser.add_argument("--hidden-sizes", type=int, nargs="+", default=[64, 64])
    parser.add_argument(
        "--init", choices=["uniform", "pbt"], default="uniform", help="start near uniform, or cloned from PBT's rule"
    )
    parser.add_argument("--init-generations", type=int, default=10, help="generations per train task to clone on")
    parser.add_argument(
        "--argument-actions",
        action="store_true",
        help="train on meta-envs with argument actions: the policy names each operator's argument too",
    )
    parser.add_argument(
        "--resume",
        metavar="DIR",
        help="continue a policy this script saved for --rounds more rounds (its history kept; a fresh optimiser, and "
        "run seeds drawn anew from --seed, so not the rounds an uninterrupted run would have made)",
    )
    args = parser.parse_args()

    settings = dict(BENCHMARK.settings)
    if args.argument_actions:
        settings["argument_actions"] = True
    history: list[dict] = []
    earlier_seconds = 0.0
    if args.resume:
        policy = SlotPolicy.load(args.resume, seed=args.seed)
        if (policy.arguments is not None) != args.argument_actions:
            parser.error(f"--resume {args.resume}: give --argument-actions exactly where the saved policy names them")
        history = list(policy.training.get("history", []))
        earlier_seconds = float(policy.training.get("seconds", 0.0))
        start = dict(policy.training.get("start", {}))
        resumed = {"from": args.resume, "after_rounds": len(history), "command": policy.training.get("command")}
        if "resumed" in start:  # a policy resumed before: keep that step's record too
            resumed["earlier"] = start.pop("resumed")
        init = {**start, "resumed": resumed}
    else:
        probe = SEARLEnv(**{**settings, "task": BENCHMARK.train_tasks[0]})
        arguments = probe.arguments if args.argument_actions else None
        policy = SlotPolicy(
            probe.observation_space, probe.action_space, args.hidden_sizes, seed=args.seed, arguments=arguments
        )
        probe.close()
        init = {"init": args.init}
        if args.init == "pbt":
            init.update(clone_pbt(policy, settings, args.init_generations, args.seed))
            print(f"cloned the PBT-explore rule: {init}", flush=True)
    started = time.time()

    def save(entry: dict) -> None:
        entry["round"] = len(history)
        history.append(entry)
        policy.training = {
            "command": " ".join(["python", "benchmarks/release/train_slot_policy.py", *map(shlex.quote, sys.argv[1:])]),
            "benchmark": BENCHMARK.version,
            "tasks": list(BENCHMARK.train_tasks),
            "settings": settings,
            "arguments": vars(args),
            "start": init,
            "rounds_done": len(history),
            "seconds": earlier_seconds + time.time() - started,
            "history": history,
        }
        policy.save(args.out)
        shares = " ".join(f"{s:.2f}" for s in entry["operator_shares"])
        print(
            f"round {entry['round']:3d} {entry['task']:22s} gens {entry['generations']:2d} "
            f"final best median {sorted(entry['final_best'])[len(entry['final_best']) // 2]:9.1f} "
            f"ops [{shares}] entropy {entry['entropy']:.3f} {entry['seconds']:.0f} s",
            flush=True,
        )

    train_slot_policy(
        policy,
        BENCHMARK.train_tasks,
        args.rounds,
        settings,
        num_envs=args.num_envs,
        lr=args.lr,
        epochs=args.epochs,
        entropy_coef=args.entropy_coef,
        horizon=args.horizon,
        callback=save,
        credit=args.credit,
    )


if __name__ == "__main__":
    main()
