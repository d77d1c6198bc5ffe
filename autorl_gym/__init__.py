"""autorl-gym: SEARL (Sample-Efficient Automated Deep RL) as a Gymnasium meta-environment.

``import autorl_gym`` registers ``autorl_gym/SEARL-v0``::

    import gymnasium as gym
    import autorl_gym  # noqa: F401

    env = gym.make("autorl_gym/SEARL-v0", task="Pendulum-v1", population_size=4, budget=20_000)
"""

import gymnasium

from autorl_gym.checkpoint import CheckpointError, NotPlainDataError, load_torch_file
from autorl_gym.choices import EXPLORE_OPERATORS
from autorl_gym.coercion import bounded, first_mismatch, shown
from autorl_gym.config import MutationConfig, PopulationConfig, RunConfig, SEARLConfig
from autorl_gym.env import SEARLEnv
from autorl_gym.mutation import OPERATOR_CODES, OPERATORS
from autorl_gym.parallel_env import SEARLParallelEnv
from autorl_gym.registry import register_algorithm
from autorl_gym.searl import SEARL
from autorl_gym.trained import TrainedAgent, load_agent
from autorl_gym.vector_env import SEARLVectorEnv

__version__ = "0.1.0"


__all__ = [
    "EXPLORE_OPERATORS",
    "OPERATORS",
    "OPERATOR_CODES",
    "CheckpointError",
    "MutationConfig",
    "NotPlainDataError",
    "PopulationConfig",
    "RunConfig",
    "SEARL",
    "SEARLConfig",
    "SEARLEnv",
    "SEARLParallelEnv",
    "SEARLVectorEnv",
    "TrainedAgent",
    "bounded",
    "first_mismatch",
    "load_agent",
    "load_torch_file",
    "register_algorithm",
    "shown",
]

if "autorl_gym/SEARL-v0" not in gymnasium.envs.registration.registry:
    # The env enforces its own contract (action checks, reset-before-step); the
    # passive checker would only repeat it and warn about our float32 Dict rows.
    gymnasium.register(
        id="autorl_gym/SEARL-v0",
        entry_point="autorl_gym.env:SEARLEnv",
        vector_entry_point="autorl_gym.vector_env:SEARLVectorEnv",  # gym.make_vec: runs stepped together
        disable_env_checker=True,
    )
