"""TD3 as SEARL's inner algorithm for continuous actions (the paper's): the registry's ``"td3"``, and
:class:`ActorCritic`, what the continuous-action algorithms built on it share (SAC, DDPG).

The agent and its update are :mod:`~autorl_gym.algorithms.td3.agent`; its trainer backends
:mod:`~autorl_gym.algorithms.td3.backends` (the reference, the stacked and the fused one).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from autorl_gym.algorithms.base import Algorithm, TaskSpec
from autorl_gym.algorithms.td3 import backends
from autorl_gym.algorithms.td3.agent import TD3Agent, critic_names
from autorl_gym.algorithms.td3.backends import BACKENDS, make_trainer, resolve_trainer
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.config import RunConfig
from autorl_gym.devices import check_device
from autorl_gym.replay import ReplayMemory
from autorl_gym.search_space import RANDOM_SEARCH_SPACE
from autorl_gym.trainers import Trainer


class ActorCritic(Algorithm):
    """What the continuous-action algorithms share (TD3, SAC, DDPG): an actor and ``n_critics`` critics reading the
    action in the task's units, a ``Box`` action space, one kind of replay; the actor gives ``actor_outputs`` values
    per action dimension (TD3 1: the action; SAC 2: a mean and a log-std)."""

    space_description = "a continuous gymnasium.spaces.Box"
    random_search_space = RANDOM_SEARCH_SPACE
    actor_outputs: ClassVar[int] = 1
    n_critics: ClassVar[int] = 2
    """Its agents' critics (TD3's and SAC's twins; DDPG's one)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.agent_networks = (frozenset({"actor", *critic_names(cls.n_critics)}),)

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

    def new_replay(self) -> ReplayMemory:
        return ReplayMemory(self.cfg.run.replay_capacity, (self.spec.obs_dim,), (self.action_low.size,))

    def networks(self) -> dict[str, tuple[int | None, int]]:
        obs, act = self.spec.obs_dim, self.action_low.size
        critic = (obs + act, 1)
        return {"actor": (obs, self.actor_outputs * act), **{name: critic for name in critic_names(self.n_critics)}}

    def new_agent(self, start: dict[str, Any], generator: torch.Generator) -> Any:
        """A start member: ``start``'s architecture and learning rates, the population's settings, and the
        algorithm's own (:meth:`agent_settings`)."""
        p = self.cfg.population
        return self.agent_class(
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
            n_critics=self.n_critics,
            **self.agent_settings(start),
        )

    def agent_settings(self, start: dict[str, Any]) -> dict[str, Any]:
        """Keyword arguments of :attr:`agent_class` beyond those every actor-critic agent takes."""
        return {}


class TD3(ActorCritic):
    """TD3 (Fujimoto et al., 2018) members: an actor and twin critics each."""

    agent_class = TD3Agent
    settings = TD3Config
    backends = BACKENDS
    lockstep = True
    measures_saturation = True

    @classmethod
    def auto_trainer(cls, device: str | torch.device, population_size: int, pixels: bool) -> str:
        """The fastest of its :attr:`backends`: ``"fused"`` on a CPU where the kernels build, else ``"stacked"``
        (an algorithm built on TD3 that offers only the reference: ``"sequential"``)."""
        if "fused" in cls.backends and check_device(device).type == "cpu" and backends.fused_available():
            return "fused"
        return "stacked" if "stacked" in cls.backends else "sequential"

    @classmethod
    def check_backend(cls, name: str, device: str | torch.device) -> str:
        """``"fused"`` needs a CPU and its kernels (one clear error otherwise)."""
        return resolve_trainer(name, device) if name == "fused" else name

    @classmethod
    def default_exploration(cls) -> float:
        return RunConfig().exploration_noise

    # ----------------------------------------------------------------- a run
    @property
    def exploration(self) -> float:
        return self.cfg.run.exploration_noise

    @property
    def update_settings(self) -> TD3Config:
        """The settings its update reads (TD3's section; DDPG's, as TD3's without its two changes)."""
        return self.cfg.td3

    def agent_settings(self, start: dict[str, Any]) -> dict[str, Any]:
        return {"critic_output_scale": self.cfg.population.critic_output_scale}

    def make_trainer(self) -> Trainer:
        run = self.cfg.run
        return make_trainer(
            run.trainer, self.update_settings, run.device, run.cuda_graphs, run.tf32, keep_learner=not run.reset_learner
        )
