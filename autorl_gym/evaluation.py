"""Evaluation rollouts: each member acts in its own copy of the task, filling the shared replay."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from autorl_gym.algorithms.base import Agent
from autorl_gym.coercion import shown
from autorl_gym.stacking import StackedMLP
from autorl_gym.tasks import TaskSpec, is_pixels, make_task


def refuse_imports(tasks, where: str, allow_imports: bool = False) -> None:
    """Refuse (one ``ValueError``) task ids read from a file (``where``) that would import a module when the task
    is made (Gymnasium imports ``module`` for ``module:Env``), unless ``allow_imports``: every file of a run
    directory is data, and only a caller who trusts it opts in (``--allow-imports``)."""
    tasks = list(tasks)
    if not all(isinstance(t, str) for t in tasks):  # damage, not an import
        raise TypeError(f"task ids {shown(tasks[:3])} in {where} must be strings")
    importing = [t for t in tasks if ":" in t]
    if importing and not allow_imports:
        raise ValueError(
            f"task id(s) {shown(importing[:3])} in {where} would import a module when the task is made; reading a "
            "run's files runs no code unless you opt in for a run you trust (--allow-imports; API: "
            "allow_imports=True)"
        )


def check_agent_fits(agent: Agent, env: gym.Env, task: str) -> None:
    """One ``ValueError`` where ``agent`` cannot act in ``env`` (a saved agent and the task it names): the kind of
    action space, the number of actions or action dimensions, the observation's size or frame shape."""
    from autorl_gym.algorithms import get_algorithm

    get_algorithm(agent.KIND).check_fits(agent, TaskSpec.from_env(task, env))


@dataclass
class Rollout:
    """What one member's evaluation produced."""

    returns: list[float]
    steps: int
    transitions: dict[str, np.ndarray] = field(repr=False)
    error: str | None = None
    """Set when the task raised: the exception, as ``"Type: message"``; the evaluation stopped there."""

    @property
    def fitness(self) -> float:
        """Mean return of the completed episodes (``-inf`` if the task raised or no episode ended)."""
        if self.error is not None or not self.returns:
            return float("-inf")
        return float(np.mean(self.returns))


def rollout(
    agent: Agent,
    env: gym.Env,
    rng: np.random.Generator,
    min_steps: int,
    noise: float | None,
    random_actions: bool = False,
    min_episodes: int = 1,
) -> Rollout:
    """Act until at least ``min_episodes`` episodes have ended and ``min_steps`` steps were taken.

    ``noise`` is the agent's exploration (TD3: Gaussian action noise; DQN: epsilon, with the noisy layers'
    noise on); ``None`` acts noise-free.

    The last episode is always completed. Every episode starts from
    ``env.reset(seed=...)`` with a seed from ``rng``. ``terminated`` is stored
    as the true end of the episode; a truncation (time limit) is not terminal.
    """
    episode = _Episode(env, rng, min_steps, min_episodes)
    while episode.active:
        if random_actions:
            action = episode.random_action()
        else:
            action = agent.act(episode.obs[None], noise, rng)[0]
        episode.step(action)
    return episode.result()


