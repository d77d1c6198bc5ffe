"""Rainbow-style DQN (Hessel et al., 2018) for discrete actions: the agent and its update
(:mod:`~autorl_gym.algorithms.dqn.agent`), its settings (:mod:`~autorl_gym.algorithms.dqn.settings`), its trainer
backends (:mod:`~autorl_gym.algorithms.dqn.sequential`, the reference; :mod:`~autorl_gym.algorithms.dqn.stacked`)
and its :class:`~autorl_gym.algorithms.base.Algorithm` (:mod:`~autorl_gym.algorithms.dqn.algorithm`)."""

from autorl_gym.algorithms.dqn.agent import (
    CLIPPED_SUPPORT,
    DQNAgent,
    DQNLearner,
    c51_support,
    categorical_projection,
    discounted_horizon,
    dqn_update,
    n_step_transitions,
)
from autorl_gym.algorithms.dqn.algorithm import DQN, STACK_MIN_MEMBERS
from autorl_gym.algorithms.dqn.sequential import DQNTrainer, train_dqn
from autorl_gym.algorithms.dqn.settings import DQNConfig
from autorl_gym.algorithms.dqn.stacked import StackedDQNTrainer

__all__ = [
    "CLIPPED_SUPPORT",
    "DQN",
    "STACK_MIN_MEMBERS",
    "DQNAgent",
    "DQNConfig",
    "DQNLearner",
    "DQNTrainer",
    "StackedDQNTrainer",
    "c51_support",
    "categorical_projection",
    "discounted_horizon",
    "dqn_update",
    "n_step_transitions",
    "train_dqn",
]
