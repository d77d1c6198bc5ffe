"""Typed settings for a SEARL run, one dataclass per concern.

``SEARLConfig`` holds the core sections and one section per registered algorithm:

* :class:`RunConfig` - the task, the interaction budget and the loop's schedule;
* :class:`PopulationConfig` - population size, selection and the start individual;
* :class:`MutationConfig` - the mutation operators and their constants;
* each algorithm's own settings (``td3``, ``dqn``, ``sac``, ``ddpg``: the ``settings`` class of its
  :class:`~autorl_gym.algorithms.base.Algorithm`, defined in its folder under :mod:`autorl_gym.algorithms`);
* :class:`ExperimentConfig` - seed, controller and run directory of a whole run (CLI).

Every field name is unique across the sections, so a flat keyword
(``SEARLConfig.from_kwargs(task="Hopper-v5", population_size=10)``) names
exactly one field. Defaults are the paper's TD3 configuration (appendix F).
All validation lives in :meth:`SEARLConfig.validate`, so every bad value gets
one clear ``ValueError``/``TypeError`` naming the field, the value and what is
allowed. The configuration reference and the CLI's options are generated from these classes and their field
docstrings.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from autorl_gym.choices import (  # noqa: F401 - re-exported: the configuration's names and bounds
    ACTIVATIONS,
    EVALUATORS,
    EXECUTORS,
    EXPLORE_OPERATORS,
    INIT_HYPERPARAMETERS,
    MAX_ATOMS,
    MAX_BATCH,
    MAX_DIM,
    MAX_FITNESS_HISTORY,
    MAX_LAYERS,
    MAX_N_STEP,
    MAX_POPULATION,
    MAX_THREADS,
    MAX_UNITS,
    METHOD_PRESETS,
    METHODS,
    NEW_LAYER_INITS,
    OPERATORS,
    RAY_MISSING,
    RENAMED_VALUES,
    REWARDS,
    SELECTIONS,
    TRAIN_FRAMES,
    TRAINERS,
    VERBOSITIES,
    renamed,
)
from autorl_gym.coercion import MAX_CONFIG_BYTES, coerce, load_yaml, read_config_text, shown, suggest


@dataclass
class RunConfig:
    """The task, the interaction budget and the schedule of one generation."""

    task: str = "Pendulum-v1"
    """Gymnasium id of the inner task (continuous actions for TD3), e.g. ``"HalfCheetah-v5"``."""
    task_pool: tuple[str, ...] = ()
    """If non-empty, every ``reset()`` draws its inner task uniformly from these ids (meta-training across tasks);
    ``reset(options={"task": id})`` overrides both."""
    budget: int = 2_000_000
    """Total environment interactions of the whole run (all members counted), in whole generations: the run (the
    meta-episode) ends with the generation in which the budget is spent, so the last one may overshoot it by up to
    one generation's interactions (every member plays whole episodes)."""
    min_eval_steps: int = 250
    """Each member acts for at least this many steps and at least one full episode per evaluation."""
    exploration_noise: float = 0.1
    """Std of the Gaussian action noise during evaluation, relative to half the action range."""
    random_warmup: bool = True
    """Act uniformly at random in the first evaluation, as the original code (fills the replay with random data;
    the start population's fitness is then the random policy's); false: the untrained actors with noise."""
    train_fraction: float = 0.5
    """j: each member trains ``max(min_train_steps, j * F)`` steps, where F is given by ``train_frames``."""
    train_frames: str = "population"
    """F of ``train_fraction``: ``"population"`` (the frames the whole population collected this generation: SEARL)
    or ``"member"`` (a member's own share, the population's frames / N: with j = 1 one update per own interaction,
    as TD3 alone, random search and PBT)."""
    reset_learner: bool = True
    """Re-create every member's target networks and Adam optimisers at the start of each training phase (SEARL's
    rule, the paper's and the original code's: a mutation may have changed the networks). False: keep them from
    phase to phase, as TD3 or DQN alone do (checkpointed with the member; a mutation other than ``noop`` or
    ``hyperparameter`` re-creates them); needs the ``sequential`` trainer (``auto`` picks it)."""
    shared_replay: bool = True
    """One replay memory for the whole population (SEARL). False: each member keeps its own, filled only with its
    lineage's transitions, and a copy made by selection inherits a copy of its parent's (PBT; the paper's key
    ablation)."""
    min_train_steps: int = 250
    """Lower bound on a member's gradient steps per training phase."""
    replay_capacity: int = 1_000_000
    """Capacity (transitions) of the shared replay memory; at least the batch size of the run's algorithm
    (``batch_size``, ``sac_batch_size`` or ``dqn_batch_size``)."""
    algorithm: str = "auto"
    """The inner algorithm: ``"td3"`` (a ``Box`` action space), ``"sac"`` (a ``Box`` one), ``"dqn"`` (a ``Discrete``
    one) or ``"auto"`` (chosen by the task's action space: TD3 or DQN; resolved once when the run starts, and the
    resolved name is recorded)."""
    trainer: str = "auto"
    """Training backend: ``"auto"`` (``"fused"`` on a CPU with a C++ compiler, else ``"stacked"``; resolved once when
    the run starts, and the resolved name is recorded), ``"sequential"`` (the readable reference, one member after
    another), ``"stacked"`` (members of one depth in one autograd computation; the GPU path) or ``"fused"`` (the
    stacked update with hand-written gradients and C kernels; CPU only, built once per machine). Same results up
    to float rounding. For DQN, ``"stacked"`` stacks same-depth MLP members and ``"auto"`` picks it from 20 members on
    (pixel members and smaller populations: ``"sequential"``; measured: docs/speed.md, "DQN training"); ``"fused"`` is
    refused."""
    keep_freed_memory: bool = False
    """Ask glibc's allocator (process-wide) to keep freed blocks for reuse: a ``stacked`` training phase spends a large
    share of its time in page faults without it (docs/speed.md, "Memory allocator")."""
    evaluator: str = "lockstep"
    """Evaluation backend: ``"lockstep"`` (members step their tasks in lockstep, one stacked actor pass per step,
    where the algorithm allows it: TD3) or ``"sequential"`` (member by member)."""
    reward: str = "improvement"
    """Meta-reward: ``"improvement"`` (change of the best fitness), ``"best"`` (best fitness), ``"mean_improvement"``
    (change of the mean fitness)."""
    fitness_history: int = 4
    """How many past fitness values of each slot's lineage the observation shows."""
    argument_actions: bool = False
    """The meta-env's action names each slot's operator and its argument: ``MultiDiscrete([5, A] * N)``, slot ``i``
    being ``(action[2i], action[2i + 1])``; argument bin 0 keeps SEARL's random draw, bin ``b >= 1`` names the
    operator's argument ``(b - 1) % n`` (which rate and factor, layer or how many nodes, which activation, the
    gaussian strength: the env's manual). Off: one operator code per slot, SEARL's argument always drawn."""
    device: str = "cpu"
    """Torch device for networks and training (``"cpu"``, ``"cuda"``, ``"cuda:1"``...)."""
    cuda_graphs: bool = True
    """On a CUDA device with ``trainer="stacked"``: replay each TD3 update as a captured CUDA graph (one launch
    instead of hundreds; the same numbers). Falls back to eager updates, with one log line, where it cannot run."""
    tf32: bool = False
    """On a CUDA device: the training phase's matmuls and convolutions (every backend, TD3 and DQN) in TF32 (a 10-bit
    mantissa: faster on Ampere and later, about 1e-3 relative error instead of FP32's rounding). Off: plain FP32."""
    torch_threads: int | None = None
    """``torch.set_num_threads`` when a run starts (process-wide). ``None``: the cores the machine's load leaves free
    when the process's first run starts, at most torch's default (one on a busy machine, where more threads make
    small networks many times slower; measured: docs/speed.md, "Threads")."""
    executor: str = "serial"
    """Where the evaluation and training phases run: ``"serial"`` (in this process) or ``"ray"`` (a fixed pool of
    ``num_workers`` Ray actors, each holding the slots ``slot % num_workers`` with their own task copies and a mirror
    of the replay; the ``ray`` extra). Phases run with explicit per-member seeds, so the executor never changes a
    result: bit for bit with ``trainer="sequential"`` and ``evaluator="sequential"``; the lockstep evaluator and the
    stacked trainers stack each worker's members only, equal up to float rounding. Ray workers run on the CPU with
    ``torch_threads`` threads each (``None``: 1)."""
    num_workers: int = 2
    """``executor="ray"``: the number of Ray worker actors (one CPU each); a worker that dies is replaced and its
    phase re-run."""
    ray_address: str | None = None
    """``executor="ray"``: the address of a running Ray cluster to join (``"auto"``, ``"ray://host:10001"``...);
    ``None`` starts a local Ray instance with ``num_workers`` CPUs for the run (stopped when the run closes)."""