class _Episode:
    """One member's evaluation in progress: episodes, buffers and the stopping rule."""

    def __init__(self, env: gym.Env, rng: np.random.Generator, min_steps: int, min_episodes: int) -> None:
        self.env, self.rng = env, rng
        self.min_steps, self.min_episodes = min_steps, min_episodes
        space = env.action_space
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.n_actions = int(space.n) if self.discrete else 0
        self.low = np.zeros(0, np.float32) if self.discrete else space.low.astype(np.float32).reshape(-1)
        self.high = np.zeros(0, np.float32) if self.discrete else space.high.astype(np.float32).reshape(-1)
        keys = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")
        self.buffers: dict[str, list] = {k: [] for k in keys}
        self.pixels = is_pixels(env.observation_space)  # frames stay uint8 (C, H, W); vectors become float32
        self.returns: list[float] = []
        self.steps = 0
        self.active = True
        self.error: str | None = None
        # Stands in for the observation until a reset succeeds: a task that raises in its first reset
        # leaves the member inactive, and the lockstep evaluator still stacks its row.
        self.obs = self._as_obs(np.zeros(env.observation_space.shape, dtype=env.observation_space.dtype))
        self.episode_return = 0.0
        self._start_episode()

    def _start_episode(self) -> None:
        try:
            obs, _ = self.env.reset(seed=int(self.rng.integers(2**31)))
        except Exception as exc:  # noqa: BLE001 - a broken task must not end the run: record it, stop this member
            self._fail(exc)
            return
        self.obs = self._as_obs(obs)
        self.episode_return = 0.0

    def _as_obs(self, obs) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8) if self.pixels else np.asarray(obs, dtype=np.float32).reshape(-1)

    def random_action(self) -> np.ndarray:
        """A uniform action within the bounds (a uniform index for a discrete task), from this member's generator
        (the warm-up)."""
        if self.discrete:
            return np.int64(self.rng.integers(self.n_actions))
        return self.rng.uniform(self.low, self.high).astype(np.float32)

    def _fail(self, exc: Exception) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        self.active = False

    def step(self, action: np.ndarray) -> None:
        try:
            next_obs, reward, terminated, truncated, _ = self.env.step(action.reshape(self.env.action_space.shape))
        except Exception as exc:  # noqa: BLE001 - as in reset: any failure of the task costs this member only
            self.steps += 1  # the interaction was spent even though it failed
            self._fail(exc)
            return
        next_obs = self._as_obs(next_obs)
        values = (self.obs, action.reshape(-1), float(reward), next_obs, float(terminated), float(truncated))
        for key, value in zip(self.buffers, values):
            self.buffers[key].append(value)
        self.episode_return += float(reward)
        self.steps += 1
        self.obs = next_obs
        if terminated or truncated:
            self.returns.append(self.episode_return)
            if len(self.returns) >= self.min_episodes and self.steps >= self.min_steps:
                self.active = False
            else:
                self._start_episode()

    def result(self) -> Rollout:
        b = self.buffers
        obs_dim, act_dim = self.env.observation_space.shape, self.low.shape
        if self.discrete:
            actions = np.asarray(b["actions"], dtype=np.int64).reshape(-1)
        else:
            actions = np.asarray(b["actions"], dtype=np.float32).reshape(-1, *act_dim)
        shape = tuple(obs_dim) if self.pixels else (int(np.prod(obs_dim)),)
        dtype = np.uint8 if self.pixels else np.float32
        transitions = {
            "obs": np.asarray(b["obs"], dtype=dtype).reshape(-1, *shape),
            "actions": actions,
            "rewards": np.asarray(b["rewards"], dtype=np.float32),
            "next_obs": np.asarray(b["next_obs"], dtype=dtype).reshape(-1, *shape),
            "terminated": np.asarray(b["terminated"], dtype=np.float32),
            "truncated": np.asarray(b["truncated"], dtype=np.float32),
        }
        return Rollout(returns=self.returns, steps=self.steps, transitions=transitions, error=self.error)


NON_FINITE_FIELDS: tuple[tuple[str, str], ...] = (
    ("obs", "observations"), ("next_obs", "observations"), ("actions", "actions"), ("rewards", "rewards"),
)  # fmt: skip


