"""TD3 as SEARL's inner algorithm for continuous actions (the paper's): the registry's ``"td3"``.

The agent and its update are :mod:`autorl_gym.algorithms.td3`; its trainer backends :mod:`autorl_gym.trainers`
(the reference, the stacked and the fused one).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from autorl_gym.algorithms.base import Algorithm, TaskSpec
from autorl_gym.algorithms.td3 import TD3Agent
from autorl_gym.config import RunConfig
from autorl_gym.replay import ReplayMemory
from autorl_gym.search_space import RANDOM_SEARCH_SPACE
from autorl_gym.trainers import BACKENDS, Trainer, make_trainer, resolve_trainer


class ActorCritic(Algorithm):
    """What the continuous-action algorithms share (TD3, SAC): an actor and twin critics reading the action in the
    task's units, a ``Box`` action space, one kind of replay; the actor gives ``actor_outputs`` values per action
    dimension (TD3 1: the action; SAC 2: a mean and a log-std)."""

    space_description = "a continuous gymnasium.spaces.Box"
    agent_networks = (frozenset({"actor", "critic_1", "critic_2"}),)
    random_search_space = RANDOM_SEARCH_SPACE
    actor_outputs = 1

    @classmethod
    def handles(cls, space: gym.Space) -> bool:
        return isinstance(space, gym.spaces.Box)

    @classmethod
    def check_fits(cls, agent: Any, spec: TaskSpec) -> None:
        space, act_dim = spec.action_space, agent.actor.out_dim // cls.actor_outputs
        if not isinstance(space, gym.spaces.Box) or act_dim != int(np.prod(space.shape)):
            raise ValueError(
                f"a {cls.name.upper()} agent of {act_dim} action dimensions cannot act in {spec.task!r} ({space})"
            )
        if agent.actor.in_dim != spec.obs_dim:
            shape = list(spec.observation_space.shape)
            raise ValueError(f"the agent reads {agent.actor.in_dim} observation values, {spec.task!r} gives {shape}")

    def __init__(self, cfg, spec: TaskSpec) -> None:
        super().__init__(cfg, spec)
        self.action_low = spec.action_space.low.astype(np.float32).reshape(-1)
        self.action_high = spec.action_space.high.astype(np.float32).reshape(-1)

    @property
    def batch_size(self) -> int:
        """Transitions per gradient step (for the memory estimate)."""
        raise NotImplementedError

    def new_replay(self) -> ReplayMemory:
        return ReplayMemory(self.cfg.run.replay_capacity, (self.spec.obs_dim,), (self.action_low.size,))

    def network_widths(self, hidden: Sequence[int]) -> tuple[list[list[int]], bool, int]:
        obs, act = self.spec.obs_dim, self.action_low.size
        actor = [obs, *hidden, self.actor_outputs * act]
        return [actor] + [[obs + act, *hidden, 1]] * 2, False, self.batch_size

    def expected_networks(self) -> dict[str, tuple[int | None, int]]:
        act = self.action_low.size
        critic = (self.spec.obs_dim + act, 1)
        return {"actor": (self.spec.obs_dim, self.actor_outputs * act), "critic_1": critic, "critic_2": critic}


class TD3(ActorCritic):
    """TD3 (Fujimoto et al., 2018) members: an actor and twin critics each."""

    name = "td3"
    backends = BACKENDS
    learning_rates = TD3Agent.LEARNING_RATES
    lockstep = True
    measures_saturation = True

    @classmethod
    def resolve_trainer(
        cls, name: str, device: str | torch.device, population_size: int, pixels: bool, keep_learner: bool
    ) -> str:
        """``"auto"``: ``"fused"`` on a CPU where the kernels build, else ``"stacked"``
        (:func:`autorl_gym.trainers.resolve_trainer`)."""
        return resolve_trainer(name, device, keep_learner=keep_learner)

    @classmethod
    def default_exploration(cls) -> float:
        return RunConfig().exploration_noise

    @classmethod
    def agent_from_state(cls, state: dict[str, Any], device: str | torch.device = "cpu") -> TD3Agent:
        return TD3Agent.from_state(state, device)

    # ----------------------------------------------------------------- a run
    @property
    def exploration(self) -> float:
        return self.cfg.run.exploration_noise

    @property
    def batch_size(self) -> int:
        return self.cfg.td3.batch_size

    def new_agent(self, start: dict[str, Any], generator: torch.Generator) -> TD3Agent:
        p = self.cfg.population
        return TD3Agent(
            self.spec.obs_dim,
            self.action_low,
            self.action_high,
            start["hidden_sizes"],
            activation=start["activation"],
            layer_norm=p.layer_norm,
            actor_lr=start["actor_lr"],
            critic_lr=start["critic_lr"],
            max_layers=p.max_layers,
            max_units=p.max_units,
            generator=generator,
            device=self.cfg.run.device,
            critic_output_scale=p.critic_output_scale,
        )

    def make_trainer(self) -> Trainer:
        run = self.cfg.run
        return make_trainer(
            run.trainer, self.cfg.td3, run.device, run.cuda_graphs, run.tf32, keep_learner=not run.reset_learner
        )


ALGORITHM = TD3