@dataclass
class PopulationConfig:
    """Population size, selection, and the individual every member starts as."""

    population_size: int = 20
    """N: number of members (slots); at least 2 (1 for ``single`` and ``random-search``: one agent alone)."""
    tournament_size: int | None = None
    """k: members drawn (with replacement) per tournament, at most ``population_size``; ``None`` means 3 (the paper),
    or the population size if that is smaller."""
    mutate_elite: bool = True
    """Whether slot 0 (the elite) is mutated too (SEARL: yes). If not, the action for slot 0 is ignored and recorded as
    ``noop``."""
    hidden_sizes: tuple[int, ...] = (128,)
    """Start architecture: hidden layer sizes of actor and critics."""
    activation: str = "relu"
    """Start hidden activation, one of relu, elu, tanh."""
    layer_norm: bool = True
    """LayerNorm after each hidden linear layer (as the original code)."""
    actor_lr: float = 1e-3
    """Start Adam learning rate of the actor (DQN: of its Q-networks, its one learning rate ``lr``)."""
    critic_lr: float = 1e-3
    """Start Adam learning rate of the critics (TD3; DQN has none)."""
    max_layers: int = 3
    """Cap on the number of hidden layers."""
    max_units: int = 500
    """Cap on the units of one hidden layer."""
    cnn_channels: tuple[int, ...] = (32, 32)
    """Pixel tasks (DQN): start channels of each conv layer of the torso (the paper's [32, 32])."""
    cnn_kernels: tuple[int, ...] = (8, 4)
    """Pixel tasks: start kernel size of each conv layer, 3-5 (8 for the first; the paper's [8, 4])."""
    cnn_strides: tuple[int, ...] = (4, 2)
    """Pixel tasks: start stride of each conv layer, 1/2/4 with product 8 (the paper's [4, 2]; a new layer
    re-assigns them from the stride table of autorl_gym.cnn)."""
    max_conv_layers: int = 6
    """Pixel tasks: cap on the torso's conv layers (1-6)."""
    max_channels: int = 256
    """Pixel tasks: cap on a conv layer's channels."""
    init_hyperparameters: str = "fixed"
    """``"fixed"``: every member starts as ``hidden_sizes``, ``activation``, ``actor_lr``, ``critic_lr`` (the paper);
    ``"random"``: each member draws its own from the PBT space of the paper's appendix D/E (learning rates
    log-uniform in [1e-5, 5e-3], relu/tanh/elu, 1-2 layers of 128-384 units; within the caps)."""
    critic_output_scale: float = 0.1
    """The critics' output-layer weights and bias are multiplied by this at initialisation (small initial Q-values, as
    the original code); 1 keeps PyTorch's default init."""

    selection: str = "tournament"
    """``"tournament"`` (SEARL: the elite in slot 0, every other slot the winner of a tournament) or
    ``"truncation"`` (PBT: members ranked by fitness, the bottom ``truncation_fraction`` replaced by copies of
    members drawn from the top ``truncation_fraction``; the copies are the last slots)."""
    truncation_fraction: float = 0.2
    """The fraction of members that truncation selection replaces (and the top fraction it copies from), in
    (0, 0.5]; at least one member."""

    @property
    def tournament_k(self) -> int:
        """The tournament size in force (``tournament_size``, or its default)."""
        return self.tournament_size if self.tournament_size is not None else min(3, self.population_size)


