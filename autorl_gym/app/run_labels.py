"""A run's label: the method plus every setting that differs from the method's preset.

Runs of one label are seeds of one configuration: ``autorl-gym compare`` draws them as one line, ``show DIR DIR...``
summarises them in one row, and ``plot DIR DIR...`` names each run by its label. Run bookkeeping (seed, out, budget,
the validation schedule..., :data:`IGNORED_FIELDS`) never appears in a label. Where the runs of one task used
different algorithms (TD3 and SAC on a ``Box`` task), their labels name the algorithm too (:func:`with_algorithms`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

from autorl_gym.config import SECTIONS, SEARLConfig

IGNORED_FIELDS: frozenset[str] = frozenset(
    {
        "seed",
        "out",
        "verbosity",
        "torch_threads",
        "trainer",
        "algorithm",  # recorded resolved, so it would always differ from "auto": labelled by with_algorithms instead
        "evaluator",
        "device",
        "cuda_graphs",
        "tf32",
        "executor",
        "num_workers",
        "ray_address",
        "keep_freed_memory",
        "checkpoint_every",
        "keep_checkpoints",
        "save_replay",
        "tensorboard",
        "test_every",
        "test_episodes",
        "budget",
        "controller_path",
    }
)
"""Run bookkeeping: settings that do not change what is learned, so they never appear in a label."""

RANDOM_SEARCH_SAMPLED: frozenset[str] = frozenset({"hidden_sizes", "activation", "actor_lr", "critic_lr", "alpha_lr"})
"""What each random-search trial draws from the search space, so the search's own values never reach a trial."""


def _text(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value)) if value else "[]"
    return str(value)


def _flat(cfg: SEARLConfig) -> dict[str, Any]:
    """Every field of ``cfg`` by its flat name."""
    return {k: v for section in SECTIONS for k, v in dataclasses.asdict(getattr(cfg, section)).items()}


def run_label(cfg: SEARLConfig) -> str:
    """The method plus every setting that differs from the method's preset on the same task.

    The reference is ``SEARLConfig.from_kwargs(task=cfg.run.task, method=cfg.experiment.method)``; fields of
    :data:`IGNORED_FIELDS`, ``task`` and ``method`` are left out, and so is ``trials`` except for random search,
    where it is always shown (and the settings every trial draws for itself, :data:`RANDOM_SEARCH_SAMPLED`, are
    left out). Fields come in config order, e.g. ``searl operators=noop,architecture,hyperparameter``.

    :param cfg: a run's config (as its ``config.yaml`` records it).
    """
    method = cfg.experiment.method
    reference = _flat(SEARLConfig.from_kwargs(task=cfg.run.task, method=method))
    values = _flat(cfg)
    parts = [method]
    skipped = IGNORED_FIELDS | {"task", "method", "trials"}
    if method in ("random-search", "tpe"):
        parts.append(f"trials={cfg.experiment.trials}")
        skipped |= RANDOM_SEARCH_SAMPLED
    for name in cfg.field_sections():
        if name not in skipped and values[name] != reference[name]:
            parts.append(f"{name}={_text(values[name])}")
    return " ".join(parts)


def with_algorithms(runs: Sequence[tuple[str, str, str]]) -> list[str]:
    """The label of each ``(task, label, algorithm)``: as it is, or, where the runs of its task used more than one
    algorithm, with ``algorithm=name`` after the method (``searl algorithm=sac shared_replay=False``). ``"auto"``
    (what a random search or TPE records) counts as what the task's action space picks.

    :param runs: ``(task, label, algorithm)`` of every run, labelled by :func:`run_label`.
    :return: the labels, in the order of ``runs``.
    """
    used: dict[str, set[str]] = {}
    for task, _, algorithm in runs:
        used.setdefault(task, set()).add(algorithm)
    resolved = {  # a task's action space is probed only where "auto" meets another name
        task: {name: _auto_algorithm(task) if name == "auto" and len(names) > 1 else name for name in names}
        for task, names in used.items()
    }
    mixed = {task for task, names in resolved.items() if len(set(names.values())) > 1}
    out = []
    for task, label, algorithm in runs:
        if task in mixed:
            method, _, rest = label.partition(" ")
            label = " ".join([method, f"algorithm={resolved[task][algorithm]}", rest]).rstrip()
        out.append(label)
    return out


@functools.cache
def _auto_algorithm(task: str) -> str:
    """What ``algorithm="auto"`` runs on ``task`` (its action space decides); ``"auto"`` where the task cannot be
    made here."""
    from autorl_gym.algorithms import algorithm_for
    from autorl_gym.tasks import TaskSpec

    try:
        return algorithm_for(TaskSpec.probe(task).action_space) or "auto"
    except ValueError:
        return "auto"
