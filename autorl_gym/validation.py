"""The rules every config must meet: one clear error naming the field, the value and what is allowed."""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING

from autorl_gym.choices import (
    ACTIVATIONS,
    EVALUATORS,
    EXECUTORS,
    INIT_HYPERPARAMETERS,
    MAX_FITNESS_HISTORY,
    MAX_LAYERS,
    MAX_POPULATION,
    MAX_THREADS,
    MAX_UNITS,
    METHODS,
    NEW_LAYER_INITS,
    OPERATORS,
    RAY_MISSING,
    REWARDS,
    SELECTIONS,
    TRAIN_FRAMES,
    TRAINERS,
    VERBOSITIES,
    renamed,
)
from autorl_gym.coercion import check, closest
from autorl_gym.registry import algorithm_names, get_algorithm

if TYPE_CHECKING:
    from autorl_gym.config import SEARLConfig


def validate_config(cfg: SEARLConfig) -> None:
    """Check every range of ``cfg``; raise one ``ValueError`` naming the first bad field and its value."""
    r, p, m = cfg.run, cfg.population, cfg.mutation
    check(isinstance(r.task, str) and r.task != "", "task", r.task, "a non-empty Gymnasium id")
    check(r.budget > 0, "budget", r.budget, "a positive number of interactions")
    check(r.min_eval_steps >= 1, "min_eval_steps", r.min_eval_steps, ">= 1")
    check(r.exploration_noise >= 0, "exploration_noise", r.exploration_noise, ">= 0")
    check(r.train_fraction >= 0, "train_fraction", r.train_fraction, ">= 0")
    check(r.min_train_steps >= 0, "min_train_steps", r.min_train_steps, ">= 0")
    check(r.trainer in TRAINERS, "trainer", r.trainer, f"one of {TRAINERS}")
    if r.evaluator not in EVALUATORS:
        raise ValueError(renamed("evaluator", r.evaluator, EVALUATORS))
    check(r.reward in REWARDS, "reward", r.reward, f"one of {REWARDS}")
    threads_ok = r.torch_threads is None or 1 <= r.torch_threads <= MAX_THREADS
    check(threads_ok, "torch_threads", r.torch_threads, f"None or 1 to {MAX_THREADS}")
    check(1 <= r.fitness_history <= MAX_FITNESS_HISTORY, "fitness_history", r.fitness_history,
          f"1 to {MAX_FITNESS_HISTORY:,}")  # fmt: skip
    check(r.executor in EXECUTORS, "executor", r.executor, f"one of {EXECUTORS}")
    check(1 <= r.num_workers <= MAX_POPULATION, "num_workers", r.num_workers, f"1 to {MAX_POPULATION}")
    address_ok = r.ray_address is None or (isinstance(r.ray_address, str) and r.ray_address.strip() != "")
    check(address_ok, "ray_address", r.ray_address, "None (a local Ray instance) or a Ray cluster address")
    if r.executor == "ray":
        check(r.device == "cpu", "device", r.device, "'cpu' with executor='ray' (its workers train on the CPU)")
        if importlib.util.find_spec("ray") is None:
            raise ValueError(RAY_MISSING)
    from autorl_gym.cnn import check_layers

    try:
        check_layers(p.cnn_channels, p.cnn_kernels, p.cnn_strides, p.max_conv_layers, p.max_channels)
    except ValueError as exc:  # name the config fields
        raise ValueError(f"{exc} (the pixel torso's cnn_channels, cnn_kernels, cnn_strides, max_conv_layers)") from None
    names = algorithm_names()
    check(r.algorithm in names, "algorithm", r.algorithm, f"one of {names}")
    e = cfg.experiment
    check(e.method in METHODS, "method", e.method, f"one of {list(METHODS)}")
    alone = e.method in ("single", "random-search", "tpe")  # one agent trained alone, with fixed hyperparameters
    if alone:
        check(p.population_size == 1, "population_size", p.population_size, f"1 for method={e.method!r} (one agent)")
        check(e.controller == "noop", "controller", e.controller, f"'noop' for method={e.method!r} (fixed settings)")
    else:
        check(2 <= p.population_size <= MAX_POPULATION, "population_size", p.population_size, f"2 to {MAX_POPULATION}")
    check(1 <= e.trials <= MAX_POPULATION, "trials", e.trials, f"1 to {MAX_POPULATION}")
    check(p.selection in SELECTIONS, "selection", p.selection, f"one of {SELECTIONS}")
    check(0 < p.truncation_fraction <= 0.5, "truncation_fraction", p.truncation_fraction, "in (0, 0.5]")
    check(r.train_frames in TRAIN_FRAMES, "train_frames", r.train_frames, f"one of {TRAIN_FRAMES}")
    check(
        p.tournament_size is None or 1 <= p.tournament_size <= p.population_size,
        "tournament_size",
        p.tournament_size,
        f"None or between 1 and population_size ({p.population_size})",
    )
    check(p.activation in ACTIVATIONS, "activation", p.activation, f"one of {ACTIVATIONS}")
    check(1 <= p.max_layers <= MAX_LAYERS, "max_layers", p.max_layers, f"1 to {MAX_LAYERS}")
    check(1 <= p.max_units <= MAX_UNITS, "max_units", p.max_units, f"1 to {MAX_UNITS}")
    check(
        1 <= len(p.hidden_sizes) <= p.max_layers and all(1 <= h <= p.max_units for h in p.hidden_sizes),
        "hidden_sizes",
        list(p.hidden_sizes),
        f"1 to max_layers ({p.max_layers}) layers of 1 to max_units ({p.max_units}) units",
    )
    check(m.lr_min > 0 and m.lr_min < m.lr_max, "lr_min", m.lr_min, f"> 0 and < lr_max ({m.lr_max})")
    for name in ("actor_lr", "critic_lr"):
        lr = getattr(p, name)
        check(m.lr_min <= lr <= m.lr_max, name, lr, f"within [lr_min, lr_max] = [{m.lr_min}, {m.lr_max}]")
    for name in ("new_layer_prob", "super_mutation_prob", "reset_prob", "gaussian_fraction"):
        check(0 <= getattr(m, name) <= 1, name, getattr(m, name), "a probability in [0, 1]")
    check(
        m.super_mutation_prob + m.reset_prob <= 1,
        "reset_prob",
        m.reset_prob,
        f"<= 1 - super_mutation_prob ({1 - m.super_mutation_prob})",
    )
    check(
        len(m.new_node_choices) > 0 and all(n >= 1 for n in m.new_node_choices),
        "new_node_choices",
        m.new_node_choices,
        "a non-empty list of positive node counts",
    )
    check(m.new_layer_init in NEW_LAYER_INITS, "new_layer_init", m.new_layer_init, f"one of {NEW_LAYER_INITS}")
    check(m.new_weight_scale >= 0, "new_weight_scale", m.new_weight_scale, ">= 0")
    check(m.gaussian_std >= 0, "gaussian_std", m.gaussian_std, ">= 0")
    check(m.super_mutation_std >= 0, "super_mutation_std", m.super_mutation_std, ">= 0")
    check(m.weight_clip > 0, "weight_clip", m.weight_clip, "> 0")
    check(len(m.lr_factors) > 0 and all(f > 0 for f in m.lr_factors), "lr_factors", m.lr_factors, "positive factors")
    for section in cfg.algorithm_sections.values():  # each algorithm's own ranges
        if hasattr(section, "validate"):
            section.validate()
    if r.algorithm != "auto":  # "auto" is checked where the task's action space resolves it (resolve_run)
        get_algorithm(r.algorithm).check_settings(cfg)
    check(
        p.init_hyperparameters in INIT_HYPERPARAMETERS,
        "init_hyperparameters",
        p.init_hyperparameters,
        f"one of {INIT_HYPERPARAMETERS}",
    )
    check(p.critic_output_scale > 0, "critic_output_scale", p.critic_output_scale, "> 0")
    check(e.checkpoint_every >= 0, "checkpoint_every", e.checkpoint_every, ">= 0")
    check(e.keep_checkpoints >= 1, "keep_checkpoints", e.keep_checkpoints, ">= 1")
    check(e.test_episodes >= 0, "test_episodes", e.test_episodes, ">= 0")
    check(e.test_every >= 1, "test_every", e.test_every, ">= 1")
    ops_ok = len(e.operators) > 0 and len(set(e.operators)) == len(e.operators) and set(e.operators) <= set(OPERATORS)
    unknown = [str(o) for o in e.operators if o not in OPERATORS]
    close = closest(unknown[0], OPERATORS) if unknown else None
    hint = f"; {unknown[0]!r} is not one" + (f": did you mean {close!r}?" if close else "") if unknown else ""
    check(ops_ok, "operators", list(e.operators), f"a non-empty subset of {list(OPERATORS)}, each once{hint}")
    check(e.verbosity in VERBOSITIES, "verbosity", e.verbosity, f"one of {VERBOSITIES}")
    for flag, module, extra in (("tensorboard", "tensorboard", "tensorboard"), ("wandb", "wandb", "wandb")):
        if getattr(e, flag) and importlib.util.find_spec(module) is None:  # one line now, not a traceback mid-run
            raise ValueError(f"{flag}=True needs the {module} package: pip install 'autorl-gym[{extra}]'")
    check(isinstance(e.controller, str) and e.controller != "", "controller", e.controller, "a controller name")
    min_generation = p.population_size * r.min_eval_steps
    if e.method in ("random-search", "tpe"):  # every trial needs more than one generation of its own
        check(
            r.budget // e.trials > min_generation,
            "budget",
            r.budget,
            f"more than trials x min_eval_steps = {e.trials * min_generation}: each of the {e.trials} trials gets "
            f"(at most) budget / trials interactions, and "
            f"{budget_rule(f'at least min_eval_steps = {min_generation}')}",
        )
    if e.method == "tpe" and importlib.util.find_spec("optuna") is None:
        raise ValueError("method='tpe' needs optuna: pip install 'autorl-gym[tpe]'")
    else:
        check(
            r.budget > min_generation,
            "budget",
            r.budget,
            budget_rule(f"at least population_size x min_eval_steps = {min_generation}"),
        )


def budget_rule(first_evaluation: str) -> str:
    """What a budget must be, given what the first evaluation spends: the one rule of :meth:`SEARLConfig.validate`
    and of ``SEARLEnv.reset`` (where the first evaluation's cost is known exactly)."""
    return f"more than one generation (the first evaluation alone spends {first_evaluation} interactions)"