@dataclass
class MutationConfig:
    """The mutation operators' constants (paper appendix A, ERL Algorithm 3)."""

    new_layer_prob: float = 0.2
    """Architecture operator: probability of adding a layer (else nodes are added)."""
    new_node_choices: tuple[int, ...] = (16, 32, 64)
    """Architecture operator: how many nodes may be added to a layer (drawn uniformly)."""
    new_layer_init: str = "fresh"
    """A new layer is ``"fresh"``ly initialised (paper) or ``"identity"`` (Net2Net: the function is kept for relu
    without LayerNorm)."""
    new_weight_scale: float = 0.01
    """Std of the init of weights that connect to newly added nodes (small, so the function changes little)."""
    gaussian_std: float = 0.1
    """Gaussian operator: noise std relative to each picked weight's magnitude."""
    gaussian_fraction: float = 0.1
    """Gaussian operator: at most this fraction of a picked weight matrix's entries is perturbed."""
    super_mutation_prob: float = 0.05
    """Gaussian operator: probability that a picked entry gets a super mutation (std 10 x |w|)."""
    super_mutation_std: float = 10.0
    """Gaussian operator: relative std of a super mutation."""
    reset_prob: float = 0.05
    """Gaussian operator: probability that a picked entry is reset to a fresh N(0, 1) value."""
    weight_clip: float = 1e6
    """Gaussian operator: mutated weights are clipped to +- this value."""
    lr_factors: tuple[float, ...] = (0.8, 1.2)
    """Hyperparameter operator: the learning rate is multiplied by one of these (drawn uniformly)."""
    lr_min: float = 1e-5
    """Lower clip of mutated learning rates."""
    lr_max: float = 5e-3
    """Upper clip of mutated learning rates."""


