"""The trained agent in your own code: :func:`load_agent` and :meth:`TrainedAgent.predict`, as Stable-Baselines3
models are used::

    import autorl_gym

    agent = autorl_gym.load_agent("runs/pendulum")        # a run directory, or its best_agent.pt
    action, _ = agent.predict(observation, deterministic=True)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch


class TrainedAgent:
    """A run's best validated agent (``best_agent.pt``), ready to act.

    :param agent: the TD3 or DQN agent.
    :param info: what the file says of it: ``task``, ``generation``, ``interactions``, ``test_return``,
        ``hyperparameters``...
    :param seed: seeds the exploration noise of ``predict`` (its default, ``deterministic=False``).
    """

    def __init__(self, agent: Any, info: dict[str, Any], seed: int | None = None) -> None:
        from autorl_gym.algorithms import get_algorithm

        self.agent = agent
        self.info = info
        self.task: str = info["task"]
        """The Gymnasium id of the task it was trained on."""
        self.algorithm = get_algorithm(agent.KIND)
        self.rng = np.random.default_rng(seed)

    @property
    def pixels(self) -> bool:
        """Whether it reads frame stacks ``(C, H, W)`` (else flat vectors)."""
        return getattr(self.agent, "torso", None) is not None

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, None]:
        """The action for one observation, or the actions for a batch of them (a leading batch axis).

        Stable-Baselines3's signature and defaults: ``deterministic=False`` (the default) adds the exploration the
        agent was trained with (TD3: Gaussian noise, SAC: a sample of its policy, DQN: epsilon-greedy), drawn from
        this object's generator; pass ``deterministic=True`` for the noise-free action (what ``autorl-gym
        evaluate`` tests). ``state`` and ``episode_start`` exist for that signature: these agents have no recurrent
        state, and the second value returned is ``None``.

        :param observation: one observation, or a batch of them.
        :param state: unused (no recurrent state).
        :param episode_start: unused (no recurrent state).
        :param deterministic: the noise-free action instead of an exploring one.
        """
        obs = np.asarray(observation)
        single_ndim = 3 if self.pixels else 1
        if obs.ndim == single_ndim:
            batch, single = obs[None], True
        elif obs.ndim == single_ndim + 1:
            batch, single = obs, False
        else:
            kind = "frame stacks (C, H, W)" if self.pixels else "vectors"
            raise ValueError(f"observation of shape {list(obs.shape)}: this agent reads {kind}, one or a batch of them")
        if not self.pixels:
            batch = batch.astype(np.float32, copy=False)
        noise = None if deterministic else self.algorithm.default_exploration()
        with torch.no_grad():
            actions = self.agent.act(batch, noise, self.rng)
        return (actions[0] if single else actions), None

    def __repr__(self) -> str:
        ret = self.info.get("test_return")
        test = f"{ret:.1f}" if isinstance(ret, (int, float)) else ret
        generation = self.info.get("generation")
        return f"TrainedAgent({self.agent.KIND} on {self.task!r}, generation {generation}, test {test})"


def load_agent(path: str | os.PathLike, device: str = "cpu", seed: int | None = None) -> TrainedAgent:
    """Load the best validated agent of a run: ``path`` is its run directory (its ``best_agent.pt``) or an
    agent file itself. The file is checked before anything is built, and its weights must be finite (an agent of
    NaN weights cannot act); a bad one is one ``CheckpointError``.

    :param path: a run directory of ``autorl-gym run`` (or of ``examples/run_searl.py``), or a ``best_agent.pt``.
    :param device: the torch device the agent acts on.
    :param seed: seeds the exploration of ``predict`` (its default, ``deterministic=False``).
    """
    from autorl_gym.app.run_directory import BEST_AGENT, load_best_agent
    from autorl_gym.checkpoint import CheckpointError

    path = Path(path)
    if path.is_dir():
        if not (path / BEST_AGENT).is_file():
            raise CheckpointError(f"{str(path)!r} holds no {BEST_AGENT}: no elite of this run was validated yet")
        path = path / BEST_AGENT
    agent, info = load_best_agent(path)
    return TrainedAgent(agent.to(device), info, seed=seed)


__all__ = ["TrainedAgent", "load_agent"]
