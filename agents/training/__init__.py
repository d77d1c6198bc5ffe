"""Training the learned controllers.

* :mod:`agents.training.slot_policy` - :func:`train_slot_policy`: a :class:`~agents.SlotPolicy` on the vectorised
  meta-environment (clipped policy gradient on a lineage or run-outcome credit), and :func:`imitate` to start one
  from a rule (:func:`pbt_targets`);
* :mod:`agents.training.reinforce` - :func:`train_reinforce`: REINFORCE with a baseline across meta-episodes, for a
  :class:`~agents.LearnedMutationPolicy`;
* :mod:`agents.training.flat_policy` - :func:`train_learned_controller`: a ``LearnedMutationPolicy`` trained on a
  list of tasks and saved with its log.
"""

from agents.training.flat_policy import train_learned_controller, trained_tasks
from agents.training.reinforce import ReturnBaseline, train_reinforce
from agents.training.slot_policy import imitate, pbt_targets, train_slot_policy

__all__ = [
    "ReturnBaseline",
    "imitate",
    "pbt_targets",
    "train_learned_controller",
    "train_reinforce",
    "train_slot_policy",
    "trained_tasks",
]