@dataclass
class ExperimentConfig:
    """How a whole run is driven and recorded (used by ``autorl-gym run``; the meta-env ignores it)."""

    method: str = "searl"
    """The HPO method (the paper's comparisons): ``"searl"``, ``"pbt"`` (modified PBT: own replays, truncation
    selection, explore by SEARL's operators), ``"random-search"`` (``trials`` configurations, each one agent
    trained alone), ``"tpe"`` (Optuna's TPE over the same space, poor trials stopped by its Hyperband pruner, every
    interaction counted; the ``tpe`` extra), ``"single"`` (one agent of this config trained alone: single TD3, SAC
    or DQN, the baseline). Setting it applies the method's preset
    (``METHOD_PRESETS``, see docs/methods.md); ``budget`` is always the whole method's."""
    trials: int = 20
    """Random search: configurations sampled from the paper's appendix-D space (DQN: appendix I's), each trained
    with ``budget / trials`` interactions. TPE: each trial has at most ``budget / trials`` (a pruned one less)."""
    seed: int = 0
    """Seed of the run: the meta-env's ``reset(seed=...)`` and the controller's generator."""
    controller: str = "uniform"
    """Mutation controller, a name of ``agents.CONTROLLERS``: ``"uniform"`` (SEARL), ``"pbt"`` (PBT's explore),
    ``"pb2"`` (PB2's explore; needs ``argument_actions``), the bandits, ``"learned"`` (the packaged learned
    controller, or a saved one: ``controller_path``), ``"ppo"`` (the packaged Stable-Baselines3 PPO controller: every
    operator's argument; needs ``argument_actions`` and the ``sb3`` extra), or an operator name for every slot."""
    operators: tuple[str, ...] = OPERATORS
    """The operators the ``uniform`` controller draws from: all five is SEARL; a subset is an ablation (e.g. ``noop,
    architecture,hyperparameter``: no gaussian and no activation mutations). For ``pbt`` and ``pb2``, what explore
    draws from (for ``pb2``, all five is its default: the copies take ``hyperparameter``)."""
    controller_path: str | None = None
    """Directory of a saved learned controller (``SlotPolicy``, ``SB3Policy`` or ``LearnedMutationPolicy``) for
    ``controller="learned"``; ``None``: the packaged one."""
    out: str | None = None
    """Run directory (config, CSV, lineage, checkpoints, the best agent). ``autorl-gym run`` without one makes a new
    one under ``runs/`` (named after the task, the method and the time); in the API ``None`` writes nothing."""
    checkpoint_every: int = 1
    """Write a checkpoint every this many generations (0: never)."""
    keep_checkpoints: int = 3
    """How many of the newest checkpoints to keep."""
    save_replay: bool = True
    """Store the shared replay in checkpoints (needed for an exact resume)."""
    test_episodes: int = 10
    """Noise-free episodes of fresh seeds on which the elite is validated (as the original code's 10): the CSV's
    ``elite_test_return``, and the best validated agent of the run is kept as ``best_agent.pt``. Not counted as
    interactions (as the paper); 0: off."""
    test_every: int = 1
    """Validate the elite every this many generations (and after the last); the test episodes cost wall time, not
    interactions."""
    tensorboard: bool = False
    """Also log to TensorBoard under ``out/tensorboard`` (the ``tensorboard`` extra): every column of
    ``progress.csv``, the elite's hyperparameters, and histograms of the population's."""
    wandb: bool = False
    """Also log to Weights & Biases (the ``wandb`` extra) what TensorBoard gets; ``WANDB_MODE=offline`` keeps the run
    in ``out/wandb`` to sync later."""
    verbosity: str = "normal"
    """``quiet`` (no progress bar), ``normal`` (progress bar), ``verbose`` (progress bar and a log line per
    generation)."""


