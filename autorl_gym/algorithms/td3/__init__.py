"""TD3 (Fujimoto et al., 2018), the paper's inner algorithm for continuous actions: the agent and its update
(:mod:`~autorl_gym.algorithms.td3.agent`), its settings (:mod:`~autorl_gym.algorithms.td3.settings`), its three
trainer backends (:mod:`~autorl_gym.algorithms.td3.backends`: the reference, the stacked update and the fused C
kernels) and its :class:`~autorl_gym.algorithms.base.Algorithm` (:mod:`~autorl_gym.algorithms.td3.algorithm`).
SAC and DDPG build on what it exports."""

from autorl_gym.algorithms.td3.agent import TD3Agent, TD3Learner, add_exploration_noise, critic_input, td3_update
from autorl_gym.algorithms.td3.algorithm import TD3, ActorCritic
from autorl_gym.algorithms.td3.backends import BACKENDS, fused_available, make_trainer, resolve_trainer
from autorl_gym.algorithms.td3.fused import FlatAdam, FlatStack, FusedTrainer
from autorl_gym.algorithms.td3.sequential import SequentialTrainer, train_td3
from autorl_gym.algorithms.td3.settings import TD3Config

__all__ = [
    "BACKENDS",
    "TD3",
    "ActorCritic",
    "FlatAdam",
    "FlatStack",
    "FusedTrainer",
    "SequentialTrainer",
    "TD3Agent",
    "TD3Config",
    "TD3Learner",
    "add_exploration_noise",
    "critic_input",
    "fused_available",
    "make_trainer",
    "resolve_trainer",
    "td3_update",
    "train_td3",
]
