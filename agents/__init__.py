"""Controllers that act on the SEARL meta-environment (mutation policies).

Every controller is called as ``policy(observation, info) -> action`` (see
:class:`MutationPolicy`) and draws any randomness from its own seeded generator.

* :class:`UniformMutationPolicy` - SEARL's default, a uniform-random operator per slot;
* :class:`PBTExplorePolicy` - modified PBT's explore: the copies that selection made mutate, the rest do not;
* :class:`FixedOperatorPolicy` - one operator everywhere (``"noop"``: a plain TD3 population with shared replay);
* :class:`BanditMutationPolicy` - adaptive operator selection (UCB1 or softmax) credited with offspring fitness gains;
* :class:`SlotPolicy` - the learned controller: one network shared by every slot, trained on the vector env
  (:func:`train_slot_policy`); ``make_controller("learned", env)`` loads the packaged one;
* :class:`LearnedMutationPolicy` - an MLP over the whole flattened observation, trained with REINFORCE.

:mod:`agents.presets` holds cheap meta-episode settings and the train/held-out task split;
:mod:`agents.experiments` builds controllers by name, runs meta-episodes and trains a learned controller;
:mod:`agents.benchmark` is the controller benchmark (fixed tasks and seeds, rliable aggregates).
"""

from agents.bandit import BanditMutationPolicy
from agents.base import MutationPolicy
from agents.experiments import CONTROLLERS, make_controller, run_meta_episode, train_learned_controller, trained_tasks
from agents.fixed import FixedOperatorPolicy
from agents.learned import LearnedMutationPolicy
from agents.pbt import PBTExplorePolicy
from agents.presets import CHEAP_META_EPISODE, HELD_OUT_TASKS, TRAIN_TASKS
from agents.reinforce import train_reinforce
from agents.slot_policy import SlotPolicy, train_slot_policy
from agents.uniform import UniformMutationPolicy

__all__ = [
    "CHEAP_META_EPISODE",
    "CONTROLLERS",
    "HELD_OUT_TASKS",
    "TRAIN_TASKS",
    "BanditMutationPolicy",
    "FixedOperatorPolicy",
    "LearnedMutationPolicy",
    "MutationPolicy",
    "PBTExplorePolicy",
    "SlotPolicy",
    "UniformMutationPolicy",
    "make_controller",
    "run_meta_episode",
    "train_learned_controller",
    "trained_tasks",
    "train_reinforce",
    "train_slot_policy",
]
