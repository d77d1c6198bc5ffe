"""The Ray executor (``executor="ray"``, the ``ray`` extra): a fixed pool of ``num_workers`` actors.

Worker ``w`` holds the slots ``slot % num_workers == w``: their task copies, and a mirror of every replay its
slots train from. Agents travel as their ``state()`` (plain data and CPU tensors); trained weights come back and
are loaded into the driver's agents in place, in slot order. Before each training phase the driver sends each
worker the transitions its mirrors lack, as the newest rows of the driver's own replay in the driver's order (the
whole filled part where a mirror is new, after selection copied a per-member replay, or after a checkpoint was
loaded), so a mirror equals the driver's replay and a member's seed draws the same batches anywhere.

A worker that dies during a phase (``ray.exceptions.RayActorError``) is replaced by a fresh one (fresh task copies,
empty mirrors) and its slots' part of the phase is re-run from the driver's copies; one warning is logged.

A Ray instance the executor starts itself keeps its files (sessions, logs, sockets) in the run directory's
``.ray`` folder (:func:`ray_temp_dir`; a fresh ``autorl-ray-*`` temporary directory without a run directory, or where
that path is too long for Ray's Unix sockets), removed when the executor closes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import time
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import torch

from autorl_gym.algorithms.learner import restore_learner
from autorl_gym.coercion import bounded, shown
from autorl_gym.config import RAY_MISSING, SEARLConfig
from autorl_gym.evaluation import Rollout, make_task
from autorl_gym.executors.serial import evaluate_members, replace_task
from autorl_gym.replay import ReplayMemory, replay_from_spec
from autorl_gym.trainers import Trainer
from autorl_gym.trainers.phase import Replays, TrainStats, member_replays

logger = logging.getLogger(__name__)

MAX_REPLACEMENTS = 3
"""How often one worker's part of one phase is re-run on a replacement before the phase fails."""

RAY_TEMP_DIR = ".ray"
"""The folder of a run directory that holds the files of the Ray instance the run started (while it runs)."""

MAX_SOCKET_PATH = 107
"""The longest Unix socket path Ray accepts on Linux (``sun_path`` is 108 bytes; 103 on macOS)."""

SOCKET_TAIL = len("/session_2000-01-01_00-00-00_000000_4194304/sockets/plasma_store")
"""What Ray appends to its temporary directory for its longest socket path: the session folder (date, microseconds
and the largest Linux pid), ``sockets/`` and the plasma store's socket."""


def ray_temp_dir(out: str | None) -> tuple[str, bool]:
    """The temporary directory for a Ray instance a run starts, and whether the run directory ``out`` was made
    for it (so closing removes it again if it is then empty).

    ``out/.ray`` (emptied of what a killed run left) where the run has a run directory and the path leaves Ray's
    socket paths within :data:`MAX_SOCKET_PATH` bytes; else a new ``tempfile.mkdtemp(prefix="autorl-ray-")`` (one
    info line says why, where the run directory's path was too long).
    """
    if out is not None:
        path = os.path.join(os.path.abspath(out), RAY_TEMP_DIR)
        limit = MAX_SOCKET_PATH - SOCKET_TAIL
        if len(os.fsencode(path)) <= limit:
            made_out = not os.path.isdir(out)
            shutil.rmtree(path, ignore_errors=True)  # a killed run's leftovers (the run directory is locked)
            os.makedirs(path)
            return path, made_out
        fallback = tempfile.mkdtemp(prefix="autorl-ray-")
        logger.info(
            "ray's temporary directory is %s, not in the run directory: %s is %d bytes, longer than the %d that "
            "keep Ray's Unix socket paths within %d bytes",
            fallback,
            path,
            len(os.fsencode(path)),
            limit,
            MAX_SOCKET_PATH,
        )
        return fallback, False
    return tempfile.mkdtemp(prefix="autorl-ray-"), False


def remove_temp_dir(path: str, attempts: int = 20) -> None:
    """Delete ``path``; tried again for a moment while Ray's exiting processes may still write their last logs."""
    for _ in range(attempts):
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.lexists(path):
            return
        time.sleep(0.1)
    logger.warning("could not remove ray's temporary directory %s", path)


