"""Run default SEARL (uniform-random mutations) on a Gymnasium task and keep the best validated agent.

Every generation the elite is tested on noise-free episodes with fresh seeds (not counted as interactions, as the
paper), as many as `autorl-gym run` tests (its `test_episodes`); the best of those is the agent to keep, written to
OUT/best_agent.pt as `autorl-gym run` writes it, for `autorl_gym.load_agent(OUT)` and `autorl-gym evaluate OUT`.
The last elite was selected on one noisy episode, so it can be a lucky draw: every elite's test is printed.

python examples/run_searl.py                       # Pendulum-v1, a few minutes on a laptop CPU
python examples/run_searl.py --task HalfCheetah-v5 --population-size 10 --budget 1000000
python examples/run_searl.py --task CartPole-v1    # a discrete task: Rainbow-style DQN members
python examples/run_searl.py --task ALE/Pong-v5    # pixels (pip install 'autorl-gym[atari]'): slow on a CPU
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import gymnasium as gym

import autorl_gym  # noqa: F401  (registers autorl_gym/SEARL-v0)
from agents import UniformMutationPolicy
from autorl_gym.app.run_directory import RunDirectory, save_best_agent
from autorl_gym.config import ExperimentConfig
from autorl_gym.elite import EliteValidator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Pendulum-v1", help="any Gymnasium task id (Box or Discrete actions)")
    parser.add_argument("--population-size", type=int, default=4)
    parser.add_argument("--budget", type=int, default=40_000, help="environment interactions of the whole population")
    parser.add_argument("--hidden-sizes", type=int, nargs="+", default=[128], help="start architecture")
    parser.add_argument("--min-eval-steps", type=int, default=250)
    parser.add_argument(
        "--replay-capacity", type=int, default=None, help="default: 1,000,000; 100,000 for Atari (56 kB each)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="default: the cores the machine's load leaves free"
    )
    parser.add_argument(
        "--test-episodes",
        type=int,
        default=ExperimentConfig.test_episodes,
        help="noise-free episodes that test each elite (default: as autorl-gym run, %(default)s)",
    )
    parser.add_argument("--out", default="runs/quickstart", help="where best_agent.pt goes (default: %(default)s)")
    args = parser.parse_args()
    if args.test_episodes < 1:  # the agent to keep is the best validated one
        parser.error(f"--test-episodes {args.test_episodes}: at least 1 is needed to choose the agent to keep")
    out = RunDirectory(args.out)
    if out.has_run():  # its best_agent.pt belongs to that run
        parser.error(f"--out {args.out!r} holds a run of autorl-gym run: choose another directory")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    env = gym.make(
        "autorl_gym/SEARL-v0",
        task=args.task,
        population_size=args.population_size,
        budget=args.budget,
        hidden_sizes=args.hidden_sizes,
        min_eval_steps=args.min_eval_steps,
        torch_threads=args.torch_threads,
        replay_capacity=args.replay_capacity or (100_000 if args.task.startswith("ALE/") else 1_000_000),
    )
    policy = UniformMutationPolicy(env.action_space, seed=args.seed)
    # The elite of every generation on fresh noise-free episodes; the best one so far is written to best_agent.pt.
    validator = EliteValidator(args.task, args.test_episodes, seed=args.seed)
    Path(args.out).mkdir(parents=True, exist_ok=True)

    def validate(info) -> str:
        elite = env.unwrapped.searl.population[0]
        test = validator(elite, info["generation"])
        if test.improved:
            save_best_agent(
                out.best_agent, env.unwrapped, elite, info["generation"], info["interactions"], test.returns
            )
        return (
            f"gen {info['generation']:3d}  interactions {info['interactions']:8,d}  "
            f"best fitness {info['best_fitness']:9.1f}  elite test {test.mean:8.1f}  "
            f"({time.perf_counter() - start:5.0f} s)"
        )

    start = time.perf_counter()
    obs, info = env.reset(seed=args.seed)
    print(f"SEARL on {args.task}: population {args.population_size}, budget {args.budget:,} interactions")
    print(validate(info))
    terminated = False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        print(validate(info) + "  ops " + ",".join(r["operator"][:4] for r in info["records"]))
    best = validator.best_hyperparameters
    print(
        f"\nbest validated agent: generation {validator.best_generation}, noise-free return "
        f"{validator.best_return:.1f} over {args.test_episodes} episodes; hidden {best['hidden_sizes']}, activations "
        f"{best['activation']}, actor lr {best['actor_lr']:.2e}, critic lr {best['critic_lr']:.2e}\n"
        f'saved to {out.best_agent}: in Python `agent = autorl_gym.load_agent("{args.out}")`, then '
        f"`action, _ = agent.predict(observation, deterministic=True)`; test it with `autorl-gym evaluate {args.out}`"
    )
    validator.close()
    env.close()


if __name__ == "__main__":
    main()
