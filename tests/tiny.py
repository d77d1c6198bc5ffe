"""Settings and small helpers shared by tests."""

import numpy as np
import torch

from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.replay import SharedReplay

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


def make_replay(n: int = 2000, seed: int = 0) -> SharedReplay:
    """A replay of ``n`` random transitions (3-d observations, actions within LOW..HIGH)."""
    rng = np.random.default_rng(seed)
    replay = SharedReplay(4000, (3,), (2,))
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
