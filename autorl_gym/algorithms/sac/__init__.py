"""SAC (Haarnoja et al., 2018, v2) for continuous actions, ``algorithm="sac"``: the agent and its update
(:mod:`~autorl_gym.algorithms.sac.agent`), its settings (:mod:`~autorl_gym.algorithms.sac.settings`), its three
trainer backends (:mod:`~autorl_gym.algorithms.sac.trainers`) and its
:class:`~autorl_gym.algorithms.base.Algorithm` (:mod:`~autorl_gym.algorithms.sac.algorithm`). It builds on TD3's
actor-critic algorithm and fused kernels."""

from autorl_gym.algorithms.sac.agent import SACAgent, SACLearner, sac_update, squashed_sample
from autorl_gym.algorithms.sac.algorithm import SAC
from autorl_gym.algorithms.sac.settings import SACConfig
from autorl_gym.algorithms.sac.trainers import (
    FusedSACTrainer,
    SequentialSACTrainer,
    StackedSACTrainer,
    train_sac,
    train_sac_fused,
    train_sac_stacked,
)

__all__ = [
    "SAC",
    "FusedSACTrainer",
    "SACAgent",
    "SACConfig",
    "SACLearner",
    "SequentialSACTrainer",
    "StackedSACTrainer",
    "sac_update",
    "squashed_sample",
    "train_sac",
    "train_sac_fused",
    "train_sac_stacked",
]
