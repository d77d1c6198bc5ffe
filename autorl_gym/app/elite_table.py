"""The final elites of several runs side by side (``autorl-gym show DIR DIR...``, paper table 4).

:func:`elite_architectures` reads one row per run directory (its newest checkpoint's elite and last validated
return), :func:`architecture_summary` the mean and std of layers and units per (task, label), and
:func:`format_elite_table` prints both.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from autorl_gym.app.compare import CompareError, text_table
from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.app.run_labels import run_label, with_algorithms
from autorl_gym.config import SEARLConfig


def elite_architectures(paths: Iterable[str | Path], allow_imports: bool = False) -> list[dict[str, Any]]:
    """One row per run directory: its final elite (the newest checkpoint's slot 0) and last validated return.

    A random search shows its best trial's elite (:func:`~autorl_gym.app.run_logs.agents_directory`);
    ``interactions`` and ``elite_test_return`` come from the run's own ``progress.csv`` (the fair curve). Labels
    name the algorithm where one task's runs used several (:func:`with_algorithms`).

    :param paths: run directories.
    :param allow_imports: let a ``module:Env`` task of a run's checkpoint import its module (only for runs you trust).
    :raises CompareError: no ``config.yaml`` or no usable checkpoint.
    """
    from autorl_gym.app.run_logs import agents_directory
    from autorl_gym.app.runner import load_latest
    from autorl_gym.checkpoint import CheckpointError

    rows = []
    for path in paths:
        rd = RunDirectory(path)
        where = f"run directory {str(rd.path)!r}"
        if not rd.config.is_file():
            raise CompareError(f"{where} has no config.yaml (not a run directory)")
        try:
            cfg = SEARLConfig.from_yaml(str(rd.config))
            env, checkpoint = load_latest(agents_directory(rd), allow_imports)
        except (CheckpointError, TypeError, ValueError) as exc:
            raise CompareError(f"{where}: {exc}") from exc
        elite = env.searl.population[0]
        hp = elite.hyperparameters()
        generation = env.searl.generation_count
        env.close()
        progress = rd.read_progress() if rd.progress.is_file() else []
        tested = [r["elite_test_return"] for r in progress if math.isfinite(r.get("elite_test_return", math.nan))]
        sizes = [int(n) for n in hp["hidden_sizes"]]
        rows.append(
            {
                "run": str(rd.path),
                "name": rd.path.name,
                "task": cfg.run.task,
                "label": run_label(cfg),
                "algorithm": cfg.run.algorithm,
                "checkpoint": str(checkpoint),
                "generation": generation,
                "interactions": int(progress[-1]["interactions"]) if progress else None,
                "hidden_sizes": sizes,
                "layers": len(sizes),
                "mean_units": float(np.mean(sizes)),
                # the policy's: TD3's actor; DQN's networks share one activation (a torso's is "cnn")
                "activation": hp["activation"].get("actor", next(iter(hp["activation"].values()), None)),
                "activations": hp["activation"],
                "learning_rates": {k: float(v) for k, v in hp.items() if k == "lr" or k.endswith("_lr")},
                "elite_test_return": float(tested[-1]) if tested else None,
            }
        )
    for row, label in zip(rows, with_algorithms([(r["task"], r["label"], r["algorithm"]) for r in rows])):
        row["label"] = label
    return rows


def architecture_summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (task, label) of :func:`elite_architectures` rows: runs, and mean and std (``ddof=0``) over the runs of
    the elites' layers and mean units per layer.

    :param rows: :func:`elite_architectures` rows.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["task"], row["label"]), []).append(row)
    out = []
    for (task, label), members in groups.items():
        layers = [r["layers"] for r in members]
        units = [r["mean_units"] for r in members]
        out.append(
            {
                "task": task,
                "label": label,
                "runs": len(members),
                "layers_mean": float(np.mean(layers)),
                "layers_std": float(np.std(layers)),
                "units_mean": float(np.mean(units)),
                "units_std": float(np.std(units)),
            }
        )
    return out


def format_elite_table(rows: list[dict[str, Any]]) -> str:
    """:func:`elite_architectures` rows and their :func:`architecture_summary` as text.

    :param rows: :func:`elite_architectures` rows.
    """
    header = ["run", "task", "method", "gen", "hidden sizes", "layers", "mean units", "activation"]
    header += ["learning rates", "test return"]
    table = [header]
    for r in rows:
        test = r["elite_test_return"]
        table.append(
            [
                r["name"],
                r["task"],
                r["label"],
                str(r["generation"]),
                ",".join(map(str, r["hidden_sizes"])),
                str(r["layers"]),
                f"{r['mean_units']:.1f}",
                str(r["activation"]),
                " ".join(f"{k}={v:.3g}" for k, v in r["learning_rates"].items()),
                "-" if test is None else f"{test:.2f}",
            ]
        )
    lines = [text_table(table, {3, 5, 6, 9}), "", "per task and method (mean +- std over runs):"]
    for s in architecture_summary(rows):
        lines.append(
            f"  {s['task']}  {s['label']}: {s['runs']} run{'s' if s['runs'] != 1 else ''}, "
            f"layers {s['layers_mean']:.2f} +- {s['layers_std']:.2f}, "
            f"units per layer {s['units_mean']:.1f} +- {s['units_std']:.1f}"
        )
    return "\n".join(lines)
