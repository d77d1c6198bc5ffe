"""SAC's settings: the ``sac`` section of a run's configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass

from autorl_gym.choices import MAX_BATCH
from autorl_gym.coercion import check


@dataclass
class SACConfig:
    """SAC's settings (``algorithm="sac"``; Haarnoja et al., 2018, v2): Stable-Baselines3's defaults. Its members'
    architecture, activation and start actor and critic learning rates are the population's."""

    sac_batch_size: int = 256
    """Transitions per SAC gradient step."""
    sac_gamma: float = 0.99
    """Discount factor of SAC's targets."""
    sac_tau: float = 0.005
    """Polyak factor of SAC's target critics, every update."""
    alpha_lr: float = 3e-4
    """Start Adam learning rate of the entropy coefficient (``log_alpha``; the hyperparameter operator may change
    it, as the actor's and the critics')."""
    init_alpha: float = 1.0
    """The entropy coefficient ``alpha`` a new member starts with (tuned from there towards the target entropy)."""
    target_entropy: float | None = None
    """The entropy the coefficient is tuned towards; ``None``: ``-|A|``, minus the action dimensions."""

    @property
    def batch_size(self) -> int:
        """``sac_batch_size`` (under the name the grouped trainers read)."""
        return self.sac_batch_size

    def validate(self) -> None:
        """One ``ValueError`` naming the first setting out of its range."""
        check(1 <= self.sac_batch_size <= MAX_BATCH, "sac_batch_size", self.sac_batch_size, f"1 to {MAX_BATCH:,}")
        check(0 <= self.sac_gamma <= 1, "sac_gamma", self.sac_gamma, "in [0, 1]")
        check(0 < self.sac_tau <= 1, "sac_tau", self.sac_tau, "in (0, 1]")
        check(self.alpha_lr > 0, "alpha_lr", self.alpha_lr, "> 0")
        alpha = self.init_alpha
        check(alpha > 0 and math.isfinite(alpha), "init_alpha", alpha, "a finite number > 0")
        te = self.target_entropy
        check(te is None or math.isfinite(te), "target_entropy", te, "None (-|A|) or a finite number")
