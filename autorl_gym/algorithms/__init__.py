"""Inner off-policy algorithms that SEARL tunes."""

from autorl_gym.algorithms.td3 import TD3Agent, TD3Learner, td3_update

__all__ = ["TD3Agent", "TD3Learner", "td3_update"]
