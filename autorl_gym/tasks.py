"""Making a task (one clear error for a bad id or space) and what a run knows of it (:class:`TaskSpec`)."""

from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from autorl_gym.coercion import bounded, shown

ATARI_FRAME_SKIP, ATARI_SCREEN, ATARI_STACK = 4, 84, 4


def is_pixels(space: gym.Space) -> bool:
    """Whether observations are stacks of frames ``(C, H, W)`` uint8 (for a CNN torso), not a vector.

    :param space: a task's observation space.
    """
    return isinstance(space, gym.spaces.Box) and len(space.shape) == 3 and space.dtype == np.uint8


def is_atari(task: str) -> bool:
    """Whether ``task`` is an Atari id (``ALE/...``), made with the standard preprocessing.

    :param task: a Gymnasium id.
    """
    return task.startswith("ALE/")


@dataclass(frozen=True)
class TaskSpec:
    """What a run needs to know of its task, read once from one copy of it (:meth:`from_env`)."""

    task: str
    """The Gymnasium id."""
    observation_space: gym.Space
    action_space: gym.Space
    pixels: bool
    """Frame stacks ``(C, H, W)`` uint8 (a convolutional torso), else vectors."""
    obs_shape: tuple[int, ...]
    """``(C, H, W)`` for frames, ``(obs_dim,)`` for vectors (flattened)."""
    horizon: int | None
    """The task's time limit (``None``: none), which bounds its discounted returns."""

    @classmethod
    def from_env(cls, task: str, env: gym.Env) -> TaskSpec:
        """What a run needs to know of ``env``, a copy of ``task``.

        :param task: the Gymnasium id ``env`` was made from.
        :param env: a made copy of the task (left open).
        """
        obs_space = env.observation_space
        pixels = is_pixels(obs_space)
        obs_dim = int(np.prod(obs_space.shape))
        spec = env.spec
        return cls(
            task=task,
            observation_space=obs_space,
            action_space=env.action_space,
            pixels=pixels,
            obs_shape=tuple(obs_space.shape) if pixels else (obs_dim,),
            horizon=spec.max_episode_steps if spec is not None else None,
        )

    @classmethod
    def probe(cls, task: str) -> TaskSpec:
        """Make one copy of ``task`` (one clear error for a bad id or space), read it, close it.

        :param task: a Gymnasium id (an Atari one with the ``atari`` extra).
        :raises ValueError: an unknown or unavailable id, or a space no algorithm handles (:func:`make_task`).
        """
        env = make_task(task)
        try:
            return cls.from_env(task, env)
        finally:
            env.close()

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.observation_space.shape))

    @property
    def atari(self) -> bool:
        return is_atari(self.task)

    @property
    def action_dim(self) -> int:
        """Values per action: a ``Box``'s size, 1 for a ``Discrete`` index."""
        return int(np.prod(self.action_space.shape)) if isinstance(self.action_space, gym.spaces.Box) else 1


def make_task(task: str, render_mode: str | None = None) -> gym.Env:
    """``gymnasium.make(task)`` with one clear error for unknown ids or spaces neither TD3 nor DQN handles.

    An Atari id (``ALE/Pong-v5``; the ``atari`` extra: ale-py ships the ROMs) gets Gymnasium's standard
    preprocessing: the base game without its own frame skip, ``AtariPreprocessing`` (frame skip 4 with max
    pooling, up to 30 no-op starts, grayscale, 84x84) and ``FrameStackObservation`` of 4: observations are
    ``(4, 84, 84)`` uint8 stacks.

    :param task: a Gymnasium id.
    :param render_mode: Gymnasium's (``"rgb_array"`` to record a video); ``None``: the task does not render.
    :raises ValueError: an unknown or unavailable id (a missing extra named), or a space no algorithm handles.
    """
    try:
        if is_atari(task):
            env = _make_atari(task, render_mode)
        else:
            with _quiet_dependency_warnings():
                env = gym.make(task, **({"render_mode": render_mode} if render_mode else {}))
    except gym.error.Error as exc:  # NameNotFound, VersionNotFound, DependencyNotInstalled...
        raise ValueError(f"unknown or unavailable task {shown(task)}: {bounded(str(exc))}") from exc
    check_task_spaces(task, env)
    return env


DEPENDENCY_NOISE: tuple[str, ...] = ("compiler attribute 'settotalmass' is deprecated",)
"""Warnings a dependency prints for every copy of a task, about its own files, that a user can do nothing about
(MuJoCo's for the ``settotalmass`` of Gymnasium's HalfCheetah, Hopper... models): not shown."""


@contextlib.contextmanager
def _quiet_dependency_warnings():
    """While a task is made: MuJoCo's warnings of :data:`DEPENDENCY_NOISE` are dropped, any other goes on to
    the handler there was (MuJoCo's own, which prints it, where there was none)."""
    try:
        import mujoco
    except ImportError:  # pragma: no cover - mujoco is a dependency of gymnasium[mujoco]
        yield
        return
    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if any(noise in message for noise in DEPENDENCY_NOISE):
            return
        if previous is not None:
            previous(message)
        else:
            print(f"WARNING: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _make_atari(task: str, render_mode: str | None = None) -> gym.Env:
    try:
        import ale_py
    except ImportError as exc:
        raise ValueError(f"task {task!r} needs ale-py: pip install 'autorl-gym[atari]'") from exc
    gym.register_envs(ale_py)
    from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation

    env = gym.make(task, frameskip=1, render_mode=render_mode)  # the wrapper skips frames (with max pooling)
    env = AtariPreprocessing(env, frame_skip=ATARI_FRAME_SKIP, screen_size=ATARI_SCREEN, grayscale_obs=True)
    return FrameStackObservation(env, ATARI_STACK)


def check_task_spaces(task: str, env: gym.Env) -> None:
    """TD3 needs a bounded ``Box`` action space, DQN a ``Discrete`` one; both a ``Box`` observation space.

    :param task: the id ``env`` was made from (named in the error).
    :param env: a made copy of the task; closed where its spaces are refused.
    :raises ValueError: an action space neither ``Box`` nor ``Discrete``, an unbounded ``Box``, an observation
        space that is not a ``Box``, or an empty space.
    """
    act, obs = env.action_space, env.observation_space
    if isinstance(act, gym.spaces.Discrete):
        pass
    elif not isinstance(act, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"task {task!r} has action space {act}: TD3 needs a continuous gymnasium.spaces.Box, DQN a "
            "gymnasium.spaces.Discrete action space"
        )
    elif not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        env.close()
        raise ValueError(f"task {task!r} has an unbounded action space {act}; TD3 needs finite bounds")
    if not isinstance(obs, gym.spaces.Box):
        env.close()
        raise ValueError(f"task {task!r} has observation space {obs}, but the MLP agents need a gymnasium.spaces.Box")
    for what, space in (("action", act), ("observation", obs)):
        if isinstance(space, gym.spaces.Box) and int(np.prod(space.shape)) == 0:
            env.close()
            raise ValueError(
                f"task {shown(task)} has an empty {what} space (shape {tuple(space.shape)}): an agent needs at least "
                f"one {what} value"
            )


__all__ = ["TaskSpec", "check_task_spaces", "is_atari", "is_pixels", "make_task"]