def without_non_finite(result: Rollout) -> tuple[Rollout, str | None]:
    """``result`` without the episodes in which an observation, action or reward was NaN or infinite, and a line
    saying what was dropped (``None`` where nothing was).

    Such values never enter a replay: one NaN among a batch's targets makes every member that samples it diverge.
    The episodes that hold them are left out of the transitions and of the fitness (the mean return of the clean
    episodes; ``-inf`` where none is left); the steps stay counted, as they were spent.
    """
    t = result.transitions
    rows = len(t["rewards"])
    if rows == 0:
        return result, None
    bad = np.zeros(rows, dtype=bool)
    what: list[str] = []
    for key, name in NON_FINITE_FIELDS:
        values = t[key]
        if not np.issubdtype(values.dtype, np.floating):
            continue  # frames (uint8) and discrete actions (int64) cannot be
        broken = ~np.isfinite(values.reshape(rows, -1)).all(axis=1)
        if broken.any():
            bad |= broken
            if name not in what:
                what.append(name)
    if not bad.any():
        return result, None
    ends = (t["terminated"] != 0) | (t["truncated"] != 0)
    episode = np.concatenate([[0], np.cumsum(ends)[:-1]])  # each row's episode, in rollout order
    dropped = np.unique(episode[bad])
    keep = ~np.isin(episode, dropped)
    gone = set(dropped.tolist())
    returns = [r for k, r in enumerate(result.returns) if k not in gone]
    episodes = int(episode[-1]) + 1
    line = (
        f"non-finite {', '.join(what)} in {int(bad.sum())} of {rows} steps: {len(dropped)} of {episodes} episodes "
        "left out of the replay and of the fitness"
    )
    clean = Rollout(
        returns=returns,
        steps=result.steps,
        transitions={k: v[keep] for k, v in t.items()},
        error=result.error,
    )
    return clean, line


def rollout_lockstep(
    agents: Sequence[Agent],
    envs: Sequence[gym.Env],
    rngs: Sequence[np.random.Generator],
    min_steps: int,
    noise: float,
    random_actions: bool = False,
) -> list[Rollout]:
    """:func:`rollout` for many members at once: their tasks step in lockstep and
    each step's actions come from one stacked forward pass per depth group.

    Each member draws from its own generator in the same order as
    :func:`rollout`, so the results equal a member-by-member evaluation up to
    float rounding in the policy network's forward pass. Only for algorithms with ``lockstep``: their agents'
    ``act`` is ``act_from_output(policy_net(obs), ...)``.
    """
    episodes = [_Episode(env, rng, min_steps, 1) for env, rng in zip(envs, rngs)]
    groups: dict[int, list[int]] = {}
    for i, agent in enumerate(agents):
        groups.setdefault(len(agent.hidden_sizes), []).append(i)
    stacks = {}
    if not random_actions:
        stacks = {
            depth: StackedMLP([agents[i].policy_net for i in members], agents[members[0]].device)
            for depth, members in groups.items()
        }
    while any(e.active for e in episodes):
        actions: dict[int, np.ndarray] = {}
        for depth, members in groups.items():
            live = [i for i in members if episodes[i].active]
            if not live:
                continue
            if random_actions:
                for i in live:
                    actions[i] = episodes[i].random_action()
                continue
            agent = agents[live[0]]
            obs = torch.as_tensor(np.stack([episodes[i].obs for i in members]), device=agent.device)[:, None, :]
            with torch.no_grad():
                out = stacks[depth].forward(stacks[depth].params, obs)[:, 0, :]
            for row, i in enumerate(members):
                if episodes[i].active:
                    actions[i] = agents[i].act_from_output(out[row : row + 1], noise, episodes[i].rng)[0]
        for i, action in actions.items():
            episodes[i].step(action)
    return [e.result() for e in episodes]


def noise_free_returns(agent: Agent, env: gym.Env, episodes: int, rng: np.random.Generator) -> list[float]:
    """The returns of ``episodes`` noise-free episodes from fresh seeds of ``rng`` (for validation and reporting:
    nothing is stored, nothing counted); ``[nan]`` if the task raised."""
    result = rollout(agent, env, rng, min_steps=0, noise=None, min_episodes=episodes)
    return list(result.returns) if result.error is None and result.returns else [float("nan")]


def noise_free_return(agent: Agent, env: gym.Env, episodes: int, rng: np.random.Generator) -> float:
    """Mean of :func:`noise_free_returns`."""
    return float(np.mean(noise_free_returns(agent, env, episodes, rng)))


__all__ = [
    "Rollout",
    "make_task",
    "noise_free_return",
    "noise_free_returns",
    "rollout",
    "rollout_lockstep",
]
