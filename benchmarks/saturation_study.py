"""Why does a population collapse for good? Mutate a trained elite, train it as SEARL would, watch its actor.

From a checkpoint of a run that learned (``--checkpoint``), the elite is copied, given one
operator (``--operators``), and trained for ``--phases`` SEARL training phases of ``--steps``
updates each on the checkpoint's shared replay, once per setting (``--settings``: name=key=value
of ``TD3Config``/``PopulationConfig`` fields, e.g. ``noclip=grad_clip=0``). After every phase:

- actor saturation: the fraction of replay states whose action lies within 1 % of the bounds;
- the largest pre-tanh output of the actor on those states (tanh is exactly 1 in float32 past ~9);
- the phase's mean critic loss;
- the noise-free return of ``--episodes`` fresh episodes.

Each (operator, setting) runs with ``--seeds`` mutation/training seeds; the script prints one line per
run and phase, so a reader sees whether saturation comes, and whether it ever goes.

    python benchmarks/saturation_study.py --checkpoint runs/p4/checkpoints/gen_000026.pt \\
        --operators noop activation --settings default noclip=grad_clip=0 --seeds 0 1 2 --phases 4
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from autorl_gym.config import ACTIVATIONS
from autorl_gym.env import SEARLEnv
from autorl_gym.evaluation import make_task, noise_free_returns
from autorl_gym.mutation import OPERATOR_CODES, mutate
from autorl_gym.trainers.sequential import train_td3


def apply(operator: str, agent, rng: np.random.Generator, cfg) -> dict:
    """A SEARL operator by name, or ``activation:actor`` / ``activation:critics``: the activation operator on
    the actor only, or on the critics only (to tell which half of the change does the damage)."""
    if operator in OPERATOR_CODES:
        return mutate(agent, OPERATOR_CODES[operator], rng, cfg)
    which = {"activation:actor": ["actor"], "activation:critics": ["critic_1", "critic_2"]}[operator]
    changes = {}
    for name in which:
        net = agent.networks[name]
        choices = [a for a in ACTIVATIONS if a != net.activation]
        net.set_activation(choices[int(rng.integers(len(choices)))])
        changes[name] = net.activation
    return {"operator": operator, "argument": changes}


@torch.no_grad()
def actor_state(agent, states: torch.Tensor) -> tuple[float, float]:
    """(saturated fraction, largest |pre-tanh output|) of the actor on ``states``."""
    pre = agent.actor.pre_output(states)
    return float((torch.tanh(pre).abs() > 0.98).float().mean()), float(pre.abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--operators", nargs="+", default=["noop", "activation"])
    parser.add_argument("--settings", nargs="+", default=["default"], help="NAME or NAME=field=value,field=value")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--phases", type=int, default=4)
    parser.add_argument("--steps", type=int, default=800, help="updates per phase (the collapse run: 0.5 x 1,600)")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    env = SEARLEnv.load(args.checkpoint)
    searl = env.searl
    elite = searl.population[0]
    replay = searl.replay
    idx = np.linspace(0, len(replay) - 1, min(len(replay), 1000)).astype(np.int64)
    states = torch.as_tensor(replay.obs[idx])
    task = make_task(env.task)
    sat, pre = actor_state(elite.agent, states)
    start = np.mean(noise_free_returns(elite.agent, task, args.episodes, np.random.default_rng(99)))
    print(
        f"{args.checkpoint}: elite {elite.id} {elite.agent.hidden_sizes}, activation {elite.agent.actor.activation}, "
    )
    print(f"  saturation {sat:.2f}, max |pre-tanh| {pre:.1f}, noise-free return {start:.1f}; replay {len(replay):,}")
    print(
        f"{'operator':>18} {'setting':>10} {'seed':>4} {'phase':>5} {'saturated':>9} {'max pre':>8} "
        f"{'critic loss':>11} {'return':>8}"
    )
    for operator in args.operators:
        for setting in args.settings:
            name, _, fields = setting.partition("=")
            td3_cfg = env.config.td3
            for item in filter(None, fields.split(",")):
                key, value = item.split("=")
                td3_cfg = dataclasses.replace(td3_cfg, **{key: type(getattr(td3_cfg, key))(value)})
            for seed in args.seeds:
                agent = elite.agent.clone()
                record = apply(operator, agent, np.random.default_rng(seed), env.config.mutation)
                for phase in range(1, args.phases + 1):
                    stats = train_td3(agent, replay, args.steps, td3_cfg, seed=1000 * seed + phase)
                    sat, pre = actor_state(agent, states)
                    ret = np.mean(noise_free_returns(agent, task, args.episodes, np.random.default_rng(phase)))
                    arg = record["argument"] if phase == 1 else ""
                    print(
                        f"{operator:>18} {name:>10} {seed:>4} {phase:>5} {sat:>9.2f} {pre:>8.1f} "
                        f"{stats.value_loss:>11.1f} {ret:>8.1f}  {arg}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
