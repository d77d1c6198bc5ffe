"""One SEARL generation, usable without Gymnasium.

:class:`SEARL` owns the population, the shared replay (or one per member), one copy of the task
per slot and every RNG of a run. ``start()`` evaluates and selects the start
population; each ``generation(operator_codes)`` then mutates -> trains ->
evaluates -> selects. The meta-environment (:mod:`autorl_gym.env`) is a thin
layer over this class; a script can drive it directly::

    searl = SEARL(SEARLConfig.from_kwargs(task="Pendulum-v1", population_size=4), seed=0)
    searl.start()
    while searl.interactions < searl.cfg.run.budget:
        searl.generation(rng.integers(0, 5, size=4))

Each phase of the loop is a method, to read as the paper's pseudocode.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from autorl_gym.algorithms import Algorithm, TaskSpec, resolve_run
from autorl_gym.algorithms.learner import after_mutation
from autorl_gym.coercion import int_in
from autorl_gym.config import SEARLConfig
from autorl_gym.devices import default_threads
from autorl_gym.evaluation import make_task, without_non_finite
from autorl_gym.executors import Executor, make_executor
from autorl_gym.mutation import OPERATORS, mutate
from autorl_gym.networks import mlp_parameter_count
from autorl_gym.population import Individual, check_agent_file, check_agent_state, check_saved_weights
from autorl_gym.replay import ReplayMemory, check_replay_memory, physical_memory
from autorl_gym.search_space import PBT_SPACE, sample_hyperparameters
from autorl_gym.selection import tournament_select, truncation_select
from autorl_gym.trainers import TrainStats
from autorl_gym.trainers.base import keep_freed_memory

logger = logging.getLogger(__name__)


@dataclass
class GenerationResult:
    """What one generation (or the start) did."""

    records: list[dict[str, Any]]
    """One dict per slot for the members that were just evaluated (before selection)."""
    selected: list[int]
    """For each new slot, the index (0..N-1) of the evaluated member it was copied from."""
    frames: int
    """Environment steps of this generation's evaluation."""
    timings: dict[str, float] = field(default_factory=dict)
    """Wall time (s) of each phase."""


@dataclass
class TrainRequest:
    """A training phase to run: ``agents`` (in slot order) from ``replay``, ``steps`` updates, per-member
    ``seeds``; ``slots`` are the population slots of ``agents`` (``None``: all)."""

    agents: list
    replay: Any
    steps: int
    seeds: list[int]
    slots: list[int] | None

    def run(self, executor: Executor) -> list[TrainStats]:
        return executor.train(self.agents, self.replay, self.steps, self.seeds, self.slots)


@dataclass
class EvaluateRequest:
    """An evaluation to run: ``agents[i]`` in slot ``slots[i]``'s task copy with ``seeds[i]``."""

    slots: list[int]
    agents: list
    seeds: list[int]
    min_steps: int
    noise: float | None
    random_actions: bool

    def run(self, executor: Executor) -> list:
        return executor.evaluate(self.slots, self.agents, self.seeds, self.min_steps, self.noise, self.random_actions)


def replay_count(cfg: SEARLConfig) -> int:
    """How many replay memories a run of ``cfg`` keeps: 1 shared, or one per member (``shared_replay=False``)."""
    return 1 if cfg.run.shared_replay else cfg.population.population_size


def fitness_summary(records: list[dict[str, Any]]) -> tuple[float, float, float]:
    """Best fitness (``-inf``/``nan`` count as they rank), and mean and median of the finite ones (``nan`` if none)."""
    fit = np.array([r["fitness"] for r in records], dtype=np.float64)
    finite = fit[np.isfinite(fit)]
    best = float(np.max(fit)) if fit.size else math.nan
    if not finite.size:
        return best, math.nan, math.nan
    return best, float(np.mean(finite)), float(np.median(finite))


class GenerationStalled(RuntimeError):
    """A generation in which no member could act (every one diverged, raised or has non-finite weights): the run
    cannot make progress. A ``RuntimeError``; the vector env ends that run alone on it."""