def import_ray():
    """``ray``, with usage statistics off; one clear error where it is not installed."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError as exc:
        raise ValueError(RAY_MISSING) from exc
    return ray


def load_weights(agent: Any, state: dict[str, Any]) -> None:
    """Copy the weights of ``state`` (an agent's ``state()`` of the same architecture) into ``agent`` in place, and
    the learner it kept (``reset_learner=False``; else it keeps none)."""
    nets = dict(agent.networks)
    torso = getattr(agent, "torso", None)
    if torso is not None:
        nets["torso"] = torso
    for name, weights in state["weights"].items():
        nets[name].load_state_dict(weights)
    agent.load_trained_state(state.get("trained", {}))  # what else training changed (SAC: its log_alpha)
    agent.learner = None if state.get("learner") is None else restore_learner(agent, state["learner"])


class Worker:
    """One Ray actor: the task copies of its slots, the run's trainer backend and mirrors of replays (by token)."""

    def __init__(self, cfg: SEARLConfig, lockstep: bool, slots: list[int]):
        """``cfg``: the run's, its ``algorithm`` and ``trainer`` resolved."""
        from autorl_gym.algorithms import TaskSpec, get_algorithm

        threads = cfg.run.torch_threads if cfg.run.torch_threads is not None else 1
        torch.set_num_threads(threads)
        self.task = cfg.run.task
        self.device = cfg.run.device
        self.lockstep = lockstep
        self.envs = {slot: make_task(self.task) for slot in slots}
        first = next(iter(self.envs.values()), None)
        spec = TaskSpec.from_env(self.task, first) if first is not None else TaskSpec.probe(self.task)
        self.trainer = get_algorithm(cfg.run.algorithm)(cfg, spec).make_trainer()
        self.mirrors: dict[int, ReplayMemory] = {}

    def ping(self) -> bool:
        return True

    def evaluate(self, slots, agent_states, seeds, min_steps, noise, random_actions) -> list[Rollout]:
        from autorl_gym.algorithms import agent_from_state

        agents = [agent_from_state(state, self.device) for state in agent_states]
        envs = [self.envs[s] for s in slots]
        results = evaluate_members(envs, agents, seeds, min_steps, noise, random_actions, self.lockstep)
        for slot, result in zip(slots, results):
            if result.error is not None:
                replace_task(self.envs, slot, self.task)
        return results

    def sync(self, keep: Sequence[int], updates: Sequence[tuple]) -> None:
        """Drop the mirrors not in ``keep``; apply ``updates``: ``(token, "full", (spec, state))`` (a new mirror)
        or ``(token, "changes", changes)`` (``ReplayMemory.changes_since``: what an existing mirror lacks)."""
        self.mirrors = {token: m for token, m in self.mirrors.items() if token in keep}
        for token, kind, data in updates:
            if kind == "full":
                spec, state = data
                mirror = replay_from_spec(spec)
                mirror.load_state(state)
                self.mirrors[token] = mirror
            else:
                self.mirrors[token].apply_changes(data)

    def train(self, keep, updates, agent_states, tokens, shared, steps, seeds):
        """Sync the mirrors, then train the agents (``tokens[i]``: agent ``i``'s mirror); returns their states and
        statistics."""
        from autorl_gym.algorithms import agent_from_state

        self.sync(keep, updates)
        agents = [agent_from_state(state, self.device) for state in agent_states]
        replays = self.mirrors[tokens[0]] if shared else [self.mirrors[t] for t in tokens]
        stats = self.trainer.train(agents, replays, steps, seeds)
        states = [agent.state() for agent in agents]
        trained = [agent.trained_state() for agent in agents]
        return [
            {"weights": state["weights"], "learner": state["learner"], "trained": extra}
            for state, extra in zip(states, trained)
        ], stats

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


CONNECT_TIMEOUT_S = 5.0


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """For a ``host:port`` or ``ray://host:port`` address: one TCP connection attempt; one ValueError naming the
    address if nothing answers within ``timeout`` seconds. ``"auto"`` and addresses without a port are left to Ray."""
    import socket

    target = address.split("://", 1)[-1]
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ValueError(f"cannot reach the Ray cluster at ray_address={shown(address)}: {bounded(str(exc))}") from None


class RayExecutor:
    """``num_workers`` Ray actors run the phases; the driver keeps the population and the replays.

    :attr:`on_phase_submitted`, if set, is called as ``f(phase, actors)`` right after a phase's calls were sent
    (``phase``: ``"evaluate"`` or ``"train"``; ``actors``: the workers' handles): a hook for inspection and fault
    tests.
    """

    name = "ray"

    def __init__(self, cfg: SEARLConfig, trainer: Trainer, lockstep: bool) -> None:
        self.ray = ray = import_ray()
        run = cfg.run
        self.cfg, self.trainer, self.lockstep = cfg, trainer, lockstep
        self.num_workers = run.num_workers
        self.owns_ray = not ray.is_initialized()
        self.actors: list = []
        self.temp_dir: str | None = None
        """The temporary directory of the Ray instance this executor started (removed on close), else ``None``."""
        self.made_out: str | None = None  # the run directory, where it was made only for temp_dir
        n = cfg.population.population_size
        self.slots = [[s for s in range(n) if s % self.num_workers == w] for w in range(self.num_workers)]
        # Replay mirrors: a token per driver replay object; what each worker's mirror of a token holds (the
        # driver replay's cursor() at that sync).
        self.tokens: weakref.WeakKeyDictionary[ReplayMemory, int] = weakref.WeakKeyDictionary()
        self.next_token = 0
        self.held: list[dict[int, tuple]] = [{} for _ in range(self.num_workers)]
        self.on_phase_submitted: Callable[[str, list], None] | None = None
        try:
            if self.owns_ray:
                if run.ray_address is None:
                    out = cfg.experiment.out
                    self.temp_dir, made_out = ray_temp_dir(out)
                    self.made_out = out if made_out else None
                    ray.init(
                        num_cpus=self.num_workers,
                        include_dashboard=False,
                        _temp_dir=self.temp_dir,
                        configure_logging=False,
                    )
                else:
                    check_reachable(run.ray_address)  # Ray itself retries an unreachable address for minutes
                    try:
                        ray.init(address=run.ray_address, configure_logging=False)
                    except (ConnectionError, ValueError) as exc:  # Ray's own message holds the address whole
                        raise ValueError(
                            f"cannot connect to the Ray cluster at ray_address={shown(run.ray_address)}: "
                            f"{bounded(' '.join(str(exc).split()))}"
                        ) from None
            self.remote_worker = ray.remote(num_cpus=1)(Worker)
            self.actors = [self._new_actor(w) for w in range(self.num_workers)]
            ray.get([actor.ping.remote() for actor in self.actors])  # fail here, not mid-run, if workers cannot start
        except BaseException:
            self.close()  # the Ray instance it started and its temporary directory
            raise

    def _new_actor(self, w: int):
        args = (self.cfg, self.lockstep, self.slots[w])
        return self.remote_worker.remote(*args)

    def _replace(self, w: int, phase: str, error: Exception) -> None:
        logger.warning(
            "ray worker %d died during %s (%s); replaced, its slots %s re-run",
            w,
            phase,
            type(error).__name__,
            self.slots[w],
        )
        try:
            self.ray.kill(self.actors[w])
        except Exception:  # noqa: BLE001 - it is dead already
            pass
        self.actors[w] = self._new_actor(w)
        self.held[w] = {}

    def _run(self, phase: str, workers: list[int], submit: Callable[[int], Any]) -> dict[int, Any]:
        """``submit(w)`` for every worker, then their results; a worker that died is replaced and re-submitted."""
        refs = {w: submit(w) for w in workers}
        if self.on_phase_submitted is not None:
            self.on_phase_submitted(phase, [self.actors[w] for w in workers])
        results = {}
        for w in workers:
            for attempt in range(MAX_REPLACEMENTS + 1):
                try:
                    results[w] = self.ray.get(refs[w])
                    break
                except self.ray.exceptions.RayActorError as error:
                    if attempt == MAX_REPLACEMENTS:
                        raise RuntimeError(f"ray worker {w} died {attempt + 1} times during {phase}") from error
                    self._replace(w, phase, error)
                    refs[w] = submit(w)
        return results

    # --------------------------------------------------------------- phases
    def evaluate(
        self,
        slots: Sequence[int],
        agents: Sequence[Any],
        seeds: Sequence[int],
        min_steps: int,
        noise: float | None,
        random_actions: bool,
    ) -> list[Rollout]:
        index = {slot: i for i, slot in enumerate(slots)}
        mine = {w: [s for s in slots if s % self.num_workers == w] for w in range(self.num_workers)}
        workers = [w for w in range(self.num_workers) if mine[w]]
        states = {s: agents[index[s]].state() for s in slots}

        def submit(w: int):
            ws = mine[w]
            args = (ws, [states[s] for s in ws], [int(seeds[index[s]]) for s in ws], min_steps, noise, random_actions)
            return self.actors[w].evaluate.remote(*args)

        by_slot = {}
        for w, results in self._run("evaluate", workers, submit).items():
            by_slot.update(zip(mine[w], results))
        return [by_slot[s] for s in slots]

    def _token(self, replay: ReplayMemory) -> int:
        if replay not in self.tokens:
            self.tokens[replay] = self.next_token
            self.next_token += 1
        return self.tokens[replay]

    def _updates(self, w: int, needed: dict[int, ReplayMemory]) -> list[tuple]:
        """What worker ``w``'s mirrors of ``needed`` (token -> driver replay) lack."""
        updates = []
        for token, replay in needed.items():
            held = self.held[w].get(token)
            changes = None if held is None else replay.changes_since(held)
            if changes is None:
                updates.append((token, "full", (replay.spec(), replay.state())))
            elif len(changes["rows"]["rewards"]):
                updates.append((token, "changes", changes))
        return updates

    def train(
        self,
        agents: Sequence[Any],
        replay: Replays,
        steps: int,
        seeds: Sequence[int],
        slots: Sequence[int] | None = None,
    ) -> list[TrainStats]:
        ray = self.ray
        shared = isinstance(replay, ReplayMemory)
        replays = member_replays(replay, len(agents))
        tokens = [self._token(r) for r in replays]
        states = [agent.state() for agent in agents]
        index = {slot: i for i, slot in enumerate(range(len(agents)) if slots is None else slots)}  # slot -> list
        mine = [[s for s in self.slots[w] if s in index] for w in range(self.num_workers)]
        workers = [w for w in range(self.num_workers) if mine[w]]

        def submit(w: int):
            ws = [index[s] for s in mine[w]]
            needed = {tokens[i]: replays[i] for i in ws}
            updates = self._updates(w, needed)
            payload = ray.put(updates) if any(kind == "full" for _, kind, _ in updates) else updates
            args = (list(needed), payload, [states[i] for i in ws], [tokens[i] for i in ws], shared, steps)
            return self.actors[w].train.remote(*args, [int(seeds[i]) for i in ws])

        results = self._run("train", workers, submit)
        stats: list[TrainStats | None] = [None] * len(agents)
        for w, (trained, worker_stats) in results.items():
            ws = [index[s] for s in mine[w]]
            self.held[w] = {tokens[i]: replays[i].cursor() for i in ws}
            for i, state, stat in zip(ws, trained, worker_stats):
                load_weights(agents[i], state)
                stats[i] = stat
        return stats  # type: ignore[return-value]

    def replays_replaced(self) -> None:
        """Every mirror is re-sent whole before the next training phase."""
        self.held = [{} for _ in range(self.num_workers)]
        self.tokens = weakref.WeakKeyDictionary()

    def close(self) -> None:
        ray = self.ray
        for actor in self.actors:
            try:
                ray.get(actor.close.remote(), timeout=10)
            except Exception:  # noqa: BLE001 - a dead or stuck worker is killed below
                pass
            ray.kill(actor)
        self.actors = []
        if self.owns_ray and ray.is_initialized():
            ray.shutdown()
        if self.temp_dir is not None:
            remove_temp_dir(self.temp_dir)
            self.temp_dir = None
        if self.made_out is not None:
            with contextlib.suppress(OSError):  # not empty: something else was written there since
                os.rmdir(self.made_out)
            self.made_out = None
