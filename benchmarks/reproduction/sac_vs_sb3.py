"""SAC at equal interactions: SEARL-SAC (a population), one SAC agent of this package, and Stable-Baselines3's SAC.

For each seed, each method spends ``--budget`` environment interactions on ``--task``; the score is the
noise-free return of the agent it ends with, on the seed's ``EPISODES`` evaluation episodes, the same episodes for
every method, through ``predict(obs, deterministic=True)``: SB3's final model, and this package's final elite (the
last checkpoint's slot 0: the member the last selection ranked first; ``single``: its one agent). Like with like:
neither is picked by extra evaluations. Beside it, not compared: this package's ``best_agent.pt`` (the best of its
periodic noise-free validations, which SB3's default loop has no counterpart of) on the same episodes, and the
interactions spent when it was saved. Printed: one row per method and seed, then the median and the range over
seeds of the final agents' scores.

- ``sb3``: ``stable_baselines3.SAC("MlpPolicy", env)`` with every default (``pip install stable-baselines3``).
- ``single``: ``--method single --algorithm sac`` with SB3's network and rates (``[256, 256]``, no LayerNorm,
  3e-4) and one update per interaction.
- ``searl``: default SEARL with ``--algorithm sac`` (``--population-size``, the paper's loop and defaults).
- ``single-kept``, ``single-episode``, ``single-sb3``: ``single`` with one of the run loop's differences to SB3
  removed (``VARIANTS``): the learner kept from phase to phase (``reset_learner: false``; by default SEARL's rule
  re-creates the target critics and the Adam optimisers every training phase), training after every episode
  instead of every 250+ steps (``min_eval_steps: 1``), and both together with SB3's 100 random steps.

Every method runs on one torch thread, so that two of these scripts can share the 2-core machine.

    python benchmarks/reproduction/sac_vs_sb3.py --task Pendulum-v1 --budget 12000 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.app.runner import load_latest, run_experiment
from autorl_gym.config import SEARLConfig
from autorl_gym.trained import TrainedAgent, load_agent

SB3_NET = dict(hidden_sizes=[256, 256], layer_norm=False, actor_lr=3e-4, critic_lr=3e-4)
"""``single``'s network and rates: SB3's SAC defaults."""
VARIANTS: dict[str, dict] = {
    "single": {},
    "single-kept": {"reset_learner": False},
    "single-episode": {"min_eval_steps": 1},
    "single-sb3": {"reset_learner": False, "min_eval_steps": 1, "min_train_steps": 1, "test_every": 1},
}
"""``single`` and its loop variants: the settings each adds to ``SB3_NET`` (``method: single``)."""
METHODS = ["sb3", *VARIANTS, "searl"]


EPISODES = 20
"""Every method's final agent is scored on the same ``EPISODES`` noise-free episodes per seed (reset seeds
``10_000 + 100 * seed + episode``): on Pendulum the start state alone moves a 10-episode mean by tens."""


def mean_return(model, task: str, seed: int) -> float:
    """The mean return of ``model.predict(obs, deterministic=True)`` (SB3's signature, which ``TrainedAgent``
    shares) over the seed's ``EPISODES`` evaluation episodes."""
    import gymnasium as gym

    env = gym.make(task)
    returns = []
    for episode in range(EPISODES):
        obs, _ = env.reset(seed=10_000 + 100 * seed + episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def sb3_return(task: str, budget: int, seed: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make(task), seed=seed, verbose=0, device="cpu")
    model.learn(total_timesteps=budget)
    return mean_return(model, task, seed)


def ours_return(task: str, budget: int, seed: int, method: str, population: int, out: Path) -> tuple[float, float, int]:
    """(the final elite's return on the evaluation episodes, ``best_agent.pt``'s return on the same episodes, the
    interactions spent when ``best_agent.pt`` was saved)."""
    settings = dict(task=task, algorithm="sac", budget=budget, seed=seed, out=str(out), verbosity="quiet",
                    torch_threads=1)  # fmt: skip
    if method in VARIANTS:
        settings.update(method="single", **SB3_NET, **VARIANTS[method])
    else:
        settings.update(population_size=population)
    result = run_experiment(SEARLConfig.from_kwargs(**settings))
    env, _ = load_latest(RunDirectory(out))
    if env.searl.interactions != result.interactions:
        raise RuntimeError(f"the newest checkpoint of {out} is not the run's end")
    final = TrainedAgent(env.searl.population[0].agent, {"task": task})
    env.close()
    best = load_agent(out)
    return mean_return(final, task, seed), mean_return(best, task, seed), int(best.info["interactions"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Pendulum-v1")
    parser.add_argument("--budget", type=int, default=12_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--population-size", type=int, default=4)
    parser.add_argument("--methods", nargs="+", default=["sb3", "single", "searl"], choices=METHODS)
    args = parser.parse_args()
    torch.set_num_threads(1)  # SB3 uses torch's default (every core) otherwise
    finals: dict[str, list[float]] = {m: [] for m in args.methods}
    print(f"{args.task}, {args.budget:,} interactions per method and seed")
    print(f"| method | seed | final agent ({EPISODES} episodes) | best_agent.pt (same episodes, not compared) "
          "| best saved at | wall s |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            for method in args.methods:
                start = time.perf_counter()
                if method == "sb3":
                    final, best, saved = sb3_return(args.task, args.budget, seed), float("nan"), args.budget
                else:
                    out = Path(tmp) / f"{method}-{seed}"
                    final, best, saved = ours_return(args.task, args.budget, seed, method, args.population_size, out)
                finals[method].append(final)
                wall = time.perf_counter() - start
                best_text = "-" if np.isnan(best) else f"{best:.1f}"
                print(f"| {method} | {seed} | {final:.1f} | {best_text} | {saved:,} | {wall:.0f} |", flush=True)
    print()
    print("| method | median final agent | range over seeds |")
    print("|---|---|---|")
    for method, values in finals.items():
        print(f"| {method} | {statistics.median(values):.1f} | {min(values):.1f} .. {max(values):.1f} |")


if __name__ == "__main__":
    main()
