"""``gym.make_vec("autorl_gym/SEARL-v0", num_envs=M)``: M SEARL runs stepping in lockstep, their heavy phases run
together.

Each ``step(actions)`` (``actions`` of shape ``(M, N)``) is one generation of every run. Each run is a
:class:`~autorl_gym.env.SEARLEnv` of its own (its seed, replay, population, task copies); their generations are
driven phase by phase (:meth:`~autorl_gym.searl.SEARL.generation_phases`), and the phases of all runs are run as
one computation each: every member of every run trains in one call of the training backend (each member from its
own run's replay, with the seed its run drew for it), and every member evaluates in one lockstep rollout (where
the algorithm allows it). A run's result is the one the same ``SEARLEnv`` gives alone: exactly with
``trainer="sequential"`` and ``evaluator="sequential"``, up to the backend's float rounding otherwise (the stacked
backends stack other members together).

Gymnasium 1.x semantics: a batched ``Dict`` observation space, ``autoreset_mode`` ``NEXT_STEP`` (the step after a
run terminated resets it: with its next seed and, with a ``task_pool``, its next task; that step's action for it is
ignored), partial resets (``reset(options={"reset_mask": mask})`` resets the runs where ``mask`` is True), one
``info`` dict of per-run arrays (Gymnasium's ``_key`` masks included).

A run whose generation cannot go on (a :class:`~autorl_gym.searl.GenerationStalled`: every member's task failed
at once, "spent no interactions") ends alone: that step returns it ``terminated`` with the error in
``info["error"]`` (and no ``records``), and the next step restarts it; the other runs' generations complete as
they would have without it. A refused action changes nothing: every run's action is checked before any run steps.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from autorl_gym.coercion import bounded
from autorl_gym.config import MAX_POPULATION, SEARLConfig
from autorl_gym.env import SEARLEnv
from autorl_gym.executors.serial import evaluate_members, replace_task
from autorl_gym.replay import physical_memory, transition_bytes
from autorl_gym.searl import EvaluateRequest, GenerationStalled, TrainRequest, replay_count
from autorl_gym.trainers.phase import member_replays

logger = logging.getLogger(__name__)

MAX_NUM_ENVS = MAX_POPULATION
"""The most runs one vector env holds: the cap on ``population_size`` and ``trials`` (every run builds its own
population, task copies and replay in this one process)."""


class SEARLVectorEnv(VectorEnv):
    """M SEARL runs as one Gymnasium vector environment.

    :param num_envs: M, the number of runs: 1 to :data:`MAX_NUM_ENVS`, and all their replays within this
        machine's memory (both checked before any run is built).
    :param config: every run's settings (a ``SEARLConfig``, a dict or ``None``), with flat keyword overrides as
        :class:`~autorl_gym.env.SEARLEnv` takes them. The runs share one configuration; the in-process executor
        only (``executor="serial"``).
    :param kwargs: flat config fields overriding ``config`` (``task=``, ``budget=``...), as ``SEARLEnv`` takes them.
    :raises ValueError: a bad ``num_envs``, an executor other than ``"serial"``, or replays beyond this machine's
        memory.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, config: SEARLConfig | dict | None = None, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or not 1 <= num_envs <= MAX_NUM_ENVS:
            raise ValueError(
                f"invalid num_envs={bounded(repr(num_envs), 120)}: must be a positive integer, at most "
                f"{MAX_NUM_ENVS:,} (the cap on population_size: every run holds a population of its own)"
            )
        kwargs.pop("max_episode_steps", None)  # Gymnasium's make_vec passes the spec's (none for a meta-episode)
        first = SEARLEnv(config, **kwargs)
        if first.config.run.executor != "serial":
            first.close()
            raise ValueError(
                f"invalid executor={first.config.run.executor!r} for a vector env: its runs share one process "
                "(executor='serial')"
            )
        try:
            self._check_replay_memory(num_envs, first)
        except ValueError:
            first.close()
            raise
        self.envs: list[SEARLEnv] = [first] + [SEARLEnv(first.config) for _ in range(num_envs - 1)]
        self.num_envs = num_envs
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    @property
    def config(self) -> SEARLConfig:
        return self.envs[0].config

    @staticmethod
    def _check_replay_memory(num_envs: int, first: SEARLEnv) -> None:
        """Refuse (one ValueError) ``num_envs`` runs whose replays together would not fit in this machine's memory
        (each run alone was checked by its ``SEARLEnv``: ``first``, whose probed tasks are used), before any of the
        others is built."""
        config = first.config
        r = config.run
        for task, spec in first.task_specs.items():
            per_run = (
                replay_count(config)
                * r.replay_capacity
                * transition_bytes(spec.obs_shape, spec.action_dim, spec.pixels)
            )
            need, have = num_envs * per_run, physical_memory()
            if need > have:
                raise ValueError(
                    f"invalid num_envs={num_envs}: {num_envs} runs' replays would take {need / 2**30:.1f} GiB for "
                    f"{task} ({per_run / 2**30:.2f} GiB each), more than this machine's {have / 2**30:.1f} GiB"
                )

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Reset every run, or with ``options={"reset_mask": mask}`` only the runs where ``mask`` is True.

        :param seed: an int (run i gets ``seed + i``), one seed per run, or ``None``; a run reset with ``None``
            draws its next seed (as ``SEARLEnv.reset()``).
        :param options: passed to every reset run's :meth:`SEARLEnv.reset` (``"task"``), except ``"reset_mask"``:
            Gymnasium 1.x's partial reset, a ``numpy`` bool array of shape ``(num_envs,)`` with at least one True.
            The other runs keep their state (a run that terminated still restarts on the next step) and their
            last observation; ``info`` holds the reset runs' entries only (its ``_key`` masks say which).
        """
        seeds = self._seeds(seed)
        options = dict(options or {})
        mask = self._reset_mask(options.pop("reset_mask")) if "reset_mask" in options else None
        observations, infos = [], {}
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            if mask is None or mask[i]:
                obs, info = env.reset(seed=s, options=options)
                infos = self._add_info(infos, info, i)
            else:
                obs = env.current_observation()
            observations.append(obs)
        self._needs_reset[slice(None) if mask is None else mask] = False
        return self._batch(observations), infos

    def _reset_mask(self, mask: Any) -> np.ndarray:
        """``options["reset_mask"]`` checked (one clear error otherwise) before anything is reset."""
        allowed = f"a numpy bool array of shape ({self.num_envs},) with at least one True"
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
            what = f"an array of dtype {mask.dtype}" if isinstance(mask, np.ndarray) else f"a {type(mask).__name__}"
            raise TypeError(f"invalid options['reset_mask'] ({what}): must be {allowed}")
        if mask.shape != (self.num_envs,) or not mask.any():
            raise ValueError(f"invalid options['reset_mask']={mask.tolist()}: must be {allowed}")
        kept = [i for i in range(self.num_envs) if not mask[i] and self.envs[i].searl is None]
        if kept:
            raise ValueError(
                f"invalid options['reset_mask']={mask.tolist()}: runs {kept} were never reset (they have no state to "
                "keep); reset every run first"
            )
        return mask

    def _seeds(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"invalid seed: {len(seeds)} seeds for {self.num_envs} runs")
        return seeds

    def step(self, actions):
        """One generation of every run; a run that terminated on the previous step is reset instead (its action
        ignored).

        :param actions: the operator codes, shape ``(num_envs, population_size)``.
        :return: batched observations, and per-run arrays of rewards, terminations and truncations, and the info.
        :raises ValueError: actions of another shape, or a refused action of any run (no run steps then).
        """
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, *self.single_action_space.shape):
            raise ValueError(
                f"invalid actions of shape {list(actions.shape)}: must be (num_envs, population_size) = "
                f"{[self.num_envs, *self.single_action_space.shape]}"
            )
        resetting = [i for i in range(self.num_envs) if self._needs_reset[i]]
        stepping = [i for i in range(self.num_envs) if not self._needs_reset[i]]
        codes = {i: self.envs[i].start_step(actions[i]) for i in stepping}  # every check before anything runs
        phases = {i: self.envs[i].searl.generation_phases(codes[i]) for i in stepping}
        results, failures = self._run_phases(phases)
        observations = [None] * self.num_envs
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        for i in stepping:
            if i in failures:  # this run ends alone; the others' generations completed
                obs, reward, term, trunc, info = self.envs[i].fail_step(failures[i])
            else:
                obs, reward, term, trunc, info = self.envs[i].finish_step(results[i])
            observations[i], rewards[i], terminated[i], truncated[i] = obs, reward, term, trunc
            infos = self._add_info(infos, info, i)
        for i in resetting:  # NEXT_STEP autoreset: the step after its end starts the run's next meta-episode
            observations[i], info = self.envs[i].reset()
            infos = self._add_info(infos, info, i)
        self._needs_reset = terminated | truncated
        return self._batch(observations), rewards, terminated, truncated, infos

    def _run_phases(self, phases: dict[int, Any]) -> tuple[dict[int, Any], dict[int, GenerationStalled]]:
        """Drive every run's generation: each round, all pending training requests in one backend call (per task
        and number of steps), else all evaluation requests in one rollout (per task); returns each run's
        result, and the :class:`~autorl_gym.searl.GenerationStalled` of each run whose own generation could not go
        on (it drops out; the others go on). Any other exception is a fault of the code, not of a run: it
        propagates."""
        pending: dict[int, Any] = {}
        results: dict[int, Any] = {}
        failures: dict[int, GenerationStalled] = {}

        def advance(i: int, answer: Any = None, first: bool = False) -> None:
            try:
                pending[i] = next(phases[i]) if first else phases[i].send(answer)
            except StopIteration as done:
                results[i] = done.value
                pending.pop(i, None)
            except GenerationStalled as exc:  # the run's own generation cannot go on (its tasks all raised): it ends
                logger.warning("run %d of the vector env ends: %s", i, bounded(f"{type(exc).__name__}: {exc}"))
                failures[i] = exc
                pending.pop(i, None)

        for i in phases:
            advance(i, first=True)
        while pending:
            trains = {i: r for i, r in pending.items() if isinstance(r, TrainRequest)}
            answers = self._train(trains) if trains else self._evaluate(pending)
            for i, answer in answers.items():
                advance(i, answer)
        return results, failures

    def _groups(self, requests: dict[int, Any], key=lambda request: None) -> list[list[int]]:
        """The runs of ``requests`` that can run as one computation: the same task (so the same observation and
        action shapes: a ``task_pool`` gives runs different tasks) and the same ``key`` of their request."""
        groups: dict[Any, list[int]] = {}
        for i, request in requests.items():
            groups.setdefault((self.envs[i].task, key(request)), []).append(i)
        return list(groups.values())

    def _train(self, requests: dict[int, TrainRequest]) -> dict[int, list]:
        answers: dict[int, list] = {}
        trainer = self.envs[0].searl.trainer
        for group in self._groups(requests, key=lambda request: request.steps):
            agents = [a for i in group for a in requests[i].agents]
            replays = [m for i in group for m in member_replays(requests[i].replay, len(requests[i].agents))]
            seeds = [s for i in group for s in requests[i].seeds]
            stats = trainer.train(agents, replays, requests[group[0]].steps, seeds)
            start = 0
            for i in group:
                answers[i] = stats[start : start + len(requests[i].agents)]
                start += len(requests[i].agents)
        return answers

    def _evaluate(self, requests: dict[int, EvaluateRequest]) -> dict[int, list]:
        answers: dict[int, list] = {i: [] for i in requests}
        lockstep = self.envs[0].searl.executor.lockstep
        # one rollout per task and rollout settings (a run just restarted may still act randomly, say)
        for group in self._groups(
            requests, key=lambda request: (request.min_steps, request.noise, request.random_actions)
        ):
            first = requests[group[0]]
            envs, agents, seeds, owners = [], [], [], []
            for i in group:
                r = requests[i]
                executor = self.envs[i].searl.executor
                envs += [executor.envs[s] for s in r.slots]
                agents += r.agents
                seeds += r.seeds
                owners += [(i, s) for s in r.slots]
            rollouts = evaluate_members(
                envs, agents, seeds, first.min_steps, first.noise, first.random_actions, lockstep
            )
            for (i, slot), rollout in zip(owners, rollouts):
                if rollout.error is not None:
                    replace_task(self.envs[i].searl.executor.envs, slot, self.envs[i].searl.executor.task)
                answers[i].append(rollout)
        return answers

    def _batch(self, observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        out = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, observations, out)

    def close_extras(self, **kwargs: Any) -> None:
        """Close every run's ``SEARLEnv`` (Gymnasium's ``close()`` calls this).

        :param kwargs: what Gymnasium's ``close`` passes on (unused).
        """
        for env in self.envs:
            env.close()


__all__ = ["SEARLVectorEnv"]
