"""The values every setting may take and the bounds of its sizes: the names the configuration, its checks and
the registries share (:mod:`autorl_gym.config` re-exports them)."""

from __future__ import annotations

from typing import Any

from autorl_gym.coercion import shown

ACTIVATIONS: tuple[str, ...] = ("relu", "elu", "tanh")
OPERATORS: tuple[str, ...] = ("noop", "gaussian", "activation", "architecture", "hyperparameter")
"""Mutation operator names; the index is the meta-env's action value."""
REWARDS: tuple[str, ...] = ("improvement", "best", "mean_improvement")
TRAINERS: tuple[str, ...] = ("auto", "sequential", "stacked", "fused")
"""The values of ``RunConfig.trainer``: ``"auto"`` and every backend an algorithm may offer."""
EVALUATORS: tuple[str, ...] = ("lockstep", "sequential")
EXECUTORS: tuple[str, ...] = ("serial", "ray")
"""The values of ``RunConfig.executor``."""
RAY_MISSING = "executor='ray' needs ray: pip install 'autorl-gym[ray]'"
RENAMED_VALUES: dict[tuple[str, str], str] = {("evaluator", "batched"): "lockstep", ("method", "td3"): "single"}
"""Values a setting no longer takes, each with its new name (refused with one error that names it)."""
NEW_LAYER_INITS: tuple[str, ...] = ("fresh", "identity")
INIT_HYPERPARAMETERS: tuple[str, ...] = ("fixed", "random")
SELECTIONS: tuple[str, ...] = ("tournament", "truncation")
TRAIN_FRAMES: tuple[str, ...] = ("population", "member")
METHODS: tuple[str, ...] = ("searl", "pbt", "random-search", "tpe", "single")
"""The HPO methods of ``autorl-gym run --method`` (the paper's comparisons)."""
EXPLORE_OPERATORS: tuple[str, ...] = ("activation", "architecture", "hyperparameter")
"""What modified PBT's explore step draws from: SEARL's operators without weight noise (and without noop)."""
METHOD_PRESETS: dict[str, dict] = {
    "searl": {},
    "pbt": {
        "shared_replay": False,
        "selection": "truncation",
        "init_hyperparameters": "random",
        "controller": "pbt",
        "operators": EXPLORE_OPERATORS,
        "train_frames": "member",
        "train_fraction": 1.0,
        "min_eval_steps": 1000,
    },
    "random-search": {
        "population_size": 1,
        "controller": "noop",
        "train_fraction": 1.0,
        "test_every": 10,
        "checkpoint_every": 10,
    },
    "tpe": {
        "population_size": 1,
        "controller": "noop",
        "train_fraction": 1.0,
        "test_every": 10,
        "checkpoint_every": 10,
    },
    "single": {
        "population_size": 1,
        "controller": "noop",
        "train_fraction": 1.0,
        "test_every": 10,
        "checkpoint_every": 10,
    },
}
"""The settings each method brings (flat field names). Setting ``method`` applies its preset to every setting
that is not given in the same place (the same ``from_kwargs`` call, the same YAML file); what is given wins."""

# Bounds on sizes that pass every other check but cannot run (a population of 10^7 builds 10^7 task copies
# before anything fails; 10^8 units allocate gigabytes): far above the paper's 20 members and 500 units.
# A population is bounded lower than by memory alone: every member is built and plays its first evaluation
# before the budget can refuse a start evaluation that overspends it, so the cap bounds that wasted work too.
MAX_POPULATION = 1_000
MAX_LAYERS = 64
MAX_UNITS = 65_536
MAX_THREADS = 4096
MAX_N_STEP = 1_000  # Rainbow uses 3; the n-step loop runs n times over every rollout
MAX_FITNESS_HISTORY = 1_000  # observation columns per member
MAX_ATOMS = 10_000  # C51 uses 51; outputs per action
MAX_BATCH = 1_000_000  # transitions per gradient step
MAX_DIM = 2**31 - 1
"""A saved network's input or output width is bounded by memory (its estimate), not by ``MAX_UNITS``: a task's
observation, or a pixel torso's features, may be wider than any hidden layer."""
VERBOSITIES: tuple[str, ...] = ("quiet", "normal", "verbose")


def renamed(name: str, value: Any, allowed: Any) -> str:
    """The error for ``name=value`` outside ``allowed``, naming the new value where ``value`` was renamed."""
    new = RENAMED_VALUES.get((name, value)) if isinstance(value, str) else None
    hint = f" ({value!r} is now called {new!r})" if new else ""
    return f"invalid {name}={shown(value)}: must be one of {list(allowed)}{hint}"
