"""SEARL (N members, shared replay) vs a single TD3 run of the same code, against ALL interactions.

Both use the same TD3 agent, replay, rollouts and training phase (autorl_gym's
code). The single run alternates one evaluation chunk (>= min_eval_steps
steps, whole episodes, noise 0.1; every step counted) with as many TD3
updates as it collected (TD3's usual update-to-data ratio of 1). SEARL runs
with its defaults (train fraction 0.5 of the whole population's frames per
member). After every chunk / generation the current agent (SEARL: the elite)
is tested for ``--test-episodes`` noise-free episodes (not counted).

    python benchmarks/searl_vs_td3.py                      # Pendulum-v1, N=10, 3 seeds (~30 min on 2 cores)
    python benchmarks/searl_vs_td3.py --seeds 0 --searl-budget 12000 --td3-budget 4000   # smoke test
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.app.runner import RunDirectory, run_experiment
from autorl_gym.config import SEARLConfig
from autorl_gym.evaluation import make_task, noise_free_return, rollout
from autorl_gym.replay import ReplayMemory
from autorl_gym.trainers.sequential import train_td3


def single_td3(task: str, budget: int, seed: int, min_eval_steps: int, test_episodes: int) -> list[tuple[int, float]]:
    cfg = SEARLConfig.from_kwargs(task=task, population_size=2, budget=max(budget, 2 * min_eval_steps))
    env, test_env = make_task(task), make_task(task)
    rng = np.random.default_rng(seed)
    obs_dim = int(np.prod(env.observation_space.shape))
    agent = TD3Agent(
        obs_dim,
        env.action_space.low.reshape(-1),
        env.action_space.high.reshape(-1),
        cfg.population.hidden_sizes,
        generator=torch.Generator().manual_seed(seed),
    )
    replay = ReplayMemory(cfg.run.replay_capacity, (obs_dim,), (agent.action_low.numel(),))
    interactions, curve = 0, []
    while interactions < budget:
        result = rollout(agent, env, rng, min_eval_steps, cfg.run.exploration_noise)
        t = result.transitions
        replay.add(t["obs"], t["actions"], t["rewards"], t["next_obs"], t["terminated"])
        interactions += result.steps
        train_td3(agent, replay, result.steps, cfg.td3, int(rng.integers(2**62)))
        curve.append(
            (
                interactions,
                noise_free_return(agent, test_env, test_episodes, np.random.default_rng([seed, interactions])),
            )
        )
    return curve


def searl(task: str, budget: int, seed: int, population: int, test_episodes: int) -> list[tuple[int, float]]:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SEARLConfig.from_kwargs(
            task=task,
            population_size=population,
            budget=budget,
            seed=seed,
            out=str(Path(tmp) / "run"),
            test_episodes=test_episodes,
            verbosity="quiet",
            checkpoint_every=0,
        )
        run_experiment(cfg)
        rows = RunDirectory(Path(tmp) / "run").read_progress()
    return [(int(r["interactions"]), r["elite_test_return"]) for r in rows]


def value_at(curve: list[tuple[int, float]], x: float) -> float:
    """The last tested return at or before ``x`` interactions."""
    before = [r for i, r in curve if i <= x]
    return before[-1] if before else float("nan")


def first_reaching(curve: list[tuple[int, float]], target: float) -> float:
    hits = [i for i, r in curve if r >= target]
    return float(hits[0]) if hits else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Pendulum-v1")
    parser.add_argument("--population-size", type=int, default=10)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--td3-budget", type=int, default=15_000)
    parser.add_argument("--searl-budget", type=int, default=45_000)
    parser.add_argument("--min-eval-steps", type=int, default=250)
    parser.add_argument("--test-episodes", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=None, help="write the curves as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows, curves = [], {}
    for seed in args.seeds:
        t0 = time.perf_counter()
        td3 = single_td3(args.task, args.td3_budget, seed, args.min_eval_steps, args.test_episodes)
        t1 = time.perf_counter()
        pop = searl(args.task, args.searl_budget, seed, args.population_size, args.test_episodes)
        t2 = time.perf_counter()
        curves[seed] = {"td3": td3, "searl": pop}
        final_x, final = td3[-1]
        reach = first_reaching(pop, final)
        rows.append(
            (
                seed,
                final_x,
                final,
                value_at(pop, final_x),
                value_at(pop, 2 * final_x),
                value_at(pop, 3 * final_x),
                pop[-1][0],
                pop[-1][1],
                reach,
                t1 - t0,
                t2 - t1,
            )
        )
        print(
            f"seed {seed}: TD3 {final:.1f} at {final_x}; "
            f"SEARL reaches it at {reach} (final {pop[-1][1]:.1f} at {pop[-1][0]})",
            flush=True,
        )
    print(
        f"\n{args.task}, SEARL N={args.population_size} vs single TD3 "
        "(noise-free test return of the elite / the agent)\n"
    )
    print(
        "| seed | TD3 final (at interactions) | SEARL at 1x | SEARL at 2x | SEARL at 3x | SEARL final (at) "
        "| SEARL first reaches TD3 final at | ratio | wall s (TD3 / SEARL) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for seed, fx, f, s1, s2, s3, sx, sf, reach, w1, w2 in rows:
        print(
            f"| {seed} | {f:.1f} ({fx:,}) | {s1:.1f} | {s2:.1f} | {s3:.1f} | {sf:.1f} ({sx:,}) "
            f"| {reach:,.0f} | {reach / fx:.2f}x | {w1:.0f} / {w2:.0f} |"
        )
    ratios = [r[8] / r[1] for r in rows]
    print(
        f"\nmedian interactions ratio (SEARL reaching TD3's final return / TD3's budget): {np.nanmedian(ratios):.2f}x"
    )
    if args.out:
        Path(args.out).write_text(json.dumps(curves))


if __name__ == "__main__":
    main()
