"""TD3's settings: the ``td3`` section of a run's configuration."""

from __future__ import annotations

from dataclasses import dataclass

from autorl_gym.choices import MAX_BATCH
from autorl_gym.coercion import check


@dataclass
class TD3Config:
    """TD3 (Fujimoto et al. 2018) as configured in the paper's appendix F."""

    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak factor of the soft target update."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise (relative to half the action range)."""
    noise_clip: float = 0.5
    """Clip of the target policy smoothing noise (relative to half the action range)."""
    policy_delay: int = 2
    """The actor and the targets are updated every ``policy_delay`` critic updates."""
    batch_size: int = 100
    """Transitions per gradient step, sampled uniformly from the shared replay."""
    preactivation_penalty: float = 0.01
    """Actor loss + this x mean(pre-tanh output^2) (not in the original code): in float32 tanh is exactly flat past
    |x| ~ 9, so an actor pushed there (e.g. by an activation mutation) has no gradient left and never learns back;
    the penalty's gradient does not vanish there (docs/algorithms.md, "Results behind the deviations"). 0 turns it
    off."""
    grad_clip: float = 100.0
    """Every gradient element is clamped to +- this before each Adam step (actor and critics, as the original code's
    100); 0 turns it off."""

    def validate(self) -> None:
        """One ``ValueError`` naming the first setting out of its range."""
        check(0 <= self.gamma <= 1, "gamma", self.gamma, "in [0, 1]")
        check(0 < self.tau <= 1, "tau", self.tau, "in (0, 1]")
        check(self.policy_noise >= 0, "policy_noise", self.policy_noise, ">= 0")
        check(self.noise_clip >= 0, "noise_clip", self.noise_clip, ">= 0")
        check(self.policy_delay >= 1, "policy_delay", self.policy_delay, ">= 1")
        check(1 <= self.batch_size <= MAX_BATCH, "batch_size", self.batch_size, f"1 to {MAX_BATCH:,}")
        check(self.preactivation_penalty >= 0, "preactivation_penalty", self.preactivation_penalty, ">= 0")
        check(self.grad_clip >= 0, "grad_clip", self.grad_clip, ">= 0 (0: no clamp)")
