"""The trained agent in your own code: :func:`load_agent` and :meth:`TrainedAgent.predict`, as Stable-Baselines3
models are used::

    import autorl_gym

    agent = autorl_gym.load_agent("runs/pendulum")        # a run directory, or its best_agent.pt
    action, _ = agent.predict(observation, deterministic=True)

The file that holds a run's best validated agent, ``best_agent.pt``, is written and read here too
(:func:`save_best_agent`, :func:`load_best_agent`): the core reads it without the application layer.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from autorl_gym.algorithms import agent_from_state
from autorl_gym.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from autorl_gym.coercion import bounded, int_in, shown
from autorl_gym.population import check_agent_file, check_saved_weights

if TYPE_CHECKING:
    from autorl_gym.env import SEARLEnv

BEST_AGENT = "best_agent.pt"
"""The file of a run directory that holds its best validated agent."""

BEST_AGENT_FORMAT = "autorl-gym best agent"


def save_best_agent(path: Path, env: SEARLEnv, member, generation: int, interactions: int, returns) -> None:
    """The validated agent as its own file (atomic, plain data): its weights and shape, and how it was validated.

    :param path: the file to write (``best_agent.pt``).
    :param env: the run (its task is recorded).
    :param member: the validated member.
    :param generation: the generation it was validated in.
    :param interactions: the interactions spent by then.
    :param returns: its noise-free validation returns.
    """
    save_checkpoint(
        path,
        {
            "kind": BEST_AGENT_FORMAT,
            "task": env.task,
            "generation": generation,
            "interactions": interactions,
            "member_id": member.id,
            "test_return": float(np.mean(returns)),
            "test_std": float(np.std(returns)),
            "test_episodes": len(returns),
            "hyperparameters": member.hyperparameters(),
            "agent": {**member.agent.state(), "learner": None},  # to act, not to train on: no targets or Adam
        },
    )


BEST_AGENT_FIELDS = ("task", "generation", "interactions", "member_id", "test_return", "agent")


def load_best_agent(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """The agent of a ``best_agent.pt`` and its metadata (task, generation, test return...).

    Checked as a checkpoint is, before anything is built (:func:`~autorl_gym.population.check_agent_file`: kind,
    networks, sizes against the code's limits and against its own weights' shapes, memory), and its weights must be
    finite (the validated elite's were); any fault is one ``CheckpointError`` naming the file.

    :param path: a ``best_agent.pt``.
    :return: the agent and the file's metadata (everything but the agent).
    :raises CheckpointError: not a best-agent file, or a malformed one.
    """
    data = load_checkpoint(path)
    if data.get("kind") != BEST_AGENT_FORMAT:
        raise CheckpointError(f"{str(path)!r} is not an autorl-gym best-agent file")
    try:
        missing = [k for k in BEST_AGENT_FIELDS if k not in data]
        if missing:
            raise KeyError(f"missing {missing}")
        if not isinstance(data["task"], str):
            raise TypeError(f"task {shown(data['task'])} is not a Gymnasium id")
        for key in ("generation", "interactions", "member_id"):  # printed by show and evaluate: a count, not text
            int_in(data[key], 0, 2**63 - 1, key)
        if isinstance(data["test_return"], bool) or not isinstance(data["test_return"], (int, float)):
            raise TypeError(f"test_return {shown(data['test_return'])} is not a number")
        check_agent_file(data["agent"])
        check_saved_weights(data["agent"])
        weights = data["agent"]["weights"]
        bad = [f"{n}.{k}" for n in weights for k, w in weights[n].items() if not _finite(w)]
        if bad:
            raise ValueError(f"weight {shown(bad[0])} is not finite: an agent of such weights cannot act")
        agent = agent_from_state(data["agent"])
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(
            f"best-agent file {str(path)!r} is malformed: {bounded(' '.join(f'{type(exc).__name__}: {exc}'.split()))}"
        ) from None
    return agent, {k: v for k, v in data.items() if k != "agent"}


def _finite(tensor: Any) -> bool:
    """Whether a saved weight holds finite values only (not a tensor at all: left to the agent's checks)."""
    return not isinstance(tensor, torch.Tensor) or not tensor.is_floating_point() or bool(torch.isfinite(tensor).all())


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
    path = Path(path)
    if path.is_dir():
        if not (path / BEST_AGENT).is_file():
            raise CheckpointError(f"{str(path)!r} holds no {BEST_AGENT}: no elite of this run was validated yet")
        path = path / BEST_AGENT
    agent, info = load_best_agent(path)
    return TrainedAgent(agent.to(device), info, seed=seed)


__all__ = ["BEST_AGENT", "TrainedAgent", "load_agent", "load_best_agent", "save_best_agent"]
