"""Rainbow-style DQN as SEARL's inner algorithm for discrete actions: the registry's ``"dqn"``.

The agent, n-step transitions, the C51 support and the update are :mod:`~autorl_gym.algorithms.dqn.agent`; its
trainer backends :mod:`~autorl_gym.algorithms.dqn.sequential` (the reference) and
:mod:`~autorl_gym.algorithms.dqn.stacked`.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from autorl_gym.algorithms.base import Algorithm, TaskSpec
from autorl_gym.algorithms.dqn.agent import (
    CLIPPED_SUPPORT,
    DQNAgent,
    c51_support,
    discounted_horizon,
    n_step_transitions,
)
from autorl_gym.algorithms.dqn.sequential import DQNTrainer
from autorl_gym.algorithms.dqn.settings import DQNConfig
from autorl_gym.algorithms.dqn.stacked import StackedDQNTrainer
from autorl_gym.coercion import int_in, shown
from autorl_gym.config import MAX_ATOMS, MAX_DIM
from autorl_gym.replay import FrameReplay, ReplayMemory
from autorl_gym.search_space import DQN_CNN_SPACE, DQN_RANDOM_SEARCH_SPACE
from autorl_gym.trainers import Trainer, with_precision

logger = logging.getLogger(__name__)

STACK_MIN_MEMBERS = 20
"""``trainer="auto"`` stacks DQN members (``"stacked"``) from this population size on, else trains them with the
reference: the measurement behind it is docs/speed.md, "DQN training" (``benchmarks/speed/dqn_speed.py``)."""


class DQN(Algorithm):
    """Rainbow-style DQN members (dueling, noisy, distributional C51, n-step; a CNN torso on frame stacks)."""

    agent_class = DQNAgent
    settings = DQNConfig
    space_description = "a gymnasium.spaces.Discrete"
    backends = ("sequential", "stacked")
    agent_networks = (frozenset({"value", "advantage"}), frozenset({"q"}))
    pixels = True
    random_search_space = DQN_RANDOM_SEARCH_SPACE  # the appendix-I space
    cnn_search_space = DQN_CNN_SPACE

    @classmethod
    def handles(cls, space: gym.Space) -> bool:
        return isinstance(space, gym.spaces.Discrete)

    @classmethod
    def auto_trainer(cls, device: str | torch.device, population_size: int, pixels: bool) -> str:
        """``"stacked"`` for vector observations and at least :data:`STACK_MIN_MEMBERS` members, else the
        reference (pixel members, with a convolutional torso, always train with it)."""
        return "stacked" if population_size >= STACK_MIN_MEMBERS and not pixels else "sequential"

    @classmethod
    def default_exploration(cls) -> float:
        return DQNConfig().epsilon

    @classmethod
    def check_saved_agent(cls, agent: dict[str, Any]) -> None:
        """The top-level sizes build the agent's placeholder: they must be its networks' own."""
        if "lr" not in agent:
            raise ValueError("the DQN agent has no 'lr' (its one learning rate, once saved as 'actor_lr')")
        arch = agent["arch"]
        actions = int_in(agent.get("n_actions"), 1, MAX_DIM, "n_actions")
        width = int_in(agent.get("atoms"), 2, MAX_ATOMS, "atoms") if agent.get("distributional") else 1
        head = arch.get("advantage", arch.get("q"))
        if head["out_dim"] != actions * width or ("value" in arch and arch["value"]["out_dim"] != width):
            raise ValueError(f"n_actions={actions} and atoms={agent.get('atoms')} do not match the networks' outputs")
        if agent.get("hidden_sizes") != head["hidden_sizes"]:
            raise ValueError(f"hidden_sizes {shown(agent.get('hidden_sizes'))} are not the networks' own")
        if agent.get("pixels") is None and any(net["in_dim"] != agent.get("obs_dim") for net in arch.values()):
            raise ValueError(f"obs_dim {shown(agent.get('obs_dim'))} is not the networks' input")

    @classmethod
    def check_fits(cls, agent: DQNAgent, spec: TaskSpec) -> None:
        space = spec.action_space
        if not isinstance(space, gym.spaces.Discrete) or int(space.n) != agent.n_actions:
            raise ValueError(f"a DQN agent of {agent.n_actions} actions cannot act in {spec.task!r} ({space})")
        torso = agent.torso
        sees = (torso.in_channels, *torso.input_hw) if torso is not None else (agent.obs_dim,)
        obs_shape = tuple(spec.observation_space.shape)
        if sees != (obs_shape if torso is not None else (spec.obs_dim,)):
            raise ValueError(
                f"the agent reads observations of shape {list(sees)}, {spec.task!r} gives {list(obs_shape)}"
            )

    # ----------------------------------------------------------------- a run
    def __init__(self, cfg, spec: TaskSpec) -> None:
        super().__init__(cfg, spec)
        d = cfg.dqn
        self.n_actions = int(spec.action_space.n)
        self.reward_clip: float = float(d.reward_clip) if d.reward_clip is not None else (1.0 if spec.atari else 0.0)
        """Rewards are clipped to ``[-reward_clip, reward_clip]`` in the replay (0: not; ``reward_clip``)."""
        self.support_from_rewards: bool = d.distributional and d.v_min is None and self.reward_clip == 0
        """Whether C51's support is chosen from the start evaluation's rewards (:func:`c51_support`)."""
        if d.v_min is not None:
            self.c51_range: tuple[float, float] = (float(d.v_min), float(d.v_max))
        else:  # clipped rewards: Rainbow's [-10, 10] for a clip of 1; the start placeholder otherwise
            scale = self.reward_clip if self.reward_clip > 0 else 1.0
            self.c51_range = (CLIPPED_SUPPORT[0] * scale, CLIPPED_SUPPORT[1] * scale)
        """The C51 support ``(v_min, v_max)`` of this run's agents (see ``DQNConfig.v_min``)."""
        self._support_warned = False

    @property
    def mutation_cfg(self):
        """DQN members grow by ``dqn_new_node_choices`` nodes."""
        return dataclasses.replace(self.cfg.mutation, new_node_choices=self.cfg.dqn.dqn_new_node_choices)

    @property
    def exploration(self) -> float:
        return self.cfg.dqn.epsilon

    def new_agent(self, start: dict[str, Any], generator: torch.Generator) -> DQNAgent:
        p, d = self.cfg.population, self.cfg.dqn
        return DQNAgent(
            self.spec.obs_dim,
            self.n_actions,
            start["hidden_sizes"],
            activation=start["activation"],
            layer_norm=p.layer_norm,
            lr=start["actor_lr"],  # the config's actor_lr: the Q-networks' start rate
            max_layers=p.max_layers,
            max_units=p.max_units,
            generator=generator,
            device=self.cfg.run.device,
            dueling=d.dueling,
            noisy=d.noisy,
            noisy_std=d.noisy_std,
            distributional=d.distributional,
            atoms=d.atoms,
            v_min=self.c51_range[0],
            v_max=self.c51_range[1],
            pixels=self._torso_settings() if self.spec.pixels else None,
        )

    def _torso_settings(self) -> dict[str, Any]:
        """The start torso of a pixel member (the config's channels, kernels, strides and caps)."""
        p = self.cfg.population
        channels, height, width = self.spec.obs_shape
        return {
            "in_channels": channels,
            "input_hw": [height, width],
            "channels": list(p.cnn_channels),
            "kernels": list(p.cnn_kernels),
            "strides": list(p.cnn_strides),
            "max_conv_layers": p.max_conv_layers,
            "max_channels": p.max_channels,
        }

    def new_replay(self) -> ReplayMemory:
        capacity = self.cfg.run.replay_capacity
        if self.spec.pixels:  # uint8 frames, each stored once
            return FrameReplay(capacity, self.spec.obs_shape, (), discrete=True)
        return ReplayMemory(capacity, self.spec.obs_shape, (), discrete=True)  # integer actions, n-step

    def make_trainer(self) -> Trainer:
        run = self.cfg.run
        if run.trainer == "stacked":
            trainer = StackedDQNTrainer(self.cfg.dqn)
        else:
            trainer = DQNTrainer(self.cfg.dqn, keep_learner=not run.reset_learner)
        return with_precision(trainer, run.device, run.tf32)

    def torso_features(self) -> int:
        from autorl_gym.cnn import torso_features

        p = self.cfg.population
        return torso_features(self.spec.obs_shape[1:], p.cnn_channels, p.cnn_kernels, p.cnn_strides)

    @property
    def noisy_layers(self) -> bool:
        return self.cfg.dqn.noisy

    def networks(self) -> dict[str, tuple[int | None, int]]:
        d = self.cfg.dqn
        atoms = d.atoms if d.distributional else 1
        inputs = None if self.spec.pixels else self.spec.obs_dim
        if d.dueling:
            return {"value": (inputs, atoms), "advantage": (inputs, self.n_actions * atoms)}
        return {"q": (inputs, self.n_actions * atoms)}

    def store(self, replay: ReplayMemory, result) -> None:
        """The rollout as ``n_step`` transitions (each within its episode, :func:`n_step_transitions`), each reward
        first clipped to ``[-reward_clip, reward_clip]`` where that is > 0 (the rollout's returns, the fitness, are
        not)."""
        t = result.transitions
        if self.reward_clip > 0:
            t = {**t, "rewards": np.clip(t["rewards"], -self.reward_clip, self.reward_clip)}
        d = self.cfg.dqn
        n = n_step_transitions(t, d.n_step, d.dqn_gamma)
        replay.add(n["obs"], n["actions"], n["rewards"], n["next_obs"], n["terminated"], n["discounts"])

    def after_start_evaluation(self, population, reward_range: tuple[float, float]) -> None:
        """Put every member's C51 atoms on the support the start evaluation's rewards call for
        (:func:`c51_support`; ``DQNConfig.v_min``), before anything has trained."""
        if not self.support_from_rewards:
            return
        self.c51_range, how = c51_support(*reward_range, self.cfg.dqn.dqn_gamma, self.spec.horizon)
        logger.info("%s on %s", how, self.spec.task)
        for member in population:
            member.agent.set_support(*self.c51_range)

    def after_evaluation(self, reward_range: tuple[float, float], generation: int) -> None:
        """Warn once where an evaluation's rewards reach past what the chosen C51 support can hold: its targets are
        then clamped at the support's ends (set ``v_min``/``v_max`` to a wider one)."""
        if not self.support_from_rewards or self._support_warned:
            return
        weight = discounted_horizon(self.cfg.dqn.dqn_gamma, self.spec.horizon)
        low, high = reward_range
        if weight is None or not (low < self.c51_range[0] / weight - 1e-6 or high > self.c51_range[1] / weight + 1e-6):
            return
        self._support_warned = True
        logger.warning(
            "rewards in [%g, %g] in generation %d reach past the C51 support [%.4g, %.4g] chosen from the start "
            "evaluation's rewards; returns beyond it are clamped to its ends (set v_min and v_max)",
            low,
            high,
            generation,
            *self.c51_range,
        )

    def restored(self, population) -> None:
        if population:
            first = population[0].agent
            self.c51_range = (first.v_min, first.v_max)
