"""Validating the elite, as the paper reports SEARL: the one place ``autorl-gym run`` and the examples share.

Every ``every`` generations (and once the budget is spent) the elite (slot 0 after selection) plays ``episodes``
noise-free episodes in a task copy of its own, with episode seeds drawn from ``(seed, generation)``: apart from
the run's own generators, so validating never changes the run, and not counted as interactions. The best
validated elite so far is the agent to keep (``best_agent.pt``): the last elite was selected on one noisy
evaluation and can be a lucky draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from autorl_gym.evaluation import noise_free_returns
from autorl_gym.tasks import make_task


@dataclass
class Validation:
    """One validation of an elite."""

    generation: int
    returns: list[float]
    improved: bool
    """Whether it beat every earlier validation of the run (then it is :attr:`EliteValidator.best`)."""

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))


class EliteValidator:
    """Tests a run's elites on noise-free episodes and keeps the best one.

    :param task: the task id (a copy of its own is made; close it with :meth:`close`).
    :param episodes: noise-free episodes per validation (``test_episodes``); 0 validates nothing.
    :param seed: the root of the validation episodes' seeds (the run's ``seed``).
    :param every: validate every ``every``-th generation (``test_every``), and the last.
    :param best_return: the best validated return so far (a resumed run's), ``-inf`` for a new run.
    """

    def __init__(self, task: str, episodes: int, seed: int, every: int = 1, best_return: float = -math.inf):
        self.episodes, self.seed, self.every = int(episodes), int(seed), int(every)
        self.env = make_task(task) if self.episodes > 0 else None
        self.best_return = float(best_return)
        """The best validated mean return so far (``-inf``: none yet)."""
        self.best_agent: Any = None
        """A copy of the agent of the best validation made by this validator (``None``: none yet)."""
        self.best_hyperparameters: dict[str, Any] = {}
        self.best_generation: int | None = None

    def due(self, generation: int, finished: bool) -> bool:
        """Whether ``generation`` is validated: every ``every``-th one and the last, where episodes are run at all.

        :param generation: the generation just done.
        :param finished: whether it is the run's last (its budget spent).
        """
        return self.env is not None and (generation % self.every == 0 or finished)

    def __call__(self, elite: Any, generation: int, finished: bool = False) -> Validation | None:
        """Validate ``elite`` where ``generation`` is due (:meth:`due`), else ``None``.

        :param elite: the population's elite (an :class:`~autorl_gym.population.Individual`); a copy of its agent
            is kept where it beats :attr:`best_return`.
        :param generation: the generation just done (its episodes' seeds derive from it).
        :param finished: whether it is the run's last.
        :return: the validation's returns and whether it improved on the best, or ``None`` (not due).
        """
        if not self.due(generation, finished):
            return None
        rng = np.random.default_rng([self.seed, generation])
        returns = noise_free_returns(elite.agent, self.env, self.episodes, rng)
        result = Validation(generation=generation, returns=returns, improved=False)
        if result.mean > self.best_return:
            result.improved = True
            self.best_return, self.best_generation = result.mean, generation
            self.best_agent, self.best_hyperparameters = elite.agent.clone(), elite.hyperparameters()
        return result

    def close(self) -> None:
        """Close the validator's copy of the task."""
        if self.env is not None:
            self.env.close()


__all__ = ["EliteValidator", "Validation"]
