"""Step the SEARL meta-environment by hand: look at the observation, choose operators, step.

python examples/step_by_hand.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import autorl_gym
from autorl_gym import OPERATOR_CODES

env = gym.make("autorl_gym/SEARL-v0", task="Pendulum-v1", population_size=4, budget=20_000, hidden_sizes=[64])
obs, info = env.reset(seed=0)

print("observation keys:", sorted(obs))
print("fitness (symlog, newest first):\n", np.round(obs["fitness"], 2))
print("layer sizes:\n", obs["layer_sizes"])
print("operators:", autorl_gym.OPERATORS)

# Keep the elite as it is, grow slot 1, perturb slot 2's learning rate, add weight noise to slot 3.
action = np.array(
    [
        OPERATOR_CODES["noop"],
        OPERATOR_CODES["architecture"],
        OPERATOR_CODES["hyperparameter"],
        OPERATOR_CODES["gaussian"],
    ]
)
for _ in range(3):
    obs, reward, terminated, truncated, info = env.step(action)
    print(f"\ngeneration {info['generation']}: reward {reward:+.1f}, interactions {info['interactions']}")
    for r in info["records"]:
        print(
            f"  slot {r['slot']} id {r['id']:3d} (parent {r['parent_id']:3d}) {r['operator']:<14} {r['argument']}"
            f" -> fitness {r['fitness']:8.1f} (parent {r['parent_fitness']:8.1f})"
        )
    print("  next population copies slots", info["selected"], "; timings", env.unwrapped.last_timings)
    if terminated:
        break
env.close()