class SEARL:
    """Population, shared replay, tasks and RNGs of one SEARL run.

    :param cfg: the run's settings (validated).
    :param seed: the root seed; every RNG of the run is spawned from it.
    """

    def __init__(self, cfg: SEARLConfig, seed: int) -> None:
        cfg.validate()
        torch.set_num_threads(cfg.run.torch_threads if cfg.run.torch_threads is not None else default_threads())
        root = np.random.default_rng(seed)
        self.init_rng, self.eval_rng, self.select_rng, self.mutate_rng, self.train_rng = root.spawn(5)
        n = cfg.population.population_size
        first_task = make_task(cfg.run.task)  # its spaces; then the executor's (serial: slot 0's copy)
        try:
            self.spec: TaskSpec = TaskSpec.from_env(cfg.run.task, first_task)
            """The task, probed once."""
            algorithm, trainer = resolve_run(cfg, self.spec)
        except Exception:
            first_task.close()
            raise
        if (cfg.run.algorithm, cfg.run.trainer) != (algorithm.name, trainer):  # record what runs, not "auto"
            cfg = SEARLConfig.from_dict(cfg.to_dict())
            cfg.run.algorithm, cfg.run.trainer = algorithm.name, trainer
        self.cfg = cfg
        """The run's settings, with ``algorithm`` and ``trainer`` resolved."""
        self.algorithm: Algorithm = algorithm(cfg, self.spec)
        """The inner algorithm (``"auto"`` resolved by the task's action space): :mod:`autorl_gym.algorithms`."""
        self.reward_range: tuple[float, float] = (math.inf, -math.inf)
        """The smallest and largest per-step reward of the latest evaluation (before any clipping)."""
        check_replay_memory(
            cfg.run.replay_capacity,
            self.spec.obs_shape,
            self.spec.action_dim,
            cfg.run.task,
            replay_count(cfg),
            pixels=self.spec.pixels,
        )
        self._check_network_memory()
        # The replay each slot learns from and stores into: one object N times (shared), or one per slot.
        self.replays: list[ReplayMemory] = (
            [self.algorithm.new_replay()] * n
            if cfg.run.shared_replay
            else [self.algorithm.new_replay() for _ in range(n)]
        )
        if cfg.run.keep_freed_memory:
            keep_freed_memory()
        trainer = self.algorithm.make_trainer()
        self.trainer_backend: str = trainer.name
        """The concrete training backend (``"auto"`` resolved): sequential, stacked or fused."""
        self.executor: Executor = make_executor(cfg, trainer, self.algorithm, first_task)
        """Runs the evaluation and training phases (``executor``: in-process, or on Ray workers)."""
        self.mutation_cfg = self.algorithm.mutation_cfg
        """The mutation settings of this run's algorithm (DQN: ``dqn_new_node_choices`` nodes)."""
        self.generation_count = 0
        self.interactions = 0
        self.last_frames = 0  # frames of the latest evaluation: the next training phase's size
        self.eval_errors: dict[int, str] = {}  # slot -> exception text of the latest evaluation
        self.eval_non_finite: dict[int, str] = {}  # slot -> what of its latest evaluation was non-finite, dropped
        self._non_finite_warned = False
        self.next_id = 0
        self.population: list[Individual] = [self._new_individual() for _ in range(n)]
        self.started = False
        self.on_phase: Callable[[str], None] | None = None
        """Called with ``"mutate"``, ``"train"``, ``"evaluate"`` or ``"select"`` as a generation enters each phase
        (a progress bar's hook; it must not change the run)."""

    @property
    def pixels(self) -> bool:
        """Frame stacks ``(C, H, W)`` uint8 (the DQN agents get a convolutional torso), else vectors."""
        return self.spec.pixels

    @property
    def obs_dim(self) -> int:
        return self.spec.obs_dim

    # -------------------------------------------------------------- helpers
    NETWORK_COPIES = 5
    """Copies of every weight a member holds at once while it trains: the weights, the target networks, Adam's
    two moments, and a clone made by selection."""

    def _check_network_memory(self) -> None:
        """Refuse (one ``ValueError`` with the numbers) a population whose start networks cannot fit in this
        machine's memory: their weights times :data:`NETWORK_COPIES` and one batch's activations per network,
        estimated from the sizes before anything is built (hidden sizes of 65,536 x 3 would try 17 GB)."""
        p = self.cfg.population
        hidden = list(p.hidden_sizes)
        if p.init_hyperparameters == "random":  # drawn from the PBT space: count its largest
            hidden = [min(PBT_SPACE.units[1], p.max_units)] * min(PBT_SPACE.layers[1], p.max_layers)
        nets, noisy, batch = self.algorithm.network_widths(hidden)
        params = sum(mlp_parameter_count(net, noisy=noisy) for net in nets)
        activations = sum(batch * sum(net) for net in nets) * 3  # forward, backward, the target's forward
        need = 4 * (params * self.NETWORK_COPIES + activations) * p.population_size
        have = physical_memory()
        if need > have:
            raise ValueError(
                f"invalid hidden_sizes={hidden} for population_size={p.population_size} on {self.cfg.run.task}: "
                f"the networks need about {need / 2**30:.1f} GiB to train, this machine has {have / 2**30:.1f} GiB"
            )

    @property
    def replay(self) -> ReplayMemory:
        """The shared replay memory (with ``shared_replay=False``: slot 0's, the elite's own)."""
        return self.replays[0]

    @property
    def replay_fill(self) -> float:
        """Fraction of the replay capacity that is filled (the mean over the slots' own replays if not shared)."""
        return float(np.mean([len(r) for r in self.replays])) / self.cfg.run.replay_capacity

    def _start_hyperparameters(self) -> dict[str, Any]:
        """A new member's architecture and learning rates: the config's, or drawn (``init_hyperparameters``)."""
        p = self.cfg.population
        if p.init_hyperparameters == "fixed":
            return dict(
                hidden_sizes=p.hidden_sizes, activation=p.activation, actor_lr=p.actor_lr, critic_lr=p.critic_lr
            )
        return sample_hyperparameters(PBT_SPACE, self.init_rng, self.cfg)

    def _new_individual(self) -> Individual:
        generator = torch.Generator().manual_seed(int(self.init_rng.integers(2**62)))
        ind = Individual(
            id=self.next_id,
            parent_id=None,
            generation=0,
            agent=self.algorithm.new_agent(self._start_hyperparameters(), generator),
        )
        self.next_id += 1
        return ind

    @property
    def trainer(self):
        """The run's trainer backend (the executor's; the serial executor trains with it)."""
        return self.executor.trainer

    @trainer.setter
    def trainer(self, trainer) -> None:
        self.executor.trainer = trainer

    @property
    def envs(self) -> list:
        """The serial executor's task copies, one per slot (a Ray executor's live in its workers)."""
        return self.executor.envs

    @property
    def fitness(self) -> np.ndarray:
        """Fitness of each slot's latest evaluation (``nan`` before the first)."""
        return np.array([np.nan if m.fitness is None else m.fitness for m in self.population], dtype=np.float64)

    def close(self) -> None:
        self.executor.close()

    # --------------------------------------------------------------- phases
    def evaluate(self, random_actions: bool = False, skip: frozenset[int] = frozenset()) -> int:
        """Every member acts in its own task copy; fitness = mean return; transitions -> replay.

        A member in ``skip`` (diverged in training) or whose weights are not
        finite is not run: its fitness is ``-inf``. So is a member whose task
        raised; its task copy is replaced. An episode in which an observation,
        action or reward was not finite is left out of the replay and of the
        fitness (:func:`~autorl_gym.evaluation.without_non_finite`; a warning
        names the member).

        :param random_actions: act uniformly at random instead of by the policies (the random warm-up).
        :param skip: slots not to run (their fitness ``-inf``).
        :return: the environment steps taken.
        """
        return self._drive(self._evaluate(random_actions, skip))

    def _evaluate(self, random_actions: bool, skip: frozenset[int]):
        """:meth:`evaluate` as a phase that yields its :class:`EvaluateRequest` and gets its rollouts back."""
        run = self.cfg.run
        # One generator per member, so both evaluators draw exactly the same numbers.
        seeds = self.eval_rng.integers(2**63 - 1, size=len(self.population))
        runnable = [s for s, m in enumerate(self.population) if s not in skip and m.agent.parameters_finite()]
        agents = [self.population[s].agent for s in runnable]
        noise = self.algorithm.exploration
        member_seeds = [int(seeds[s]) for s in runnable]
        results = yield EvaluateRequest(runnable, agents, member_seeds, run.min_eval_steps, noise, random_actions)
        self.eval_non_finite = {}
        cleaned = []
        for slot, result in zip(runnable, results):
            result, dropped = without_non_finite(result)
            cleaned.append(result)
            if dropped is not None:
                self.eval_non_finite[slot] = dropped
                fitness = "fitness -inf" if not result.returns else f"fitness from {len(result.returns)} clean episodes"
                logger.warning("member %d: %s (%s)", self.population[slot].id, dropped, fitness)
        results = cleaned
        if runnable and all(not r.returns and s in self.eval_non_finite for s, r in zip(runnable, results)):
            if not self._non_finite_warned:
                self._non_finite_warned = True
                logger.warning(
                    "every episode of every member held non-finite values (generation %d of %s): nothing of it "
                    "entered a replay; the budget goes on to the members that can act",
                    self.generation_count + (1 if self.started else 0),
                    self.cfg.run.task,
                )
        by_slot = dict(zip(runnable, results))
        rewards = [r.transitions["rewards"] for r in results if len(r.transitions["rewards"])]
        self.reward_range = (
            (float(min(np.min(r) for r in rewards)), float(max(np.max(r) for r in rewards)))
            if rewards
            else (math.inf, -math.inf)
        )
        frames = 0
        self.eval_errors = {}
        for slot, member in enumerate(self.population):
            result = by_slot.get(slot)
            if result is None:
                member.fitness = float("-inf")
            else:
                if len(result.transitions["rewards"]):
                    self.algorithm.store(self.replays[slot], result)
                member.fitness = result.fitness
                frames += result.steps
                if result.error is not None:
                    logger.warning(
                        "member %d: the task raised during evaluation (%s); fitness -inf", member.id, result.error
                    )
                    self.eval_errors[slot] = result.error  # the executor replaced the task copy
            member.fitness_history.append(member.fitness)
        self.interactions += frames
        return frames

    def select(self) -> list[int]:
        """Tournament selection with elitism (or truncation, ``selection``); the new population is made of fresh
        clones with new ids. Without a shared replay, each new slot takes its parent's replay (a copy, if the
        parent was selected more than once)."""
        p = self.cfg.population
        if p.selection == "truncation":
            chosen = truncation_select(self.fitness, p.truncation_fraction, self.select_rng)
        else:
            chosen = tournament_select(self.fitness, p.tournament_k, self.select_rng, elitism=True)
        new_population = []
        for index in chosen:
            new_population.append(self.population[int(index)].clone(self.next_id, self.generation_count))
            self.next_id += 1
        self.population = new_population
        if not self.cfg.run.shared_replay:
            taken: set[int] = set()
            replays = []
            for index in map(int, chosen):
                replays.append(self.replays[index] if index not in taken else self.replays[index].copy())
                taken.add(index)
            self.replays = replays
        return [int(i) for i in chosen]

    def mutate(self, operator_codes: Sequence[int]) -> list[dict[str, Any]]:
        """Apply operator ``operator_codes[slot]`` to each slot.

        :param operator_codes: one operator code (0-4) per slot, or one ``(code, argument bin)`` pair per slot
            (:func:`autorl_gym.mutation.mutate`'s ``choice``; 0 draws the argument as SEARL does).
        :return: one mutation record per slot.
        """
        records = []
        for slot, (member, action) in enumerate(zip(self.population, operator_codes)):
            code, choice = (int(action[0]), int(action[1])) if np.ndim(action) else (int(action), 0)
            if slot == 0 and not self.cfg.population.mutate_elite:
                record = mutate(member.agent, 0, self.mutate_rng, self.mutation_cfg)
                record["argument"] = {"reason": "elite is not mutated (mutate_elite=False)"}
            else:
                record = mutate(member.agent, code, self.mutate_rng, self.mutation_cfg, choice)
            after_mutation(member.agent, record["operator"])  # a kept learner outlives no change to the networks
            member.last_operator = record["code"]
            member.last_mutation = record
            records.append(record)
        return records

    def train_steps(self, frames: int) -> int:
        """Gradient steps per member: ``max(min_train_steps, train_fraction * F)``, where F is ``frames`` (the
        population's, ``train_frames="population"``) or a member's share ``frames / N`` (``"member"``).

        :param frames: the environment steps of the previous evaluation, all members together.
        """
        run = self.cfg.run
        if run.train_frames == "member":
            frames = frames / len(self.population)
        return max(run.min_train_steps, int(run.train_fraction * frames))

    def train(self, steps: int) -> list:
        """Train every member for ``steps`` updates from its replay (the shared one; per-member seeds).

        A member whose replay is still empty (every transition it could learn from was non-finite) skips the
        phase: 0 steps, losses ``nan``, not diverged; its age does not grow.

        :param steps: updates per member (:meth:`train_steps`).
        :return: one training summary per slot.
        """
        return self._drive(self._train(steps))

    def _train(self, steps: int):
        """:meth:`train` as a phase that yields its :class:`TrainRequest` (if any member can train)."""
        seeds = [int(s) for s in self.train_rng.integers(2**62, size=len(self.population))]
        shared = self.cfg.run.shared_replay
        ready = [slot for slot in range(len(self.population)) if len(self.replays[slot])]
        stats: list = [TrainStats(steps=0, value_loss=math.nan, actor_loss=math.nan, diverged=False)] * len(
            self.population
        )
        if len(ready) < len(self.population):
            logger.warning(
                "%d of %d members have no transitions to learn from yet: they skip this training phase",
                len(self.population) - len(ready),
                len(self.population),
            )
        if ready:
            agents = [self.population[slot].agent for slot in ready]
            replay = self.replays[0] if shared else [self.replays[slot] for slot in ready]
            whole = len(ready) == len(self.population)
            trained = yield TrainRequest(
                agents, replay, steps, [seeds[slot] for slot in ready], None if whole else ready
            )
            for slot, stat in zip(ready, trained):
                stats[slot] = stat
                self.population[slot].age += 1
        return stats

    SATURATION_STATES = 1000

    @torch.no_grad()
    def measure_saturation(self) -> None:
        """Each member's policy saturation, where the algorithm ``measures_saturation`` (a tanh ``policy_net``):
        the fraction of up to ``SATURATION_STATES`` replay states (evenly spaced, so no RNG is drawn) whose action
        lies within 1 % of the bounds (``|tanh| > 0.98``). A saturated tanh has next to no gradient, so an actor at
        1 cannot learn its way back. Elsewhere (SAC, DQN) the members' saturation stays 0."""
        if not self.algorithm.measures_saturation:
            return
        for member, replay in zip(self.population, self.replays):
            size = len(replay)
            if size == 0:
                continue
            idx = np.linspace(0, size - 1, min(size, self.SATURATION_STATES)).astype(np.int64)
            states = torch.as_tensor(replay.observations(idx), device=self.cfg.run.device)
            member.saturation = float((member.agent.policy_net(states).abs() > 0.98).float().mean())

    # ---------------------------------------------------------- checkpoints
    RNG_NAMES = ("init_rng", "eval_rng", "select_rng", "mutate_rng", "train_rng")

    def state(self, include_replay: bool = True) -> dict[str, Any]:
        """Everything needed to continue this run exactly: population, counters, RNG states, replay.

        Optimiser and target networks are saved only where a member keeps them
        (``reset_learner=False``, in its agent's state): SEARL re-creates them at
        the start of every training phase. The inner tasks have no state to
        save either: every episode starts from ``reset(seed=...)`` with a seed
        from the evaluation RNG, and evaluations always end with an episode.

        :param include_replay: whether to include the replay's filled part (``None`` in its place otherwise).
        """
        replay = None
        if include_replay:  # one state, or (shared_replay=False) one per slot
            states = [
                {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in r.state().items()}
                for r in (self.replays[:1] if self.cfg.run.shared_replay else self.replays)
            ]
            replay = states[0] if self.cfg.run.shared_replay else states
        return {
            "generation": self.generation_count,
            "interactions": self.interactions,
            "next_id": self.next_id,
            "started": self.started,
            "last_frames": self.last_frames,
            "rngs": {name: getattr(self, name).bit_generator.state for name in self.RNG_NAMES},
            "population": [m.state() for m in self.population],
            "replay": replay,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state` into a run built with the same config.

        Every count and shape is checked against this run's config (caps, population size) and the
        task's spaces before anything is allocated.

        :param state: what :meth:`state` returned (or a checkpoint's copy of it).
        :raises ValueError: a count or shape that does not fit this run (the first bad value named).
        """
        counters = {k: int(state[k]) for k in ("generation", "interactions", "next_id", "last_frames")}
        bad = {k: v for k, v in counters.items() if v < 0}
        if bad:
            raise ValueError(f"negative counters {bad}")
        members = state["population"]
        n = self.cfg.population.population_size
        if not isinstance(members, list) or len(members) != n:
            raise ValueError(f"a population of {len(members)} members, the config has population_size={n}")
        for member in members:  # the code's limits and the machine's memory first, then the run's caps and task
            for key in ("id", "parent_id"):  # every id was drawn from next_id: a count below it, never text
                value = member[key]
                if not (key == "parent_id" and value is None):
                    int_in(value, 0, max(counters["next_id"] - 1, 0), f"member {key}")
            check_agent_file(member["agent"])
            check_agent_state(member["agent"], self.cfg, self.algorithm.networks(), self.algorithm.name)
            check_saved_weights(member["agent"])  # its weights against its architecture, still before any is built
        self.generation_count = counters["generation"]
        self.interactions = counters["interactions"]
        self.next_id = counters["next_id"]
        self.started = bool(state["started"])
        self.last_frames = counters["last_frames"]
        for name in self.RNG_NAMES:
            getattr(self, name).bit_generator.state = state["rngs"][name]
        self.population = [Individual.from_state(m, self.cfg.run.device) for m in members]
        self.algorithm.restored(self.population)
        if state["replay"] is not None:
            saved = state["replay"]
            shared = self.cfg.run.shared_replay
            if shared != isinstance(saved, dict) or (not shared and len(saved) != n):
                what = "one shared replay" if isinstance(saved, dict) else f"{len(saved)} per-member replays"
                raise ValueError(f"the state holds {what}, the config has shared_replay={shared} and {n} members")
            for replay, replay_state in zip(self.replays, [saved] if shared else saved):
                replay.load_state({k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in replay_state.items()})
            self.executor.replays_replaced()

    # ----------------------------------------------------------- generation
    def start(self) -> GenerationResult:
        """Evaluate the start population and select; call once before :meth:`generation`."""
        if self.started:
            raise RuntimeError("SEARL.start() was already called for this run")
        return self._drive(self._start())

    def _start(self):
        """:meth:`start` as a phase generator (its evaluation yields a request)."""
        t0 = time.perf_counter()
        frames = yield from self._evaluate(self.cfg.run.random_warmup, frozenset())
        self.algorithm.after_start_evaluation(self.population, self.reward_range)
        self.measure_saturation()
        t1 = time.perf_counter()
        records = [
            self._record(slot, m, {"operator": "init", "code": -1, "argument": {}}, None)
            for slot, m in enumerate(self.population)
        ]
        # PBT (truncation selection) exploits only members that have trained: the start population, whose
        # fitness is that of untrained (or random-action) episodes, goes on whole to its first training phase.
        truncation = self.cfg.population.selection == "truncation"
        selected = list(range(len(self.population))) if truncation else self.select()
        t2 = time.perf_counter()
        self.started = True
        self.last_frames = frames
        timings = {"mutate": 0.0, "train": 0.0, "evaluate": t1 - t0, "select": t2 - t1}
        self._log(timings)
        return GenerationResult(records=records, selected=selected, frames=frames, timings=timings)

    def generation(self, operator_codes: Sequence[int]) -> GenerationResult:
        """mutate (per ``operator_codes``) -> train -> evaluate -> select.

        :param operator_codes: one operator code (0-4) per slot, or one ``(code, argument bin)`` pair per slot
            (shape ``(N, 2)``: the meta-environment's argument actions, :meth:`mutate`).
        :raises RuntimeError: before :meth:`start`.
        :raises ValueError: not one integer code in range per slot (and a bin >= 0).
        """
        return self._drive(self.generation_phases(operator_codes))

    def generation_phases(self, operator_codes: Sequence[int]):
        """:meth:`generation` as a generator of its two heavy phases: it yields a :class:`TrainRequest` (where a
        member can train) and an :class:`EvaluateRequest`, takes each one's results back by ``send``, and returns
        the :class:`GenerationResult`. :meth:`generation` runs the requests on this run's executor; the vectorised
        meta-environment runs many runs' requests together (:mod:`autorl_gym.vector_env`).

        :param operator_codes: as for :meth:`generation`.
        """
        if not self.started:
            raise RuntimeError("call SEARL.start() before SEARL.generation()")
        n = len(self.population)
        codes = np.asarray(operator_codes)
        if codes.shape not in ((n,), (n, 2)) or not np.issubdtype(codes.dtype, np.integer):
            raise ValueError(
                f"invalid operator codes {operator_codes!r}: must be {n} integers, one per slot (or {n} pairs of "
                "an operator code and an argument bin)"
            )
        ops = codes if codes.ndim == 1 else codes[:, 0]
        if ops.min() < 0 or ops.max() >= len(OPERATORS):
            raise ValueError(f"invalid operator codes {codes.tolist()}: each must be in 0..{len(OPERATORS) - 1}")
        if codes.ndim == 2 and codes[:, 1].min() < 0:
            raise ValueError(f"invalid argument bins {codes[:, 1].tolist()}: each must be >= 0 (0: SEARL's draw)")
        parent_fitness = [m.fitness for m in self.population]
        before = [m.hyperparameters() for m in self.population]
        t0 = time.perf_counter()
        self._phase("mutate")
        mutations = self.mutate(codes)
        t1 = time.perf_counter()
        self._phase("train")
        steps = self.train_steps(self.last_frames)
        stats = yield from self._train(steps)
        self.measure_saturation()  # of the networks that are evaluated next, on the replay they trained on
        t2 = time.perf_counter()
        diverged = frozenset(slot for slot, stat in enumerate(stats) if stat.diverged)
        for slot in sorted(diverged):
            logger.warning("member %d diverged during training; its fitness is -inf", self.population[slot].id)
        self._phase("evaluate")
        frames = yield from self._evaluate(False, diverged)
        self.algorithm.after_evaluation(self.reward_range, self.generation_count + 1)
        if frames == 0:  # no member acted: nothing can change any more
            raised = len(self.eval_errors)
            raise GenerationStalled(
                f"generation {self.generation_count + 1} spent no interactions: no member could be evaluated "
                f"({len(diverged)} diverged in training, {raised} tasks raised at once, the other "
                f"{len(self.population) - len(diverged) - raised} have non-finite weights); "
                "the run cannot make progress"
            )
        t3 = time.perf_counter()
        self.generation_count += 1
        records = []
        for slot, member in enumerate(self.population):
            record = self._record(slot, member, mutations[slot], parent_fitness[slot])
            record["before"] = before[slot]
            record["train_steps"] = steps
            record["diverged"] = bool(stats[slot].diverged)
            record["error"] = self.eval_errors.get(slot)
            record["non_finite"] = self.eval_non_finite.get(slot)
            record["value_loss"] = float(stats[slot].value_loss)
            records.append(record)
        self._phase("select")
        selected = self.select()
        t4 = time.perf_counter()
        self.last_frames = frames
        timings = {"mutate": t1 - t0, "train": t2 - t1, "evaluate": t3 - t2, "select": t4 - t3}
        self._log(timings)
        return GenerationResult(records=records, selected=selected, frames=frames, timings=timings)

    def _drive(self, phases):
        """Run a phase generator to its end, each request on this run's executor."""
        try:
            request = next(phases)
            while True:
                request = phases.send(request.run(self.executor))
        except StopIteration as done:
            return done.value

    def _phase(self, name: str) -> None:
        if self.on_phase is not None:
            self.on_phase(name)

    def _record(self, slot: int, member: Individual, mutation: dict, parent_fitness: float | None) -> dict:
        return {
            "slot": slot,
            "id": member.id,
            "parent_id": member.parent_id,
            "operator": mutation["operator"],
            "code": mutation["code"],
            "argument": mutation["argument"],
            "fitness": float(member.fitness),
            "parent_fitness": None if parent_fitness is None else float(parent_fitness),
            "saturation": member.saturation,
            **member.hyperparameters(),
        }

    def _log(self, timings: dict[str, float]) -> None:
        fit = self.fitness
        logger.info(
            "generation %d: interactions %d, best fitness %.2f, timings %s",
            self.generation_count,
            self.interactions,
            float(np.nanmax(fit)) if np.isfinite(fit).any() else float("nan"),
            {k: round(v, 3) for k, v in timings.items()},
        )
