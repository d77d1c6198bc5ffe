"""SAC as an inner algorithm of SEARL (the registry's ``"sac"``): its members, replay and trainer backends."""

from __future__ import annotations

import math
from typing import Any

import autorl_gym.algorithms.td3 as td3
from autorl_gym.algorithms.sac.agent import SACAgent
from autorl_gym.algorithms.sac.settings import SACConfig
from autorl_gym.algorithms.sac.trainers import FusedSACTrainer, SequentialSACTrainer, StackedSACTrainer
from autorl_gym.algorithms.td3 import ActorCritic, resolve_trainer
from autorl_gym.devices import check_device
from autorl_gym.trainers import Trainer, with_precision


class SAC(ActorCritic):
    """SAC members for continuous actions (``algorithm="sac"``; ``"auto"`` keeps TD3, the paper's choice)."""

    agent_class = SACAgent
    settings = SACConfig
    auto = False
    backends = ("sequential", "stacked", "fused")
    actor_outputs = 2  # a mean and a log-std per action dimension

    @classmethod
    def auto_trainer(cls, device, population_size: int, pixels: bool) -> str:
        """``"fused"`` on a CPU where the kernels build (for one agent alone too: docs/speed.md, SAC training); else
        the stacked update from 2 members on, the reference for one agent alone."""
        if check_device(device).type == "cpu" and td3.backends.fused_available():
            return "fused"
        return "stacked" if population_size >= 2 else "sequential"

    @classmethod
    def check_backend(cls, name: str, device) -> str:
        """``"fused"`` needs a CPU and its kernels: TD3's check (one clear error otherwise)."""
        return resolve_trainer(name, device)

    @classmethod
    def default_exploration(cls) -> float:
        return 1.0  # sample the policy

    @classmethod
    def check_saved_agent(cls, agent: dict[str, Any]) -> None:
        log_alpha = agent.get("log_alpha")
        if isinstance(log_alpha, bool) or not isinstance(log_alpha, (int, float)) or not math.isfinite(log_alpha):
            raise ValueError(f"the SAC agent's log_alpha {log_alpha!r} is not a finite number")
        actor, critic = agent["arch"]["actor"], agent["arch"]["critic_1"]
        if actor["out_dim"] % 2 or critic["in_dim"] - actor["out_dim"] // 2 != actor["in_dim"]:
            raise ValueError("the SAC actor's outputs do not match its critics' action inputs")

    @property
    def exploration(self) -> float:
        return 1.0  # evaluation samples the policy (exploration_noise is TD3's)

    def agent_settings(self, start: dict[str, Any]) -> dict[str, Any]:
        s = self.cfg.sac
        return {"alpha_lr": start.get("alpha_lr", s.alpha_lr), "log_alpha": math.log(s.init_alpha)}

    def make_trainer(self) -> Trainer:
        run = self.cfg.run
        if run.trainer == "stacked":
            trainer = StackedSACTrainer(self.cfg.sac)
        elif run.trainer == "fused":
            trainer = FusedSACTrainer(self.cfg.sac)
        else:
            trainer = SequentialSACTrainer(self.cfg.sac, keep_learner=not run.reset_learner)
        return with_precision(trainer, run.device, run.tf32)
