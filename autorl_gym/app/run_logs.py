"""The logs of a run directory (``progress.csv``, ``lineage.jsonl``), parsed once for the plots."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.coercion import load_yaml, read_config_text


@dataclass
class RunLogs:
    """The logs of one run directory, parsed once for all plots."""

    name: str
    progress: list[dict[str, float]]
    lineage: list[dict[str, Any]]
    interactions: dict[int, float]  # generation -> interactions spent once it was evaluated
    by_generation: dict[int, list[dict[str, Any]]]  # generation -> its members, by slot

    def generations(self) -> list[int]:
        return sorted(self.by_generation)

    def members(self, generation: int) -> list[dict[str, Any]]:
        return self.by_generation.get(generation, [])

    def fitness_band(self) -> tuple[list[int], list[float], list[float]]:
        """Generations with a finite fitness, and the lowest and highest finite fitness of each."""
        band = [(g, [f for f in map(fitness_of, self.members(g)) if math.isfinite(f)]) for g in self.generations()]
        band = [(g, fit) for g, fit in band if fit]
        return [g for g, _ in band], [min(f) for _, f in band], [max(f) for _, f in band]


def elite_ancestry(lineage: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The lineage records of the final elite's ancestors, generation 0 first, one per generation.

    The final population's elite is a clone of the best member of the last
    generation (the first one on ties, ``nan`` below ``-inf``, as selection ranks);
    from there ``parent_id`` links lead back one generation at a time. The
    walk stops early if a parent is missing from the log.

    :param lineage: records as ``RunDirectory.read_lineage()`` returns them.
    :return: the ancestors' records (the last one is the final elite's parent); empty for an empty log.
    """
    if not lineage:
        return []
    by_key = {(int(r["generation"]), r["id"]): r for r in lineage}
    last = max(int(r["generation"]) for r in lineage)
    members = sorted((r for r in lineage if int(r["generation"]) == last), key=lambda r: r["slot"])
    best = max(members, key=lambda r: (rank_key(r), -r["slot"]))
    chain = [best]
    while chain[-1].get("parent_id") is not None:
        parent = by_key.get((int(chain[-1]["generation"]) - 1, chain[-1]["parent_id"]))
        if parent is None:
            break
        chain.append(parent)
    return chain[::-1]


def run_directory(run_dir: str | Path | RunDirectory) -> RunDirectory:
    return run_dir if isinstance(run_dir, RunDirectory) else RunDirectory(run_dir)


def agents_directory(run_dir: str | Path | RunDirectory) -> RunDirectory:
    """Where a run's agents are logged (checkpoints, ``lineage.jsonl``): the run directory itself, or for a random
    search (``trials/``) the directory of the best trial, the one whose rows its ``progress.csv`` shows."""
    rd = run_directory(run_dir)
    if not rd.trials.is_dir() or not rd.progress.exists():
        return rd
    rows = rd.read_progress()
    trial = rows[-1].get("trial", math.nan) if rows else math.nan
    return rd.trial(int(trial)) if isinstance(trial, float) and math.isfinite(trial) else rd


def slot_series(run: RunLogs, value: Callable[[dict[str, Any]], float]) -> dict[int, tuple[list[float], list[float]]]:
    """Per population slot, generation by generation: the interactions and ``value(record)`` of the member in it
    (generations without logged interactions are left out). A slot holds a different lineage after every
    selection, so a slot's series is context, not one member's story."""
    timed = sorted((r for r in run.lineage if int(r["generation"]) in run.interactions), key=lambda r: r["generation"])
    series: dict[int, tuple[list[float], list[float]]] = {}
    for slot in sorted({r["slot"] for r in timed}):
        members = [r for r in timed if r["slot"] == slot]
        series[slot] = ([run.interactions[int(r["generation"])] for r in members], [value(r) for r in members])
    return series


def total_units(record: dict[str, Any]) -> float:
    """A member's hidden units, all layers together (``nan`` if not logged)."""
    return float(sum(record.get("hidden_sizes") or [])) or math.nan


def layer_count(record: dict[str, Any]) -> float:
    """A member's number of hidden layers (``nan`` if not logged)."""
    return float(len(record.get("hidden_sizes") or [])) or math.nan


def load_logs(run_dir: str | Path | RunDirectory) -> RunLogs:
    rd = run_directory(run_dir)
    missing = [p.name for p in (rd.progress, rd.lineage) if not p.exists()]
    if missing:
        raise FileNotFoundError(
            f"cannot plot {str(rd.path)!r}: {' and '.join(missing)} missing "
            "(not a run directory, or no generation logged yet)"
        )
    progress = sorted(rd.read_progress(), key=lambda r: r["generation"])
    interactions = {int(r["generation"]): r["interactions"] for r in progress if math.isfinite(r["interactions"])}
    lineage = rd.read_lineage()
    by_generation: dict[int, list[dict[str, Any]]] = {}
    for record in sorted(lineage, key=lambda r: (r["generation"], r["slot"])):
        by_generation.setdefault(int(record["generation"]), []).append(record)
    return RunLogs(_task_name(rd), progress, lineage, interactions, by_generation)


def _task_name(rd: RunDirectory) -> str:
    """The task named in the run's ``config.yaml``, read as every config is (bounded, a regular file, no aliases:
    :func:`~autorl_gym.coercion.load_yaml`); the directory's name where it cannot be read."""
    try:
        where = f"config file {str(rd.config)!r}"
        return str(load_yaml(read_config_text(rd.config, where), where)["run"]["task"])
    except (KeyError, TypeError, ValueError):  # a missing or foreign config only costs the title
        return rd.path.name


def final_elite_id(run: RunLogs) -> int | None:
    if not run.progress or not math.isfinite(run.progress[-1].get("elite_id", math.nan)):
        return None
    return int(run.progress[-1]["elite_id"])


def number(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else math.nan


def fitness_of(record: dict[str, Any]) -> float:
    return number(record.get("fitness"))


def rank_key(record: dict[str, Any]) -> tuple[bool, float]:
    """Selection's order: by fitness, ``nan`` below everything (even ``-inf``)."""
    fitness = fitness_of(record)
    return (not math.isnan(fitness), -math.inf if math.isnan(fitness) else fitness)
