"""DDPG (Lillicrap et al., 2016, "Continuous control with deep reinforcement learning"), ``algorithm="ddpg"``, as
Stable-Baselines3 writes it: TD3 with the policy updated after every critic update, no target policy smoothing and
one critic. Everything else is TD3's (its agent, update and reference trainer, :mod:`autorl_gym.algorithms.td3`);
its settings are its own section, ``ddpg``. ``"auto"`` keeps TD3 for continuous actions (the paper's choice).
"""

from __future__ import annotations

from dataclasses import dataclass

from autorl_gym.algorithms.td3 import TD3, TD3Agent, TD3Config
from autorl_gym.choices import MAX_BATCH
from autorl_gym.coercion import check


@dataclass
class DDPGConfig:
    """DDPG's settings (``algorithm="ddpg"``): Stable-Baselines3's defaults. Its members' architecture, activation
    and start learning rates are the population's, its exploration noise ``exploration_noise``."""

    ddpg_batch_size: int = 256
    """Transitions per DDPG gradient step."""
    ddpg_gamma: float = 0.99
    """Discount factor of DDPG's targets."""
    ddpg_tau: float = 0.005
    """Polyak factor of DDPG's target networks, every update."""
    ddpg_preactivation_penalty: float = 0.01
    """Actor loss + this x mean(pre-tanh output^2), as TD3's ``preactivation_penalty``; 0 turns it off."""
    ddpg_grad_clip: float = 100.0
    """Every gradient element is clamped to +- this before each Adam step, as TD3's ``grad_clip``; 0: off."""

    @property
    def batch_size(self) -> int:
        """``ddpg_batch_size`` (under the name every algorithm's section has)."""
        return self.ddpg_batch_size

    def validate(self) -> None:
        """One ``ValueError`` naming the first setting out of its range."""
        check(1 <= self.ddpg_batch_size <= MAX_BATCH, "ddpg_batch_size", self.ddpg_batch_size, f"1 to {MAX_BATCH:,}")
        check(0 <= self.ddpg_gamma <= 1, "ddpg_gamma", self.ddpg_gamma, "in [0, 1]")
        check(0 < self.ddpg_tau <= 1, "ddpg_tau", self.ddpg_tau, "in (0, 1]")
        penalty = self.ddpg_preactivation_penalty
        check(penalty >= 0, "ddpg_preactivation_penalty", penalty, ">= 0")
        check(self.ddpg_grad_clip >= 0, "ddpg_grad_clip", self.ddpg_grad_clip, ">= 0 (0: no clamp)")


class DDPGAgent(TD3Agent):
    """A TD3 agent with one critic, saved as kind ``"ddpg"``."""

    KIND = "ddpg"

    def __init__(self, *args, n_critics: int = 1, **kwargs) -> None:
        super().__init__(*args, n_critics=n_critics, **kwargs)


class DDPG(TD3):
    """DDPG members: an actor and one critic each, trained by TD3's update with a policy delay of 1 and no target
    smoothing (its reference backend only: the stacked and fused TD3 kernels are written for twin critics)."""

    agent_class = DDPGAgent
    settings = DDPGConfig
    n_critics = 1
    auto = False
    backends = ("sequential",)

    @property
    def update_settings(self) -> TD3Config:
        """TD3's update with DDPG's settings: ``policy_delay=1``, no target smoothing."""
        d = self.cfg.ddpg
        return TD3Config(
            gamma=d.ddpg_gamma,
            tau=d.ddpg_tau,
            policy_noise=0.0,
            noise_clip=0.0,
            policy_delay=1,
            batch_size=d.ddpg_batch_size,
            preactivation_penalty=d.ddpg_preactivation_penalty,
            grad_clip=d.ddpg_grad_clip,
        )


__all__ = ["DDPG", "DDPGAgent", "DDPGConfig"]
