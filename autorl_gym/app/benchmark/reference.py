"""The packaged reference runs (``data/<spec version>.json``): reading them, how a run is packaged, and the spot
check that compares a run made here with its packaged twin."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.app.benchmark.spec import BENCHMARK, BenchmarkSpec

REFERENCE_DIR = Path(__file__).parent / "data"
"""Where the packaged reference runs live, one ``<spec version>.json`` per benchmark version."""


REPRODUCED_FIELDS = ("final", "anytime", "curve", "decisions", "generations", "interactions")
"""What a run must repeat, at the packaged precision, for a packaged run to count as reproduced."""


def _reference_file(spec: BenchmarkSpec) -> dict[str, Any] | None:
    path = REFERENCE_DIR / f"{spec.version}.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    return data if data.get("spec") == spec.as_dict() else None


def reference_runs(spec: BenchmarkSpec = BENCHMARK) -> list[dict[str, Any]]:
    """The packaged runs of the shipped controllers at ``spec`` (empty when none are packaged for it)."""
    data = _reference_file(spec)
    return list(data["runs"]) if data else []


def compact_run(run: Mapping[str, Any]) -> dict[str, Any]:
    """``run`` as the reference packages it: floats rounded to what the report prints and more (returns to 4
    decimals, the curve's returns and the decisions to 3), so the file stays small."""
    out = {k: run[k] for k in ("controller", "task", "seed") if k in run}
    for key in ("final", "best_validated", "anytime", "seconds"):
        if key in run:
            out[key] = round(float(run[key]), 4)
    for key in ("generations", "interactions"):
        if key in run:
            out[key] = int(run[key])
    if "curve" in run:
        out["curve"] = [[int(x), round(float(v), 3)] for x, v in run["curve"]]
    if "decisions" in run:
        out["decisions"] = [[round(float(s), 3), round(float(r), 3), int(c)] for s, r, c in run["decisions"]]
    return out


def spot_pairs(tasks: Sequence[str], seeds: Sequence[int], count: int) -> list[tuple[str, int]]:
    """The ``count`` ``(task, seed)`` pairs a spot check reruns: the first seeds, one task after the other."""
    pairs = [(task, int(seed)) for seed in seeds for task in tasks]
    return pairs[: max(int(count), 0)]


def compare_run(here: Mapping[str, Any], packaged: Mapping[str, Any]) -> dict[str, Any]:
    """How a run made here compares with its packaged twin: ``task``, ``seed``, ``matched`` (every one of
    :data:`REPRODUCED_FIELDS` the package holds equal at its precision), ``differs`` (those that are not),
    and ``final`` and ``anytime`` here and packaged."""
    mine = compact_run(here)
    differs = [f for f in REPRODUCED_FIELDS if f in packaged and mine.get(f) != packaged[f]]
    result: dict[str, Any] = {"task": str(here["task"]), "seed": int(here["seed"]), "matched": not differs}
    result["differs"] = differs
    for key in ("final", "anytime"):
        result[f"{key}_here"] = float(mine[key])
        result[f"{key}_packaged"] = float(packaged[key])
    return result


def packaged_seconds(spec: BenchmarkSpec, tasks: Sequence[str]) -> tuple[float, str] | None:
    """The median ``seconds`` of the packaged runs made at ``spec``'s settings (on ``tasks`` where there are
    any) and the version they are of: a time estimate made on another machine. ``None`` where none are packaged."""
    settings = spec.as_dict()["settings"]
    for path in sorted(REFERENCE_DIR.glob("*.json"), key=lambda p: p.stem != spec.version):
        data = json.loads(path.read_text())
        if data.get("spec", {}).get("settings") != settings:
            continue
        timed = [r for r in data.get("runs", []) if "seconds" in r]
        chosen = [r["seconds"] for r in timed if r["task"] in tasks] or [r["seconds"] for r in timed]
        if chosen:
            return float(np.median(chosen)), path.stem
    return None
