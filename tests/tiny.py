"""Settings and small helpers shared by tests."""

from pathlib import Path

import numpy as np
import torch

from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.replay import ReplayMemory

TINY_TD3 = dict(
    task="Pendulum-v1",
    hidden_sizes=[8],
    min_eval_steps=50,
    train_fraction=0.05,
    min_train_steps=20,
    torch_threads=1,
)
"""What most tests' TD3 runs share: one 8-unit layer, short evaluations, a few gradient steps, one thread."""


def tiny(**overrides) -> dict:
    """:data:`TINY_TD3` with ``overrides`` (a population size, a budget...)."""
    return {**TINY_TD3, **overrides}


TINY_DQN = dict(
    task="CartPole-v1",
    population_size=3,
    hidden_sizes=[16],
    min_eval_steps=50,
    budget=1500,
    train_fraction=0.1,
    min_train_steps=20,
    dqn_batch_size=32,
    atoms=11,
    torch_threads=1,
)
"""A tiny Rainbow-DQN run on CartPole."""

TINY_ATARI = dict(
    task="ALE/Pong-v5",
    population_size=2,
    hidden_sizes=[16],
    min_eval_steps=50,
    budget=50_000,
    train_fraction=0.002,
    min_train_steps=4,
    dqn_batch_size=8,
    atoms=11,
    replay_capacity=20_000,
    torch_threads=1,
)
"""A tiny pixel run (frame stacks, a CNN torso) on Pong."""

# 2 members, 200-step Pendulum episodes: the start evaluation and about 2 generations.
TINY_META_EPISODE = dict(
    task="Pendulum-v1",
    population_size=2,
    hidden_sizes=[8],
    min_eval_steps=50,
    budget=1200,
    train_fraction=0.05,
    min_train_steps=20,
)


# Action bounds of the trainer tests' 3-d observation, 2-d action task.
LOW, HIGH = np.array([-1.0, 0.0], dtype=np.float32), np.array([1.0, 3.0], dtype=np.float32)


def agents_from_specs(specs, layer_norm: bool = True, seed: int = 0) -> list[TD3Agent]:
    """Agents for the trainer tests' task (3-d observations, LOW..HIGH actions), one per spec
    ``(hidden sizes, actor activation, critic_1 activation, actor lr, critic lr)``, from one generator."""
    g = torch.Generator().manual_seed(seed)
    agents = []
    for hidden, actor_act, critic_act, actor_lr, critic_lr in specs:
        agent = TD3Agent(
            3, LOW, HIGH, hidden, activation=actor_act, layer_norm=layer_norm, actor_lr=actor_lr, critic_lr=critic_lr,
            generator=g,
        )  # fmt: skip
        agent.critic_1.set_activation(critic_act)
        agents.append(agent)
    return agents


def make_replay(n: int = 2000, seed: int = 0) -> ReplayMemory:
    """A replay of ``n`` random transitions (3-d observations, actions within LOW..HIGH)."""
    rng = np.random.default_rng(seed)
    replay = ReplayMemory(4000, (3,), (2,))
    replay.add(
        rng.normal(size=(n, 3)),
        rng.uniform(LOW, HIGH, size=(n, 2)),
        rng.normal(size=n),
        rng.normal(size=(n, 3)),
        (rng.random(n) < 0.1).astype(np.float32),
    )
    return replay


def max_weight_diff(a: TD3Agent, b: TD3Agent) -> float:
    """The largest absolute difference between two agents' weights."""
    return max(
        (p - q).abs().max().item()
        for name in a.networks
        for p, q in zip(a.networks[name].parameters(), b.networks[name].parameters())
    )


def progress_rows(run_dir) -> list[dict]:
    """A run directory's ``progress.csv`` rows, the timings (``time_*``, ``wall_time``) left out: what two runs that
    are the same run share."""
    import csv

    with open(Path(run_dir) / "progress.csv", newline="") as f:
        return [
            {k: v for k, v in row.items() if not k.startswith("time_") and k != "wall_time"}
            for row in csv.DictReader(f)
        ]


def stopped_and_resumed(tmp_path, stop_after: int = 1, **settings) -> tuple[list[dict], list[dict]]:
    """``progress.csv`` rows (timings left out) of a run of ``settings`` stopped after generation ``stop_after``
    (as a crash or Ctrl-C would leave it) and resumed, and of the same run uninterrupted: equal for an exact resume,
    the budget the same in both (a controller that reads ``budget_spent`` sees the same observations)."""
    from autorl_gym.app.runner import run_experiment
    from autorl_gym.config import SEARLConfig

    def progress(name: str, on_generation=None) -> list[dict]:
        cfg = SEARLConfig.from_kwargs(**settings, out=str(tmp_path / name), verbosity="quiet", test_episodes=0)
        result = run_experiment(cfg, on_generation=on_generation)
        if on_generation is not None:
            assert result.stopped
            run_experiment(cfg, resume=True)
        return progress_rows(tmp_path / name)

    straight = progress("straight")
    return progress("resumed", lambda row: int(row["generation"]) >= stop_after), straight
