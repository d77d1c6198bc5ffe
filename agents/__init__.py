"""Controllers that act on the SEARL meta-environment (mutation policies), and their training.

Every controller is called as ``policy(observation, info) -> action`` (see
:class:`MutationPolicy`) and draws any randomness from its own seeded generator.

* :class:`UniformMutationPolicy` - SEARL's default, a uniform-random operator per slot;
* :class:`PBTExplorePolicy` - modified PBT's explore: the copies that selection made mutate, the rest do not;
* :class:`PB2Policy` - PB2's explore: the copies take the learning-rate change a time-varying GP bandit chooses
  (needs ``argument_actions=True``);
* :class:`FixedOperatorPolicy` - one operator everywhere (``"noop"``: a plain TD3 population with shared replay);
* :class:`BanditMutationPolicy` - adaptive operator selection (UCB1 or softmax) credited with offspring fitness gains;
* :class:`SlotPolicy` - the learned controller: one network shared by every slot, trained on the vector env
  (:func:`train_slot_policy`); ``make_controller("learned", env)`` loads the packaged one (:func:`load_learned`);
* :class:`LearnedMutationPolicy` - the older learned controller, an MLP over the whole flattened observation,
  trained with REINFORCE (:func:`train_learned_controller`);
* :class:`SB3Policy` - the policy of a Stable-Baselines3 PPO model trained on the vector env through its SB3 adapter
  (:mod:`agents.sb3`, the ``sb3`` extra); ``make_controller("ppo", env)`` loads the packaged one, which names every
  operator's argument (:func:`load_ppo`; needs ``argument_actions=True``).

One module each: :mod:`agents.base` (the protocol), :mod:`agents.uniform`, :mod:`agents.pbt`, :mod:`agents.pb2`,
:mod:`agents.fixed`, :mod:`agents.bandit`, :mod:`agents.slot_policy`, :mod:`agents.flat_policy`;
:mod:`agents.learned` is what ``controller="learned"`` loads; :mod:`agents.factory` builds controllers by name;
:mod:`agents.episode` runs one meta-episode; :mod:`agents.presets` holds cheap meta-episode settings and the
train/held-out task split; :mod:`agents.training` trains the learned controllers. The controller benchmark is part
of the application layer, :mod:`autorl_gym.app.benchmark` (``autorl-gym bench-controllers``). This package imports
only :mod:`autorl_gym`'s public names.
"""

from agents.bandit import BanditMutationPolicy
from agents.base import MutationPolicy
from agents.episode import run_meta_episode
from agents.factory import (
    ARGUMENT_CONTROLLERS,
    CONTROLLERS,
    make_controller,
    needs_argument_actions,
    require_controller_extra,
)
from agents.fixed import FixedOperatorPolicy
from agents.flat_policy import LearnedMutationPolicy
from agents.learned import PACKAGED_LEARNED, PACKAGED_PPO, learned_names_arguments, load_learned, load_ppo
from agents.pb2 import PB2Policy
from agents.pbt import PBTExplorePolicy
from agents.presets import CHEAP_META_EPISODE, HELD_OUT_TASKS, TRAIN_TASKS
from agents.sb3 import SB3Policy
from agents.slot_policy import SlotPolicy
from agents.training import train_learned_controller, train_reinforce, train_slot_policy, trained_tasks
from agents.uniform import UniformMutationPolicy

__all__ = [
    "CHEAP_META_EPISODE",
    "ARGUMENT_CONTROLLERS",
    "CONTROLLERS",
    "HELD_OUT_TASKS",
    "PACKAGED_LEARNED",
    "PACKAGED_PPO",
    "TRAIN_TASKS",
    "BanditMutationPolicy",
    "FixedOperatorPolicy",
    "LearnedMutationPolicy",
    "MutationPolicy",
    "PB2Policy",
    "PBTExplorePolicy",
    "SB3Policy",
    "SlotPolicy",
    "UniformMutationPolicy",
    "learned_names_arguments",
    "load_learned",
    "load_ppo",
    "make_controller",
    "needs_argument_actions",
    "require_controller_extra",
    "run_meta_episode",
    "train_learned_controller",
    "trained_tasks",
    "train_reinforce",
    "train_slot_policy",
]
