"""Inner off-policy algorithms that SEARL tunes."""

from autorl_gym.algorithms.td3 import TD3Agent, TrainStats, td3_update, train_td3

__all__ = ["TD3Agent", "TrainStats", "td3_update", "train_td3"]
