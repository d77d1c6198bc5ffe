"""Where a run's numbers go besides ``progress.csv``: TensorBoard (``tensorboard``) and Weights & Biases
(``wandb``), both optional extras, imported only when asked for.

Each generation they get the same: every numeric column of the progress row (fitness statistics, the elite's
validated return, phase times, interactions, wall time), the elite's hyperparameters (its learning rates, layers
and units) and histograms of the population's, all against the interactions spent.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np


def hyperparameters(agent: Any) -> dict[str, float]:
    """What a member's hyperparameters are as numbers: log10 of each learning rate, layers, total hidden units."""
    values = {f"log10_{name}": math.log10(getattr(agent, name)) for name in agent.LEARNING_RATES}
    values["layers"] = float(len(agent.hidden_sizes))
    values["units"] = float(sum(agent.hidden_sizes))
    return values


def numeric(row: dict[str, Any]) -> dict[str, float]:
    """The finite numbers of a progress row (not its text columns, not a ``nan`` of a generation not validated)."""
    out = {}
    for key, value in row.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out[key] = float(value)
    return out


class TensorBoardLog:
    """Scalars and histograms under ``folder`` (a run's ``tensorboard/``)."""

    def __init__(self, folder: os.PathLike | str) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(folder))

    def log(self, row: dict[str, Any], population: list[Any], step: int) -> None:
        for key, value in numeric(row).items():
            self.writer.add_scalar(f"progress/{key}", value, step)
        if population:
            for key, value in hyperparameters(population[0].agent).items():
                self.writer.add_scalar(f"elite/{key}", value, step)
            members = [hyperparameters(m.agent) for m in population]
            for key in members[0]:
                self.writer.add_histogram(f"population/{key}", np.array([m[key] for m in members]), step)

    def close(self) -> None:
        self.writer.close()


class WandbLog:
    """A Weights & Biases run in ``folder`` (its files under ``folder/wandb``); ``WANDB_MODE=offline`` keeps it there
    to sync later. A resumed run goes on in the same W&B run (its id is the run directory's name)."""

    def __init__(self, folder: os.PathLike | str, name: str, config: dict[str, Any]) -> None:
        import wandb

        self.wandb = wandb
        run_id = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)[:64] or "run"
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "autorl-gym"),
            dir=str(folder),
            name=name,
            id=run_id,
            resume="allow",
            config=config,
        )

    def log(self, row: dict[str, Any], population: list[Any], step: int) -> None:
        data: dict[str, Any] = {f"progress/{k}": v for k, v in numeric(row).items()}
        if population:
            data.update({f"elite/{k}": v for k, v in hyperparameters(population[0].agent).items()})
            members = [hyperparameters(m.agent) for m in population]
            for key in members[0]:
                data[f"population/{key}"] = self.wandb.Histogram([m[key] for m in members])
        self.run.log(data, step=step)

    def close(self) -> None:
        self.run.finish()


__all__ = ["TensorBoardLog", "WandbLog", "hyperparameters", "numeric"]
