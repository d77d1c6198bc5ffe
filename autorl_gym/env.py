"""SEARLEnv: SEARL as a Gymnasium meta-environment (one step = one generation).

The class docstring is the meta-environment's manual (``help(SEARLEnv)``), which makes this file longer
than most.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from autorl_gym.algorithms import TaskSpec, resolve_run
from autorl_gym.checkpoint import CheckpointError, ImportRefusedError, load_checkpoint, save_checkpoint
from autorl_gym.coercion import bounded, shown
from autorl_gym.config import ACTIVATIONS, SEARLConfig
from autorl_gym.evaluation import refuse_imports
from autorl_gym.mutation import OPERATORS, argument_bins, operator_arguments
from autorl_gym.networks import ACTIVATION_IDS
from autorl_gym.replay import check_replay_memory
from autorl_gym.searl import SEARL, GenerationResult, fitness_summary, replay_count
from autorl_gym.validation import budget_rule

logger = logging.getLogger(__name__)

FITNESS_CLIP = 20.0
AGE_CLIP = 1000.0
GENERATION_CLIP = 1e6


def symlog(x: np.ndarray) -> np.ndarray:
    """``sign(x) * log(1 + |x|)``: a task-scale-free squashing of returns.

    :param x: returns (any shape).
    """
    return np.sign(x) * np.log1p(np.abs(x))


def activation_ids(agent) -> list[int]:
    """The activation id of each of an agent's networks, 3 of them: TD3's actor and critics; DQN's value and
    advantage (or its one Q network) repeated to fill the row.

    :param agent: a member's agent (its ``networks``).
    """
    ids = [ACTIVATION_IDS[net.activation] for net in agent.networks.values()]
    return (ids + [ids[-1]] * 3)[:3]


class SEARLEnv(gym.Env):
    """SEARL (Franke et al., ICLR 2021) as a meta-environment over a population of TD3 or SAC agents (continuous
    actions) or Rainbow-style DQN agents (discrete actions); ``algorithm`` says which.

    ## Description

    A population of ``population_size`` agents shares one replay memory and
    learns an inner Gymnasium task (``task``). ``algorithm="auto"`` (default)
    picks by the task's action space: a continuous one (e.g. ``Pendulum-v1`` or
    ``HalfCheetah-v5``) gets TD3 agents, a discrete one (e.g. ``CartPole-v1``)
    Rainbow-style DQN agents; ``algorithm="sac"`` gives a continuous task SAC
    agents (squashed Gaussian actor, twin critics, a learned entropy
    coefficient). One ``step()`` is one SEARL
    generation: **mutate** every slot with the operator the action names ->
    **train** every member for ``max(min_train_steps, train_fraction * frames
    the whole population collected in the previous evaluation)`` updates of its
    algorithm from the shared replay -> **evaluate** every member (at least one full
    episode and ``min_eval_steps`` steps; TD3 with Gaussian exploration noise,
    SAC sampling its policy, DQN with its noisy layers and ``epsilon``; every
    transition goes into the replay) -> **select** the next population
    (tournament of ``tournament_size`` with elitism: slot 0 is the best
    member). Selected members are clones with new ids. Uniform-random actions
    reproduce SEARL exactly (``agents.UniformMutationPolicy``). The same loop
    runs the paper's baselines and ablations by settings: ``shared_replay=False``
    (one replay per member), ``selection="truncation"`` and
    ``controller="pbt"`` (modified PBT), ``method=...`` (their presets).

    ## Action Space

    ``MultiDiscrete([5] * population_size)``: the operator for each slot.

    | code | operator         | what it does                                                                   |
    |------|------------------|--------------------------------------------------------------------------------|
    | 0    | `noop`           | nothing: the member trains on with its current settings                        |
    | 1    | `gaussian`       | Gaussian noise on a subset of the actor's weights (ERL Algorithm 3)            |
    | 2    | `activation`     | actor and each critic switch to another of relu/elu/tanh                       |
    | 3    | `architecture`   | p=0.2 a new hidden layer, else +16/32/64 nodes in one layer (actor and critics) |
    | 4    | `hyperparameter` | actor or critic learning rate x0.8 or x1.2, clipped to [1e-5, 5e-3]            |

    With ``mutate_elite=False`` the action for slot 0 is ignored (recorded as ``noop``).
    SAC members take the same five operators on their actor and twin critics; their
    ``hyperparameter`` operator picks one of three rates (``actor_lr``, ``critic_lr``,
    ``alpha_lr``: the entropy coefficient's), each with probability 1/3. DQN members'
    operators act on the Q-function, and ``hyperparameter`` changes its one rate ``lr``.

    **Argument actions** (``argument_actions=True``; off by default, so the space above is
    unchanged): ``MultiDiscrete([5, A] * population_size)``, slot ``i`` being
    ``(action[2i], action[2i + 1])``, an operator code and an argument bin. Bin 0 keeps
    SEARL's random draw (so SEARL, and any operator-only controller, run exactly as above);
    bin ``b >= 1`` names entry ``(b - 1) % n`` of the operator's arguments
    (``env.arguments``), wrapping around past the last, so that every action of the space
    means something:

    | operator         | arguments, in bin order (TD3's defaults)                                          |
    |------------------|-----------------------------------------------------------------------------------|
    | `noop`           | none (the bin is ignored)                                                         |
    | `gaussian`       | strength x0.25, x0.5, x1, x2, x4 of both noise stds (the matrices and entries are still drawn) |
    | `activation`     | relu, elu, tanh: every network (a pixel agent's torso too) switches to it          |
    | `architecture`   | a new layer; or +16, +32, +64 nodes (``new_node_choices``; DQN's +8/16/32) in a layer with room, drawn |
    | `hyperparameter` | (rate, factor) for each learning rate and each of ``lr_factors``: actor x0.8, actor x1.2, critic x0.8, critic x1.2 (SAC: and ``alpha_lr``; DQN: ``lr``) |

    ``A`` is one more than the most arguments an operator has (TD3 6, SAC 7, DQN 6). A flat
    ``MultiDiscrete`` suits a hand-written controller (``env.arguments`` names each bin) and
    Stable-Baselines3's PPO, whose ``MultiDiscrete`` policy takes a flat ``nvec`` (one
    categorical head per entry); a nested space would need a wrapper for both. A named argument
    is applied as it is, and its record says so (``"chosen": true``). ``env.operator_space``
    is the operator-only space an operator-only controller is built on.

    ## Observation Space

    A ``Dict`` of float32 ``Box`` es; ``N = population_size``,
    ``L = max_layers``, ``H = fitness_history``. Rows describe the selected
    population that the next action mutates.

    | key             | shape    | bounds                       | meaning                                                       |
    |-----------------|----------|------------------------------|---------------------------------------------------------------|
    | `fitness`       | (N, H)   | [-20, 20]                    | symlog of the lineage's last H fitness values, newest first (padded with the oldest) |
    | `fitness_rank`  | (N,)     | [0, 1]                       | rank of the slot's fitness in the population (1 = best)       |
    | `actor_lr`      | (N,)     | [log10 lr_min, log10 lr_max] | TD3 and SAC: log10 of the actor learning rate                 |
    | `critic_lr`     | (N,)     | [log10 lr_min, log10 lr_max] | TD3 and SAC: log10 of the critic learning rate                |
    | `alpha_lr`      | (N,)     | [log10 lr_min, log10 lr_max] | SAC only: log10 of the entropy coefficient's learning rate    |
    | `lr`            | (N,)     | [log10 lr_min, log10 lr_max] | DQN (instead of those): log10 of its one learning rate        |
    | `num_layers`    | (N,)     | [1, L]                       | hidden layers                                                 |
    | `layer_sizes`   | (N, L)   | [0, max_units]               | units per hidden layer, 0-padded (actor and critics share it) |
    | `activation`    | (N, 3)   | [0, 2]                       | activation id of actor, critic 1, critic 2 (TD3 and SAC; DQN: value, advantage, advantage; 0 relu, 1 elu, 2 tanh) |
    | `age`           | (N,)     | [0, 1000]                    | training phases the slot's weights went through (clipped)     |
    | `last_operator` | (N,)     | [-1, 4]                      | operator applied in the previous generation (-1: none yet)    |
    | `saturation`    | (N,)     | [0, 1]                       | TD3: fraction of replay states where the actor acts within 1 % of its bounds; SAC and DQN: always 0 (not measured) |
    | `generation`    | (1,)     | [0, 1e6]                     | generations done                                              |
    | `budget_spent`  | (1,)     | [0, 1]                       | fraction of the interaction budget spent (clipped)            |
    | `replay_fill`   | (1,)     | [0, 1]                       | fraction of the replay capacity filled (mean over own replays) |
    | `cnn_layers`    | (N,)     | [1, max_conv_layers]         | pixel tasks only: conv layers of each member's torso          |
    | `cnn_channels`, `cnn_kernels`, `cnn_strides` | (N, max_conv_layers) | [0, max_channels] / [0, 8] | pixel tasks only: each layer's channels, kernel size, stride (0-padded) |

    ``gymnasium.wrappers.FlattenObservation`` turns it into one vector.

    ## Rewards

    ``reward="improvement"`` (default): best fitness of this generation's
    evaluation minus that of the previous one, so a meta-episode's return is
    the final best fitness minus the initial one. ``"best"``: the best
    fitness itself. ``"mean_improvement"``: change of the population's mean
    fitness. A non-finite difference (all members diverged) gives 0.

    ## Starting State

    ``reset(seed=..., options=None)`` builds ``population_size`` identical-shape agents
    (``hidden_sizes``, ``activation``, lr ``actor_lr``/``critic_lr`` (SAC: and ``alpha_lr``, with the
    entropy coefficient ``init_alpha``; DQN: ``actor_lr``), fresh
    weights), an empty replay, evaluates them once and selects. Every internal
    RNG (initial weights, evaluation seeds and noise, selection, mutation,
    replay sampling, TD3's target noise, SAC's policy samples) is spawned from ``self.np_random``, so the
    same seed and the same actions give the same trajectory. The inner task
    is ``task``; with ``task_pool`` set, each reset draws one of those ids;
    ``options={"task": id}`` picks one for this meta-episode (the spaces do
    not depend on the task). ``env.unwrapped.task`` is the current one.

    ## Episode End

    ``terminated`` once ``budget`` environment interactions (all members,
    all evaluations) are spent; a generation always completes, so the last one
    may overshoot. ``truncated`` is always False (wrap with ``TimeLimit`` to
    cap generations). Stepping a terminated episode raises; call ``reset()``.

    ## Info

    ``interactions`` (int), ``best_fitness`` (float, raw), ``generation``
    (int), ``records`` (one dict per slot for the members just evaluated:
    ``slot``, ``id``, ``parent_id``, ``operator``, ``code``, ``argument``,
    ``fitness``, ``parent_fitness``, ``hidden_sizes``, ``activation``,
    the learning rates (TD3: ``actor_lr``, ``critic_lr``; SAC: those and ``alpha_lr``; DQN: ``lr``), and after
    a step ``train_steps``, ``diverged``, ``value_loss`` (TD3 and SAC: the critics' loss; DQN: its loss),
    ``saturation``), ``selected`` (for each new slot, the slot
    index of the record it was copied from). Wall-clock time of each phase is
    in ``env.unwrapped.last_timings`` and the ``autorl_gym`` logs, not in info.

    ## Arguments

    ``SEARLEnv(config=None, **kwargs)``: ``config`` is a
    :class:`~autorl_gym.config.SEARLConfig` or a nested dict; every field of
    it can be given as a flat keyword, e.g. ``task``, ``budget``,
    ``population_size``, ``min_eval_steps``, ``train_fraction``,
    ``tournament_size``, ``hidden_sizes``, ``reward``, ``mutate_elite``
    (see ``autorl_gym.config`` for all of them and their defaults).
    ``gymnasium.make("autorl_gym/SEARL-v0", **kwargs)`` takes the same.

    ## Version History

    * v0: SEARL with TD3, five operators, Dict observation. Extended since without a new id: the
      ``saturation`` row (2026-12-15); Rainbow-style DQN populations (2026-12-15), whose one ``lr`` key
      replaces ``actor_lr`` and ``critic_lr`` (2026-12-16), and on pixels the ``cnn_*`` keys (2026-12-15);
      SAC populations, whose observation adds ``alpha_lr`` (2026-12-24). A TD3 run's observation has had
      the same keys since the ``saturation`` row.
      Argument actions (``argument_actions=True``, 2026-12-24), off by default: the default action
      space is unchanged.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: SEARLConfig | dict | None = None, **kwargs: Any) -> None:
        """Check the config and probe every task of the run (a bad task or replay size fails here, clearly).

        :param config: a :class:`~autorl_gym.config.SEARLConfig`, a nested dict or ``None`` for the defaults.
        :param kwargs: flat config fields (``task=``, ``budget=``...), each overriding ``config``.
        :raises TypeError: an unknown setting or a value of the wrong type.
        :raises ValueError: a value out of range, or a task or replay that cannot run.
        """
        super().__init__()
        self.config = SEARLConfig.from_kwargs(config, **kwargs)
        resolved = {}
        self.task_specs: dict[str, TaskSpec] = {}
        """What each task of the run (its ``task`` and ``task_pool``) is, probed once here."""
        for task in (self.config.run.task, *self.config.run.task_pool):
            spec = self.task_specs[task] = TaskSpec.probe(task)  # fail now, clearly, on a bad task or replay
            algorithm, trainer = resolve_run(self.config, spec)
            resolved[task] = (algorithm.name, spec.pixels)
            check_replay_memory(
                self.config.run.replay_capacity,
                spec.obs_shape,
                spec.action_dim,
                task,
                replay_count(self.config),
                pixels=spec.pixels,
            )
            if task == self.config.run.task:
                first = (algorithm, trainer, spec)
        if len(set(resolved.values())) > 1:
            kinds = {task: f"{name}{' (pixels)' if pixels else ''}" for task, (name, pixels) in resolved.items()}
            raise ValueError(f"invalid task_pool: its tasks need different agents ({kinds}); use one kind")
        algorithm, trainer, spec = first
        self.pixels = spec.pixels
        """Whether the inner task has pixel observations (then the observation has the ``cnn_*`` keys)."""
        # Resolved once, here (the rule of SEARL itself, autorl_gym.algorithms.resolve_run): the config
        # (config.yaml, checkpoints) then names the algorithm and backend that run.
        self.config.run.algorithm, self.config.run.trainer = algorithm.name, trainer
        self.learning_rates: tuple[str, ...] = algorithm.learning_rates
        """The learning rates the observation shows (one key each): TD3 ``actor_lr``, ``critic_lr``; SAC those and
        ``alpha_lr``; DQN ``lr``."""
        p, m, r = self.config.population, self.config.mutation, self.config.run
        n, layers, history = p.population_size, p.max_layers, r.fitness_history
        self.n_ops = len(OPERATORS)
        self.arguments: dict[str, tuple] = operator_arguments(
            algorithm.learning_rates, algorithm(self.config, spec).mutation_cfg
        )
        """Each operator's arguments an argument action names, in bin order (bin ``b >= 1``: entry ``(b - 1) % n``)."""
        self.argument_bins = argument_bins(self.arguments)
        """How many values an action's argument takes with ``argument_actions`` (bin 0: SEARL's draw)."""
        self.operator_space = spaces.MultiDiscrete([self.n_ops] * n)
        """One operator code per slot: the action space without ``argument_actions`` (what an operator-only
        controller names; its arguments are then SEARL's draws)."""
        if r.argument_actions:
            self.action_space = spaces.MultiDiscrete([self.n_ops, self.argument_bins] * n)
        else:
            self.action_space = self.operator_space

        def box(low: float, high: float, shape: tuple[int, ...]) -> spaces.Box:
            return spaces.Box(low=np.float32(low), high=np.float32(high), shape=shape, dtype=np.float32)

        lr_low, lr_high = math.log10(m.lr_min), math.log10(m.lr_max)
        self.observation_space = spaces.Dict(
            {
                "fitness": box(-FITNESS_CLIP, FITNESS_CLIP, (n, history)),
                "fitness_rank": box(0.0, 1.0, (n,)),
                **{name: box(lr_low, lr_high, (n,)) for name in self.learning_rates},
                "num_layers": box(1, layers, (n,)),
                "layer_sizes": box(0, p.max_units, (n, layers)),
                "activation": box(0, len(ACTIVATIONS) - 1, (n, 3)),
                "age": box(0, AGE_CLIP, (n,)),
                "last_operator": box(-1, self.n_ops - 1, (n,)),
                "saturation": box(0.0, 1.0, (n,)),
                "generation": box(0, GENERATION_CLIP, (1,)),
                "budget_spent": box(0, 1, (1,)),
                "replay_fill": box(0, 1, (1,)),
                **(self._cnn_spaces(box) if self.pixels else {}),
            }
        )
        self.searl: SEARL | None = None
        self.last_timings: dict[str, float] = {}
        self._best: float = float("nan")
        self._mean: float = float("nan")
        self._terminated = False
        self.checkpoint_extra: dict | None = None

    def _cnn_spaces(self, box) -> dict[str, spaces.Box]:
        """A pixel task's extra observation keys: each member's torso, zero-padded to ``max_conv_layers``."""
        p = self.config.population
        n, depth = p.population_size, p.max_conv_layers
        return {
            "cnn_layers": box(1, depth, (n,)),
            "cnn_channels": box(0, p.max_channels, (n, depth)),
            "cnn_kernels": box(0, 8, (n, depth)),
            "cnn_strides": box(0, 8, (n, depth)),
        }

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a new meta-episode: a fresh population, evaluated once and selected (see Starting State).

        :param seed: seeds ``self.np_random``, from which every RNG of the run is spawned.
        :param options: ``{"task": id}`` runs this meta-episode on ``id``; no other option exists.
        :return: the observation and the info of the start population.
        :raises ValueError: an unknown option, or a budget the start evaluation alone spends.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task"}
        if unknown:
            raise ValueError(f"invalid reset options {sorted(unknown)}: the only option is 'task'")
        pool = self.config.run.task_pool
        task = self.config.run.task
        if pool:
            task = pool[int(self.np_random.integers(len(pool)))]
        task = options.get("task", task)
        run_seed = int(self.np_random.integers(2**63 - 1))
        if self.searl is not None:
            self.searl.close()
            self.searl = None
        cfg = self._config_for(task)
        self.searl = SEARL(cfg, seed=run_seed)
        result = self.searl.start()
        if self.searl.interactions >= cfg.run.budget:
            spent = self.searl.interactions
            self.close()
            rule = budget_rule(f"{spent}: every member plays at least one full episode of {cfg.run.task}")
            raise ValueError(f"invalid budget={cfg.run.budget!r}: must be {rule}")
        self._terminated = False
        self._best, self._mean = self._best_and_mean(result)
        self.last_timings = dict(result.timings)
        return self._observation(), self._info(result)

    def _config_for(self, task: str) -> SEARLConfig:
        """This env's config with ``task`` as the inner task (the same object when it already is)."""
        return self.config if task == self.config.run.task else SEARLConfig.from_kwargs(self.config, task=task)

    @property
    def terminated(self) -> bool:
        """Whether this meta-episode has terminated (its interaction budget is spent)."""
        return self._terminated

    @property
    def trainer_backend(self) -> str:
        """The training backend that runs: ``"sequential"``, ``"stacked"`` or ``"fused"`` (``trainer="auto"`` resolved)."""
        return self.config.run.trainer

    def current_observation(self) -> dict[str, np.ndarray]:
        """The observation of the current population (what the last reset/step returned)."""
        if self.searl is None:
            raise RuntimeError("call reset() first")
        return self._observation()

    @property
    def task(self) -> str:
        """The inner task of the current meta-episode (``config.run.task`` before the first reset)."""
        return self.searl.cfg.run.task if self.searl is not None else self.config.run.task

    def step(self, action):
        """Run one SEARL generation: mutate every slot with its operator, train, evaluate, select.

        :param action: one operator code (0-4, see Action Space) per population slot.
        :return: ``(observation, reward, terminated, truncated, info)``.
        :raises RuntimeError: before :meth:`reset`, or after the meta-episode terminated.
        :raises ValueError: an action outside the action space.
        """
        codes = self.start_step(action)
        return self.finish_step(self.searl.generation(codes))

    def start_step(self, action) -> np.ndarray:
        """The first half of :meth:`step`: the checks, and ``action`` as one operator code per slot.

        :param action: as :meth:`step` takes it.
        :return: the operator codes, one per slot.
        """
        if self.searl is None:
            raise RuntimeError("call reset() before step()")
        if self._terminated:
            raise RuntimeError("the interaction budget is spent (terminated=True); call reset() to start a new run")
        return self._check_action(action)

    def finish_step(self, result: GenerationResult):
        """The second half of :meth:`step`: the generation's ``result`` as Gymnasium's step tuple.

        :param result: what :meth:`SEARL.generation <autorl_gym.searl.SEARL.generation>` returned for the codes of
            :meth:`start_step`.
        """
        best, mean = self._best_and_mean(result)
        reward = self._reward(best, mean)
        self._best, self._mean = best, mean
        self._terminated = self.searl.interactions >= self.config.run.budget
        self.last_timings = dict(result.timings)
        return self._observation(), reward, self._terminated, False, self._info(result)

    def fail_step(self, error: Exception):
        """The step tuple of a generation that raised (``error``, e.g. every member's task failed at once): the
        meta-episode ends here (``terminated``; a step raises until :meth:`reset`), reward 0, ``info["error"]``
        the error's text (bounded) and no ``records``. The vector env ends such a run alone.

        :param error: what the generation raised.
        """
        self._terminated = True
        info = {**self._info(GenerationResult([], [], 0)), "error": bounded(f"{type(error).__name__}: {error}")}
        return self._observation(), 0.0, True, False, info

    # --------------------------------------------------------- checkpoints
    def save(self, path: str | os.PathLike, include_replay: bool = True, extra: dict | None = None) -> Path:
        """Write a checkpoint of the whole run to ``path`` (atomically; safe to load).

        It holds the config, every member (weights, shapes, activations,
        learning rates, lineage, fitness history), the generation and
        interaction counters, every RNG state (this env's ``np_random`` and
        the run's generators), and, unless ``include_replay=False``, the
        filled part of the shared replay. ``extra`` (plain data, e.g. a
        controller's state) is stored alongside and comes back as
        ``env.checkpoint_extra`` after :meth:`load`.

        :param path: the checkpoint file to write.
        :param include_replay: whether to store the replay's filled part (without it a resumed run starts with an
            empty replay).
        :param extra: plain data stored beside the run.
        :return: the written path.
        """
        payload = {
            "config": self.config.to_dict(),
            "np_random": self.np_random.bit_generator.state,
            "best": self._best,
            "mean": self._mean,
            "terminated": self._terminated,
            "trainer_backend": self.trainer_backend,
            "searl": None if self.searl is None else self.searl.state(include_replay),
            "task": self.task,
            "extra": extra,
        }
        return save_checkpoint(path, payload)

    #: settings that may differ between a checkpoint and the run that continues it
    RESUMABLE_OVERRIDES = (
        "budget",
        "device",
        "cuda_graphs",
        "tf32",
        "torch_threads",
        "trainer",
        "evaluator",
        "executor",
        "num_workers",
        "ray_address",
    )

    @classmethod
    def load(cls, path: str | os.PathLike, allow_imports: bool = False, **overrides: Any) -> SEARLEnv:
        """Rebuild the env saved by :meth:`save`; stepping it continues the same run.

        ``overrides`` may change only :attr:`RESUMABLE_OVERRIDES` (e.g. a larger
        ``budget`` to run longer); any other setting must match the checkpoint.
        Loading runs no code: a checkpoint is plain data (``torch.load(weights_only=True)``),
        and a task id of the form ``module:Env`` in it, which Gymnasium would import, is
        refused unless ``allow_imports=True`` (only for checkpoints you trust). Every count
        and shape is checked against the checkpoint's config and the task before anything
        is allocated.

        :param path: a checkpoint written by :meth:`save`.
        :param allow_imports: let a ``module:Env`` task id of the checkpoint import its module.
        :param overrides: settings of :attr:`RESUMABLE_OVERRIDES` to change for the rest of the run.
        :raises CheckpointError: the file is missing, corrupted, unsafe, malformed or not a checkpoint.
        :raises ValueError: an override that would change the run, or is itself invalid.
        """
        data = load_checkpoint(path)
        bad = sorted(set(overrides) - set(cls.RESUMABLE_OVERRIDES))
        if bad:
            raise ValueError(
                f"cannot change {bad} when resuming a checkpoint (the run would no longer be the same run); "
                f"allowed overrides: {list(cls.RESUMABLE_OVERRIDES)}"
            )
        try:
            config = cls._checkpoint_config(data, allow_imports)
        except ImportRefusedError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {str(path)!r} has an unusable config: {bounded(f'{type(exc).__name__}: {exc}')}"
            ) from exc
        try:
            env = cls(SEARLConfig.from_kwargs(config, **overrides))
        except ValueError as exc:  # the user's override (ValueError, as documented), or the checkpoint's own config
            if overrides and cls._builds(config):
                raise
            raise CheckpointError(
                f"checkpoint {str(path)!r} has a config that cannot run here: {bounded(str(exc))} (a resume may "
                f"override {', '.join(cls.RESUMABLE_OVERRIDES)})"
            ) from exc
        try:
            env._restore(data, path)
        except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            env.close()
            raise CheckpointError(
                f"checkpoint {str(path)!r} is malformed: {bounded(f'{type(exc).__name__}: {exc}')}"
            ) from exc
        return env

    @classmethod
    def _builds(cls, config: SEARLConfig) -> bool:
        """Whether an env of ``config`` can be made here (its device, sizes and backends)."""
        try:
            cls(config).close()
        except ValueError:
            return False
        return True

    @staticmethod
    def _checkpoint_config(data: dict[str, Any], allow_imports: bool) -> SEARLConfig:
        cfg = SEARLConfig.from_dict(data["config"])
        try:
            refuse_imports([cfg.run.task, *cfg.run.task_pool, data["task"]], "the checkpoint", allow_imports)
        except ValueError as exc:
            raise ImportRefusedError(str(exc)) from None
        return cfg

    def _restore(self, data: dict[str, Any], path) -> None:
        saved = data.get("trainer_backend")
        if saved is not None and saved != self.trainer_backend:
            logger.warning(
                "checkpoint %s was trained with trainer %r, this run continues with %r: the results differ "
                "from an uninterrupted run by float rounding",
                path,
                saved,
                self.trainer_backend,
            )
        self.np_random.bit_generator.state = data["np_random"]
        self._best, self._mean, self._terminated = data["best"], data["mean"], bool(data["terminated"])
        if data["searl"] is not None:
            self.searl = SEARL(self._config_for(data["task"]), seed=0)  # every RNG is overwritten from the checkpoint
            self.searl.load_state(data["searl"])
            self._terminated = self.searl.interactions >= self.config.run.budget
        self.checkpoint_extra = data["extra"]

    def close(self) -> None:
        if self.searl is not None:
            self.searl.close()
            self.searl = None

    # -------------------------------------------------------------- helpers
    def _check_action(self, action) -> np.ndarray:
        n = self.config.population.population_size
        pairs = self.config.run.argument_actions
        arr = np.asarray(action)
        if arr.shape != self.action_space.shape:
            what = "an operator code and an argument bin per slot" if pairs else "one operator code per slot"
            raise ValueError(
                f"invalid action shape {arr.shape} for {shown(action)}: must be {self.action_space.shape}, {what}"
            )
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise ValueError(
                f"invalid action {shown(arr.tolist())}: operator codes must be finite integers, not inf or nan"
            )
        if not (
            np.issubdtype(arr.dtype, np.integer)
            or (np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr)))
        ):
            raise ValueError(f"invalid action {shown(action)} of dtype {arr.dtype}: operator codes must be integers")
        arr = arr.astype(np.int64)
        codes = arr[0::2] if pairs else arr
        bad = codes[(codes < 0) | (codes >= self.n_ops)]
        if bad.size:
            raise ValueError(
                f"invalid operator code(s) {shown(bad.tolist())} in action {shown(arr.tolist())}: each must be in "
                f"0..{self.n_ops - 1} "
                f"({', '.join(f'{i} {name}' for i, name in enumerate(OPERATORS))})"
            )
        if not pairs:
            return arr
        bins = arr[1::2]
        bad = bins[(bins < 0) | (bins >= self.argument_bins)]
        if bad.size:
            raise ValueError(
                f"invalid argument bin(s) {shown(bad.tolist())} in action {shown(arr.tolist())}: each must be in "
                f"0..{self.argument_bins - 1} (0: SEARL's random draw)"
            )
        return arr.reshape(n, 2)

    @staticmethod
    def _best_and_mean(result: GenerationResult) -> tuple[float, float]:
        best, mean, _median = fitness_summary(result.records)
        return best, mean

    def _reward(self, best: float, mean: float) -> float:
        kind = self.config.run.reward
        if kind == "best":
            value = best
        elif kind == "mean_improvement":
            value = mean - self._mean
        else:
            value = best - self._best
        return float(value) if math.isfinite(value) else 0.0

    def _observation(self) -> dict[str, np.ndarray]:
        searl = self.searl
        assert searl is not None
        p, r = self.config.population, self.config.run
        n, layers, history = p.population_size, p.max_layers, r.fitness_history
        fitness = np.zeros((n, history), dtype=np.float64)
        for slot, member in enumerate(searl.population):
            past = member.fitness_history[::-1][:history]
            past = past + [past[-1]] * (history - len(past))
            fitness[slot] = past
        fitness = np.nan_to_num(fitness, nan=-np.inf)
        current = fitness[:, 0]
        order = np.argsort(np.argsort(current, kind="stable"), kind="stable")
        rank = order / max(n - 1, 1)
        sizes = np.zeros((n, layers), dtype=np.float32)
        for slot, member in enumerate(searl.population):
            hs = member.agent.hidden_sizes
            sizes[slot, : len(hs)] = hs
        agents = [m.agent for m in searl.population]
        obs = {
            "fitness": np.clip(symlog(fitness), -FITNESS_CLIP, FITNESS_CLIP),
            "fitness_rank": rank,
            **{name: np.log10([getattr(a, name) for a in agents]) for name in self.learning_rates},
            "num_layers": np.array([len(a.hidden_sizes) for a in agents]),
            "layer_sizes": sizes,
            "activation": np.array([activation_ids(a) for a in agents]),
            "age": np.clip([m.age for m in searl.population], 0, AGE_CLIP),
            "last_operator": np.array([m.last_operator for m in searl.population]),
            "saturation": np.array([m.saturation for m in searl.population]),
            "generation": np.array([min(searl.generation_count, GENERATION_CLIP)]),
            "budget_spent": np.array([min(searl.interactions / r.budget, 1.0)]),
            "replay_fill": np.array([searl.replay_fill]),
        }
        if self.pixels:
            depth = p.max_conv_layers
            torsos = [a.torso for a in agents]
            obs["cnn_layers"] = np.array([len(t.channels) for t in torsos])
            for key in ("channels", "kernels", "strides"):
                rows = np.zeros((n, depth))
                for slot, torso in enumerate(torsos):
                    values = getattr(torso, key)
                    rows[slot, : len(values)] = values
                obs[f"cnn_{key}"] = rows
        return {k: np.asarray(v, dtype=np.float32) for k, v in obs.items()}

    def _info(self, result: GenerationResult) -> dict[str, Any]:
        searl = self.searl
        assert searl is not None
        return {
            "interactions": int(searl.interactions),
            "best_fitness": float(self._best),
            "generation": int(searl.generation_count),
            "records": result.records,
            "selected": list(result.selected),
        }
