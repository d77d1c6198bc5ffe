"""SEARLParallelEnv: the SEARL meta-environment as a PettingZoo ParallelEnv, one agent per slot."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from autorl_gym.config import SEARLConfig
from autorl_gym.env import FITNESS_CLIP, SEARLEnv

GLOBAL_KEYS: tuple[str, ...] = ("generation", "budget_spent", "replay_fill")


class SEARLParallelEnv(ParallelEnv):
    """SEARL as a PettingZoo ``ParallelEnv``: every population slot is an agent choosing its own operator.

    ## Description

    A view of :class:`~autorl_gym.env.SEARLEnv` (one is built inside, from the
    same arguments): one ``parallel_env.step(actions)`` is one SEARL
    generation, with ``actions[f"slot_{i}"]`` the operator of slot ``i``.
    With the same seed and the same actions the trajectory is the same as
    the Gymnasium env's.

    ## Agents

    ``possible_agents = ["slot_0", ..., f"slot_{N-1}"]``; slot 0 holds the
    elite after every selection. All agents live for the whole meta-episode
    and terminate together; ``agents`` is then empty until ``reset()``.

    ## Action Space

    ``Discrete(5)`` per agent: 0 noop, 1 gaussian, 2 activation,
    3 architecture, 4 hyperparameter (see ``SEARLEnv``).

    ## Observation Space

    A ``Dict`` per agent: its own row of every per-slot field of the
    ``SEARLEnv`` observation (``fitness`` (H,), ``fitness_rank``,
    the learning rates (TD3 ``actor_lr``, ``critic_lr``; DQN ``lr``), ``num_layers``, ``layer_sizes`` (L,),
    ``activation`` (3,), ``age``, ``last_operator``; scalars as shape
    ``(1,)``), the global fields (``generation``, ``budget_spent``,
    ``replay_fill``), ``slot`` (its index) and ``population_fitness`` (2,):
    mean and max over the population of the current symlog fitness.
    ``observation_space(agent)`` returns the same object every call.

    ## Rewards

    Per agent: ``fitness - parent_fitness`` of the offspring its action
    produced (the record of its slot; 0 if either is non-finite). With
    ``shared_reward=True`` every agent gets the ``SEARLEnv`` reward (by
    default the improvement of the best fitness).

    ## Info

    Per agent: ``record`` (the ``SEARLEnv`` record of its slot: the offspring
    just evaluated; after ``reset`` the start record, operator ``"init"``),
    ``selected_from`` (the slot whose member was copied into this slot),
    and ``interactions``, ``best_fitness``, ``generation``. The full
    ``SEARLEnv`` info of the last reset/step is ``last_info``.

    ## Arguments

    ``SEARLParallelEnv(config=None, shared_reward=False, **kwargs)``: ``config``
    and ``kwargs`` as for ``SEARLEnv`` (``task``, ``population_size``,
    ``budget``...). ``reset(seed=..., options={"task": id})`` as ``SEARLEnv``;
    other option keys are ignored with a warning.
    """

    metadata = {"name": "searl_parallel_v0", "render_modes": []}

    def __init__(self, config: SEARLConfig | dict | None = None, shared_reward: bool = False, **kwargs: Any) -> None:
        """Build the ``SEARLEnv`` inside and the spaces of every slot.

        :param config: as for ``SEARLEnv``: a :class:`~autorl_gym.config.SEARLConfig`, a nested dict or ``None``.
        :param shared_reward: give every agent the ``SEARLEnv`` reward instead of its own offspring's gain.
        :param kwargs: flat config fields, as for ``SEARLEnv``.
        """
        super().__init__()
        self.env = SEARLEnv(config, **kwargs)
        self.shared_reward = bool(shared_reward)
        self.render_mode = None
        inner = self.env.observation_space
        self.n_slots = self.env.config.population.population_size
        pairs = self.env.config.run.argument_actions
        self.slot_keys = tuple(k for k, s in inner.spaces.items() if k not in GLOBAL_KEYS)
        self.possible_agents = [f"slot_{i}" for i in range(self.n_slots)]
        self.agents: list[str] = []
        one = (
            spaces.MultiDiscrete([self.env.n_ops, self.env.argument_bins]) if pairs else spaces.Discrete(self.env.n_ops)
        )
        self._action_spaces = {agent: one for agent in self.possible_agents}
        self._observation_spaces = {agent: self._agent_space() for agent in self.possible_agents}
        self.state_space = spaces.flatten_space(inner)
        self.last_info: dict[str, Any] = {}
        self._observation: dict[str, np.ndarray] | None = None

    def _agent_space(self) -> spaces.Dict:
        inner = self.env.observation_space.spaces
        parts: dict[str, spaces.Box] = {}
        for key in self.slot_keys:
            box = inner[key]
            low = box.low.min(axis=0).reshape(-1)  # rows share bounds; min/max keeps it safe if not
            high = box.high.max(axis=0).reshape(-1)
            parts[key] = spaces.Box(low=low, high=high, dtype=np.float32)
        for key in GLOBAL_KEYS:
            parts[key] = inner[key]
        parts["slot"] = spaces.Box(low=np.float32(0), high=np.float32(self.n_slots - 1), shape=(1,), dtype=np.float32)
        parts["population_fitness"] = spaces.Box(
            low=np.float32(-FITNESS_CLIP), high=np.float32(FITNESS_CLIP), shape=(2,), dtype=np.float32
        )
        return spaces.Dict(parts)

    # ------------------------------------------------------------------ API
    def observation_space(self, agent: str) -> spaces.Dict:
        """The observation space of one agent (the same object every call).

        :param agent: a name of ``possible_agents`` (``"slot_0"``...).
        :raises KeyError: an unknown agent.
        """
        return self._observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Discrete | spaces.MultiDiscrete:
        """The action space of one agent: ``Discrete(5)``, the operator codes (with ``argument_actions``:
        ``MultiDiscrete([5, A])``, an operator code and its argument bin).

        :param agent: a name of ``possible_agents`` (``"slot_0"``...).
        :raises KeyError: an unknown agent.
        """
        return self._action_spaces[self._check_agent(agent)]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new meta-episode, as ``SEARLEnv.reset``; every agent is live again.

        :param seed: as for ``SEARLEnv.reset``.
        :param options: ``{"task": id}`` as for ``SEARLEnv.reset``; other keys are ignored with a warning.
        :return: the observations and the infos, by agent.
        """
        options = dict(options or {})
        unknown = sorted(set(options) - {"task"})
        if unknown:
            warnings.warn(f"SEARLParallelEnv.reset ignores options {unknown}: the only option is 'task'", stacklevel=2)
        inner_options = {"task": options["task"]} if "task" in options else None
        obs, info = self.env.reset(seed=seed, options=inner_options)
        self.agents = list(self.possible_agents)
        self._observation, self.last_info = obs, info
        return self._agent_observations(obs), self._agent_infos(info)

    def step(self, actions: dict[str, Any]):
        """Run one SEARL generation with each agent's operator for its slot.

        :param actions: one operator code for every live agent, by agent name (with ``argument_actions``: a code
            and an argument bin each).
        :return: observations, rewards, terminations, truncations and infos, by agent.
        :raises RuntimeError: no live agents (before :meth:`reset`, or after the meta-episode ended).
        :raises ValueError: a live agent without an action, an unknown agent, or an action that is not one code.
        """
        if not self.agents:
            raise RuntimeError("no live agents: call reset() (the meta-episode is over or was never started)")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise ValueError(f"actions must name every live agent exactly: missing {missing}, unknown {extra}")
        codes = []
        size = 2 if self.env.config.run.argument_actions else 1
        for agent in self.possible_agents:
            value = np.asarray(actions[agent])
            if value.size != size:
                what = "an operator code and an argument bin" if size == 2 else "one operator code"
                raise ValueError(f"action of {agent} must be {what}, got {actions[agent]!r}")
            codes.extend(value.reshape(-1).tolist())
        obs, reward, terminated, truncated, info = self.env.step(np.array(codes))
        self._observation, self.last_info = obs, info
        if self.shared_reward:
            rewards = {agent: float(reward) for agent in self.agents}
        else:
            rewards = {agent: self._slot_reward(info["records"][i]) for i, agent in enumerate(self.agents)}
        terminations = {agent: bool(terminated) for agent in self.agents}
        truncations = {agent: bool(truncated) for agent in self.agents}
        observations, infos = self._agent_observations(obs), self._agent_infos(info)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The whole-population ``SEARLEnv`` observation, flattened (``state_space``)."""
        if self._observation is None:
            raise RuntimeError("call reset() before state()")
        return spaces.flatten(self.env.observation_space, self._observation)

    def close(self) -> None:
        """Close the ``SEARLEnv`` inside (its tasks and workers)."""
        self.env.close()

    # -------------------------------------------------------------- helpers
    def _check_agent(self, agent: str) -> str:
        if agent not in self._action_spaces:
            raise KeyError(
                f"unknown agent {agent!r}: agents are {self.possible_agents[0]!r}..{self.possible_agents[-1]!r}"
            )
        return agent

    @staticmethod
    def _slot_reward(record: dict[str, Any]) -> float:
        fitness, parent = record.get("fitness"), record.get("parent_fitness")
        if fitness is None or parent is None:
            return 0.0
        gain = float(fitness) - float(parent)
        return gain if math.isfinite(gain) else 0.0

    def _agent_observations(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        current = obs["fitness"][:, 0]
        summary = np.array([current.mean(), current.max()], dtype=np.float32)
        out = {}
        for i, agent in enumerate(self.agents):
            row = {key: np.asarray(obs[key][i], dtype=np.float32).reshape(-1) for key in self.slot_keys}
            row.update({key: obs[key].copy() for key in GLOBAL_KEYS})
            row["slot"] = np.array([i], dtype=np.float32)
            row["population_fitness"] = summary.copy()
            out[agent] = row
        return out

    def _agent_infos(self, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        common = {k: info[k] for k in ("interactions", "best_fitness", "generation")}
        selected = info.get("selected", list(range(self.n_slots)))
        return {
            agent: {"record": info["records"][i], "selected_from": int(selected[i]), **common}
            for i, agent in enumerate(self.agents)
        }
