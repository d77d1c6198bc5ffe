"""Add an inner algorithm to autorl-gym, outside the package: TD3 with three critics (its clipped double-Q target
taken as the least of three), registered by one call and then tuned by SEARL like the built-in ones.

An algorithm is two classes and one call:

1. an agent class meeting :class:`autorl_gym.algorithms.base.Agent`, whose ``KIND`` is the algorithm's name (the
   ``kind`` its saved agents carry) and whose ``LEARNING_RATES`` are the rates SEARL's hyperparameter operator may
   change;
2. an :class:`autorl_gym.algorithms.base.Algorithm` subclass that makes a run's agents, replay and trainer
   (``agent_class``, ``settings``, its trainer ``backends``; its networks declared once, by ``networks()``);
3. ``register_algorithm(name, "module:Class")``.

Building on TD3's classes, as DDPG does inside the package (``autorl_gym/algorithms/ddpg``), leaves very little to
write. To offer it to every process (the CLI, Ray's workers), a package declares it as an entry point instead of
calling ``register_algorithm``::

    [project.entry-points."autorl_gym.algorithms"]
    td3_triple = "my_package.td3_triple:TripleCriticTD3"

and then ``autorl-gym run --algorithm td3_triple --task Pendulum-v1 --budget 100000`` trains it.

Run this file: ``python examples/custom_algorithm.py`` (``--tiny``: a few seconds).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from autorl_gym import SEARLEnv, register_algorithm
from autorl_gym.algorithms.td3 import TD3, TD3Agent, TD3Config


@dataclass
class TripleCriticConfig:
    """Its settings: the configuration's section ``td3_triple`` (YAML ``td3_triple:``, CLI ``--triple-batch-size``).
    Field names must differ from every other section's."""

    triple_batch_size: int = 100
    """Transitions per gradient step."""
    triple_gamma: float = 0.99
    """Discount factor."""

    @property
    def batch_size(self) -> int:
        """Every algorithm's section has a ``batch_size`` (checked against ``replay_capacity``)."""
        return self.triple_batch_size

    def validate(self) -> None:
        """One clear error per bad value, before anything runs."""
        if not self.triple_batch_size >= 1:
            raise ValueError(f"invalid triple_batch_size={self.triple_batch_size!r}: must be >= 1")
        if not 0 <= self.triple_gamma <= 1:
            raise ValueError(f"invalid triple_gamma={self.triple_gamma!r}: must be in [0, 1]")


class TripleCriticAgent(TD3Agent):
    """A TD3 agent with three critics; its saved agents are of kind ``td3_triple``."""

    KIND = "td3_triple"

    def __init__(self, *args, n_critics: int = 3, **kwargs) -> None:
        super().__init__(*args, n_critics=n_critics, **kwargs)


class TripleCriticTD3(TD3):
    """TD3 members with three critics, trained by TD3's reference update (its stacked and fused kernels are
    written for two critics, so it offers the reference backend only)."""

    agent_class = TripleCriticAgent
    settings = TripleCriticConfig
    n_critics = 3
    auto = False  # algorithm="auto" keeps TD3 for continuous actions
    backends = ("sequential",)

    @property
    def update_settings(self) -> TD3Config:
        """TD3's update, with this algorithm's batch size and discount."""
        own = self.cfg.td3_triple
        return TD3Config(batch_size=own.triple_batch_size, gamma=own.triple_gamma)


register_algorithm("td3_triple", f"{__name__}:TripleCriticTD3")


def main(tiny: bool = False) -> float:
    """Tune a population of three-critic TD3 agents with SEARL's default (uniform random mutations) on Pendulum.

    :param tiny: a few seconds' run (the tests' setting) instead of a few minutes'.
    :returns: the best fitness of the last generation.
    """
    size = dict(population_size=2, hidden_sizes=[16], budget=1_500, min_eval_steps=200) if tiny else {}
    env = SEARLEnv(task="Pendulum-v1", algorithm="td3_triple", **({"budget": 60_000} | size))
    obs, info = env.reset(seed=0)
    env.action_space.seed(0)
    done = False
    while not done:
        action = env.action_space.sample()  # uniform random mutations: SEARL's default controller
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    best = float(info["best_fitness"])
    print(f"{env.config.run.algorithm}: {info['generation']} generations, best fitness {best:.1f}")
    env.close()
    return best


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a few seconds' run")
    main(parser.parse_args().tiny)