def method_preset(method: Any) -> dict[str, Any]:
    """The flat settings ``method`` brings (``METHOD_PRESETS``); one ValueError for an unknown method."""
    if method not in METHODS:
        raise ValueError(renamed("method", method, METHODS))
    return dict(METHOD_PRESETS[method])


CORE_SECTIONS: dict[str, type] = {
    "run": RunConfig,
    "population": PopulationConfig,
    "mutation": MutationConfig,
}
"""The sections every run has; each registered algorithm with settings adds its own after them (``td3``,
``dqn``, ...: :class:`Sections`), and ``experiment`` comes last."""


class Sections(Mapping):
    """Section name -> its settings class, read from the algorithm registry each time (an algorithm registered
    later adds its section): :data:`CORE_SECTIONS`, each registered algorithm's ``settings`` under its name, then
    ``experiment``."""

    def _current(self) -> dict[str, type]:
        from autorl_gym.registry import get_algorithm, registered

        algorithms = {name: get_algorithm(name).settings for name in registered()}
        own = {name: settings for name, settings in algorithms.items() if settings is not None}
        return {**CORE_SECTIONS, **own, "experiment": ExperimentConfig}

    def __getitem__(self, name: str) -> type:
        return self._current()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._current())

    def __len__(self) -> int:
        return len(self._current())


SECTIONS: Mapping[str, type] = Sections()
"""Every section of a :class:`SEARLConfig`, in the order its YAML and the CLI's help list them."""


def algorithm_sections() -> dict[str, Any]:
    """A default instance of every registered algorithm's settings, by algorithm name."""
    return {name: klass() for name, klass in SECTIONS.items() if name not in (*CORE_SECTIONS, "experiment")}


