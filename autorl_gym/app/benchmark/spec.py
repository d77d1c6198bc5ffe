"""What a benchmark version fixes (tasks, settings, seeds), its versions, and the tasks and seeds a call runs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class BenchmarkSpec:
    """What a benchmark version fixes. Scores of two runs compare only under equal specs."""

    version: str
    settings: Mapping[str, Any]
    """``SEARLEnv`` keyword arguments of every run (the task aside)."""
    train_tasks: tuple[str, ...]
    """Tasks a learned controller may be trained on."""
    validation_tasks: tuple[str, ...]
    """Tasks for choosing between controllers during development (never for the reported score)."""
    test_tasks: tuple[str, ...]
    """Tasks the reported scores are over; no controller is trained on them."""
    seeds: tuple[int, ...]
    validate_every: int = 5
    validation_episodes: int = 10
    random_episodes: int = 100
    """Episodes of the uniform-random action policy that set a task's 0."""
    final_episodes: int = 0
    """Fresh noise-free episodes on which a run's best validated agent is scored after the run (its ``final``),
    their seeds drawn apart from every validation episode's; 0: ``final`` is the best validated return itself
    (the first definition, kept by ``controllers-v1`` and ``-v2``)."""

    def tasks(self, split: str) -> tuple[str, ...]:
        """The tasks of ``split``: ``"train"``, ``"validation"`` or ``"test"``."""
        splits = {"train": self.train_tasks, "validation": self.validation_tasks, "test": self.test_tasks}
        if split not in splits:
            raise ValueError(f"unknown split {split!r}: must be one of {sorted(splits)}")
        return splits[split]

    def as_dict(self) -> dict[str, Any]:
        data = json.loads(json.dumps(dataclasses.asdict(self)))
        if not self.final_episodes:  # the first definition: specs written before the field existed stay equal
            del data["final_episodes"]
        return data


BENCHMARK_V1 = BenchmarkSpec(
    version="controllers-v1",
    settings={
        "population_size": 4,
        "hidden_sizes": (32,),
        "min_eval_steps": 200,
        "budget": 20_000,
        "train_fraction": 0.2,
        "min_train_steps": 100,
        "torch_threads": 1,
    },
    train_tasks=("Pendulum-v1", "InvertedPendulum-v5", "Reacher-v5"),
    validation_tasks=("Walker2d-v5",),
    test_tasks=("InvertedDoublePendulum-v5", "Hopper-v5", "Pusher-v5"),
    seeds=tuple(range(10)),
)
"""The first version: 10 seeds per test task, too few to rank controllers about 0.1 apart, and the seeds on which
the packaged learned controller was developed (kept, with its reference runs, to reproduce earlier results)."""


BENCHMARK_V2 = dataclasses.replace(BENCHMARK_V1, version="controllers-v2", seeds=tuple(range(10, 40)))
"""``controllers-v1``'s tasks and settings (about 20 generations per run, runs that learn) on 30 seeds per test
task, 10-39, none of which steered how a shipped controller was made; ``final`` is the best validated return
(kept, with its reference runs, to reproduce earlier results)."""


BENCHMARK = dataclasses.replace(BENCHMARK_V2, version="controllers-v3", final_episodes=10)
"""The benchmark's current version (``controllers-v3``): ``controllers-v2``'s tasks, settings and seeds, a run's
``final`` the return of its best validated agent on 10 fresh noise-free episodes (not the best of its
validations, scored on the episodes that chose it)."""


BENCHMARKS = {spec.version: spec for spec in (BENCHMARK_V1, BENCHMARK_V2, BENCHMARK)}
"""Every benchmark version, by name (``autorl-gym bench-controllers --benchmark``)."""


def spec_digest(spec: BenchmarkSpec) -> str:
    """The digest of ``spec`` that every line of ``runs.jsonl`` records as ``spec``: a run is used only under an
    equal spec, ``spec.json`` or not."""
    return hashlib.sha256(json.dumps(spec.as_dict(), sort_keys=True).encode()).hexdigest()[:16]


def _seed_list(seeds: Sequence[int]) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return str(seeds)


def scope(
    spec: BenchmarkSpec, split: str, tasks: Sequence[str] | None = None, seeds: Sequence[int] | None = None
) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The tasks and seeds a benchmark over ``split`` runs: all of them, or the subsets ``tasks`` and ``seeds``
    (in the spec's order).

    :raises ValueError: an unknown split, a task not of the split, a seed not of the spec, or an empty subset.
    """
    split_tasks = spec.tasks(split)
    chosen_tasks = split_tasks
    if tasks is not None:
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        bad = [t for t in tasks if t not in split_tasks]
        if bad or not tasks:
            raise ValueError(
                f"invalid tasks={bad or tasks!r}: must be a non-empty subset of the {split} tasks of {spec.version}, "
                f"{list(split_tasks)}"
            )
        chosen_tasks = tuple(t for t in split_tasks if t in tasks)
    chosen_seeds = tuple(int(s) for s in spec.seeds)
    if seeds is not None:
        seeds = list(seeds)
        bad = [s for s in seeds if not isinstance(s, (int, np.integer)) or int(s) not in spec.seeds]
        if bad or not seeds:
            raise ValueError(
                f"invalid seeds={bad or seeds!r}: must be a non-empty subset of {spec.version}'s seeds "
                f"{_seed_list(spec.seeds)}"
            )
        chosen_seeds = tuple(int(s) for s in spec.seeds if s in {int(x) for x in seeds})
    return chosen_tasks, chosen_seeds
