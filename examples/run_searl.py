"""Run default SEARL (uniform-random mutations) on a Gymnasium task and report the elite.

python examples/run_searl.py                       # Pendulum-v1, a few minutes on a laptop CPU
python examples/run_searl.py --task HalfCheetah-v5 --population-size 10 --budget 1000000
"""

from __future__ import annotations

import argparse
import logging
import time

import gymnasium as gym
import numpy as np

import autorl_gym  # noqa: F401  (registers autorl_gym/SEARL-v0)
from agents import UniformMutationPolicy
from autorl_gym.evaluation import noise_free_return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Pendulum-v1", help="any Gymnasium continuous-action task id")
    parser.add_argument("--population-size", type=int, default=4)
    parser.add_argument("--budget", type=int, default=40_000, help="environment interactions of the whole population")
    parser.add_argument("--hidden-sizes", type=int, nargs="+", default=[128], help="start architecture")
    parser.add_argument("--min-eval-steps", type=int, default=250)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=1, help="small networks train fastest on one thread")
    parser.add_argument("--test-episodes", type=int, default=5, help="noise-free episodes to test the final elite")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    env = gym.make(
        "autorl_gym/SEARL-v0",
        task=args.task,
        population_size=args.population_size,
        budget=args.budget,
        hidden_sizes=args.hidden_sizes,
        min_eval_steps=args.min_eval_steps,
        torch_threads=args.torch_threads,
    )
    policy = UniformMutationPolicy(env.action_space, seed=args.seed)
    start = time.perf_counter()
    obs, info = env.reset(seed=args.seed)
    print(f"SEARL on {args.task}: population {args.population_size}, budget {args.budget:,} interactions")
    print(
        f"gen {info['generation']:3d}  interactions {info['interactions']:8,d}  "
        f"best fitness {info['best_fitness']:9.1f}"
    )
    terminated = False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        ops = ",".join(r["operator"][:4] for r in info["records"])
        print(
            f"gen {info['generation']:3d}  interactions {info['interactions']:8,d}  "
            f"best fitness {info['best_fitness']:9.1f}"
            f"  ({time.perf_counter() - start:5.0f} s)  ops {ops}"
        )
    searl = env.unwrapped.searl
    elite = searl.population[0]  # slot 0 holds the best member of the last evaluation
    test = noise_free_return(elite.agent, searl.envs[0], args.test_episodes, np.random.default_rng(args.seed))
    hp = elite.hyperparameters()
    print(
        f"\nelite (id {elite.id}): noise-free return {test:.1f} over {args.test_episodes} episodes; "
        f"hidden {hp['hidden_sizes']}, activations {hp['activation']}, "
        f"actor lr {hp['actor_lr']:.2e}, critic lr {hp['critic_lr']:.2e}"
    )
    env.close()


if __name__ == "__main__":
    main()