@dataclass
class SEARLConfig:
    """All settings of one SEARL run: the core sections as attributes (``cfg.run``, ``cfg.population``,
    ``cfg.mutation``, ``cfg.experiment``) and each registered algorithm's section under its name (``cfg.td3``,
    ``cfg.dqn``, ``cfg.sac``, ``cfg.ddpg``; kept in :attr:`algorithm_sections`)."""

    run: RunConfig = field(default_factory=RunConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    mutation: MutationConfig = field(default_factory=MutationConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    algorithm_sections: dict[str, Any] = field(default_factory=algorithm_sections, repr=False)
    """Algorithm name -> its settings (an instance of the algorithm's ``settings`` class)."""

    def __getattr__(self, name: str) -> Any:
        sections = self.__dict__.get("algorithm_sections")  # not self.algorithm_sections: unpickling has none yet
        if sections is not None and name in sections:
            return sections[name]
        raise AttributeError(f"{type(self).__name__!r} has no section {name!r}")

    def section(self, name: str) -> Any:
        """The section called ``name`` (a core one or an algorithm's); one ``KeyError`` otherwise."""
        if name in ("run", "population", "mutation", "experiment"):
            return getattr(self, name)
        sections = self.algorithm_sections
        if name not in sections:  # registered after this config was made: its defaults
            if name not in SECTIONS:
                raise KeyError(name)
            sections[name] = SECTIONS[name]()
        return sections[name]

    # ------------------------------------------------------------------ build
    @classmethod
    def field_sections(cls) -> dict[str, str]:
        """Map every flat field name to the section that holds it."""
        return {f.name: section for section, klass in SECTIONS.items() for f in dataclasses.fields(klass)}

    @classmethod
    def from_kwargs(cls, config: SEARLConfig | dict | None = None, **kwargs: Any) -> SEARLConfig:
        """Build a validated config from an optional base and flat keyword overrides.

        :param config: a ``SEARLConfig``, a nested dict (as :meth:`to_dict` writes) or ``None`` for defaults.
        :param kwargs: flat field names (``task=``, ``population_size=``...), each overriding the base.
        :raises TypeError: an unknown keyword (the nearest valid one is suggested) or a value of the wrong type.
        :raises ValueError: a value out of its allowed range.
        """
        if config is None:
            cfg = cls()
        elif isinstance(config, SEARLConfig):
            cfg = cls.from_dict(config.to_dict())
        elif isinstance(config, dict):
            cfg = cls.from_dict(config)
        else:
            raise TypeError(f"config must be a SEARLConfig, a dict or None, got {type(config).__name__}")
        sections = cls.field_sections()
        if "method" in kwargs:  # the method's preset first, so that what is given with it wins
            kwargs = {**method_preset(kwargs["method"]), **kwargs}
        for key, value in kwargs.items():
            if key not in sections:
                raise TypeError(f"unknown setting {key!r}{suggest(key, sections)}")
            setattr(cfg.section(sections[key]), key, coerce(SECTIONS[sections[key]], key, value))
        cfg.validate()
        return cfg

    @classmethod
    def from_dict(cls, data: dict) -> SEARLConfig:
        """Build from a nested dict ``{"run": {...}, "population": {...}, ...}``; unknown keys are rejected."""
        if not isinstance(data, dict):
            raise TypeError(f"config must be a mapping of sections, got {type(data).__name__}")
        cfg = cls()
        method = data.get("experiment", {}).get("method") if isinstance(data.get("experiment"), dict) else None
        if method is not None:  # the preset fills what is not said
            given = {k for values in data.values() if isinstance(values, dict) for k in values}
            sections = cls.field_sections()
            for key, value in method_preset(method).items():
                if key not in given:
                    setattr(cfg.section(sections[key]), key, value)
        for section, values in data.items():
            if section not in SECTIONS:
                raise TypeError(f"unknown config section {section!r}{suggest(section, SECTIONS)}")
            if not isinstance(values, dict):
                raise TypeError(f"config section {section!r} must be a mapping, got {type(values).__name__}")
            klass = SECTIONS[section]
            names = {f.name for f in dataclasses.fields(klass)}
            for key, value in values.items():
                if key not in names:
                    raise TypeError(f"unknown setting {section}.{key}{suggest(key, names)}")
                setattr(cfg.section(section), key, coerce(klass, key, value))
        cfg.validate()
        return cfg

    def to_dict(self) -> dict:
        """Nested plain-Python dict (tuples become lists), suitable for YAML/JSON."""

        def plain(v: Any) -> Any:
            return list(v) if isinstance(v, tuple) else v

        return {s: {k: plain(v) for k, v in dataclasses.asdict(self.section(s)).items()} for s in SECTIONS}

    def to_yaml(self, path: str | None = None) -> str:
        """The config as YAML text (written to ``path`` if given); :meth:`from_yaml` reads it back exactly."""
        import yaml

        text = yaml.safe_dump(self.to_dict(), sort_keys=False)
        if path is not None:
            from autorl_gym.checkpoint import atomic_write

            atomic_write(path, lambda f: f.write(text.encode()))
        return text

    @classmethod
    def from_yaml(cls, source: str) -> SEARLConfig:
        """Read a config from a YAML file path, or from YAML text if ``source`` contains a newline."""
        if "\n" in source:
            text, where = source, "config text"
        else:
            where = f"config file {shown(source)}"
            text = read_config_text(source, where)  # bounded, a regular file only
        if len(text) > MAX_CONFIG_BYTES:
            raise ValueError(f"{where} is larger than {MAX_CONFIG_BYTES:,} bytes; a config is a few kB")
        data = load_yaml(text, where)
        if not isinstance(data, dict) or not data:
            raise ValueError(f"{where} must be a mapping of sections (run:, population:, ...), got {shown(data)}")
        return cls.from_dict(data)

    # --------------------------------------------------------------- validate
    def validate(self) -> None:
        """Check every range; raise one clear error naming the field and value (:mod:`autorl_gym.validation`)."""
        from autorl_gym.validation import validate_config

        validate_config(self)
