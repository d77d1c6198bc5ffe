"""Train a Stable-Baselines3 PPO controller on the controller benchmark's train tasks, through the vector env's
SB3 adapter (``agents.sb3``), as the learned controller's counterpart.

Rounds of ``--num-envs`` meta-episodes in lockstep on one train task each (the task cycling), at the benchmark's
settings (``autorl_gym.app.benchmark.BENCHMARK``, with ``--argument-actions`` its meta-env's argument actions); each
round is one PPO rollout of ``--n-steps`` generations per run and its update. The reward is the meta-env's (the best
fitness's improvement), normalised per task by SB3's ``VecNormalize`` (each task its own running return scale: a
Pendulum and a Reacher run then count alike), ``gamma`` 1 (a meta-episode's return is its whole improvement). The
controller is saved after every round into ``--out`` (tensor-only ``policy.pt`` and ``policy.json`` with this
command, the settings and the per-round history): ``--controller-path OUT``.

    python benchmarks/release/train_sb3_ppo.py --out DIR --rounds 24 --num-envs 8 --argument-actions

Not part of CI.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

import numpy as np

from agents.sb3 import SB3Policy, make_sb3_vec_env, ppo_policy_kwargs
from autorl_gym import SEARLVectorEnv
from autorl_gym.app.benchmark import BENCHMARK


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="directory of the saved controller (written after every round)")
    parser.add_argument("--rounds", type=int, default=24)
    parser.add_argument("--num-envs", type=int, default=8, help="meta-episodes per round, in lockstep")
    parser.add_argument("--n-steps", type=int, default=24, help="generations per run in one PPO rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--epochs", type=int, default=10, help="PPO epochs per rollout")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--entropy-coef", type=float, default=0.01)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--argument-actions", action="store_true", help="name each operator's argument too")
    args = parser.parse_args()
    if min(args.rounds, args.num_envs, args.n_steps, args.epochs, args.batch_size) < 1:
        parser.error("--rounds, --num-envs, --n-steps, --epochs and --batch-size must be >= 1")

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    settings = dict(BENCHMARK.settings)
    if args.argument_actions:
        settings["argument_actions"] = True
    tasks = list(BENCHMARK.train_tasks)
    envs = {}
    for k, task in enumerate(tasks):
        vec = make_sb3_vec_env(SEARLVectorEnv(args.num_envs, **{**settings, "task": task}))
        vec.seed(args.seed * 1000 + 100 * k)
        envs[task] = VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=1.0)
    model = PPO(
        "MlpPolicy",
        envs[tasks[0]],
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=1.0,
        gae_lambda=0.95,
        ent_coef=args.entropy_coef,
        policy_kwargs=ppo_policy_kwargs(args.net_arch),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    probe = envs[tasks[0]].venv.venv.envs[0]
    controller = SB3Policy.from_model(model, probe, args.net_arch, seed=args.seed)
    history: list[dict] = []
    started = time.time()
    for round_index in range(args.rounds):
        start = time.perf_counter()
        task = tasks[round_index % len(tasks)]
        model.set_env(envs[task])  # its runs restart (SB3 resets a new env): every rollout starts meta-episodes
        model.learn(total_timesteps=args.n_steps * args.num_envs, reset_num_timesteps=False)
        actions = model.rollout_buffer.actions.reshape(-1, model.rollout_buffer.actions.shape[-1]).astype(np.int64)
        operators = actions[:, 0::2] if args.argument_actions else actions
        shares = np.bincount(operators.reshape(-1), minlength=5) / operators.size
        finished = [ep for ep in model.ep_info_buffer] if model.ep_info_buffer else []
        entry = {
            "round": round_index,
            "task": task,
            "operator_shares": shares.tolist(),
            "entropy_loss": float(model.logger.name_to_value.get("train/entropy_loss", float("nan"))),
            "episodes_finished": len(finished),
            "seconds": time.perf_counter() - start,
        }
        history.append(entry)
        controller.training = {
            "command": " ".join(["python", "benchmarks/release/train_sb3_ppo.py", *map(shlex.quote, sys.argv[1:])]),
            "benchmark": BENCHMARK.version,
            "tasks": tasks,
            "settings": settings,
            "arguments": vars(args),
            "rounds_done": len(history),
            "seconds": time.time() - started,
            "history": history,
        }
        controller.save(args.out)
        print(
            f"round {round_index:3d} {task:22s} ops [{' '.join(f'{s:.2f}' for s in shares)}] "
            f"entropy loss {entry['entropy_loss']:.3f} {entry['seconds']:.0f} s",
            flush=True,
        )
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
