"""Write your own controller in ten lines and run it on the SEARL meta-environment.

    python examples/custom_policy.py                      # Pendulum-v1, cheap settings, well under a minute
    python examples/custom_policy.py --task Reacher-v5 --budget 10000

A controller is any callable ``policy(observation, info) -> action`` (one
operator code per slot; see ``agents.MutationPolicy``). This one keeps the
elite as it is, retunes the learning rate of the members that got worse last
generation, and lets the rest explore weights and architecture.
"""

from __future__ import annotations

import argparse

import numpy as np

from agents import CHEAP_META_EPISODE, UniformMutationPolicy, run_meta_episode
from autorl_gym import OPERATOR_CODES, SEARLEnv


class KeepEliteTuneLosers:
    """Slot 0 (the elite): noop. A slot whose lineage lost fitness: hyperparameter. Others: gaussian or architecture."""

    def __init__(self, action_space, seed=None):
        self.n = len(action_space.nvec)
        self.rng = np.random.default_rng(seed)

    def __call__(self, observation, info):
        newest, previous = observation["fitness"][:, 0], observation["fitness"][:, 1]  # symlog fitness, newest first
        explore = self.rng.choice([OPERATOR_CODES["gaussian"], OPERATOR_CODES["architecture"]], size=self.n)
        action = np.where(newest < previous, OPERATOR_CODES["hyperparameter"], explore)
        action[0] = OPERATOR_CODES["noop"]
        return action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Pendulum-v1")
    parser.add_argument("--budget", type=int, default=CHEAP_META_EPISODE["budget"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = SEARLEnv(**{**CHEAP_META_EPISODE, "task": args.task, "budget": args.budget})
    for name, policy in (
        ("custom", KeepEliteTuneLosers(env.action_space, seed=args.seed)),
        ("uniform (SEARL)", UniformMutationPolicy(env.action_space, seed=args.seed)),
    ):
        s = run_meta_episode(env, policy, seed=args.seed)
        print(
            f"{name:<16} {s['task']}: best fitness {s['initial_best']:8.1f} -> {s['final_best']:8.1f} in "
            f"{s['generations']} generations, {s['interactions']:,} interactions, {s['seconds']:.0f} s; "
            f"operators {s['operators']}"
        )
    env.close()


if __name__ == "__main__":
    main()
