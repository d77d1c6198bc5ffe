"""TD3 (Fujimoto et al., 2018), the inner off-policy algorithm of SEARL.

A :class:`TD3Agent` is one actor and two critics, each an
:class:`~autorl_gym.networks.EvolvableMLP`, plus the agent's own learning
rates. :func:`train_td3` runs one SEARL training phase: target networks are
re-created from the current networks and fresh Adam optimisers are built
(the architecture may have changed since the last phase), then ``steps``
updates of :func:`td3_update` follow.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from autorl_gym.config import TD3Config
from autorl_gym.networks import EvolvableMLP
from autorl_gym.replay import SharedReplay


class TD3Agent:
    """Actor + twin critics + learning rates of one population member.

    The actor ends in tanh, scaled to the task's action bounds ``[low, high]``.
    Critics take ``concat(obs, action)`` with the action in the task's units.
    """

    def __init__(
        self,
        obs_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        hidden_sizes,
        activation: str = "relu",
        layer_norm: bool = True,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        max_layers: int = 3,
        max_units: int = 500,
        generator: torch.Generator | None = None,
        device: str | torch.device = "cpu",
        critic_output_scale: float = 0.1,
    ) -> None:
        low = np.asarray(action_low, dtype=np.float32)
        high = np.asarray(action_high, dtype=np.float32)
        act_dim = int(low.size)
        net = dict(activation=activation, layer_norm=layer_norm, max_layers=max_layers, max_units=max_units)
        self.actor = EvolvableMLP(obs_dim, act_dim, hidden_sizes, output_activation="tanh", generator=generator, **net)
        self.critic_1 = EvolvableMLP(obs_dim + act_dim, 1, hidden_sizes, generator=generator, **net)
        self.critic_2 = EvolvableMLP(obs_dim + act_dim, 1, hidden_sizes, generator=generator, **net)
        with torch.no_grad():  # small initial Q-values, as the original code ("output_vanish")
            for critic in (self.critic_1, self.critic_2):
                critic.out.weight.mul_(critic_output_scale)
                critic.out.bias.mul_(critic_output_scale)
        self.actor_lr = float(actor_lr)
        self.critic_lr = float(critic_lr)
        self.device = torch.device(device)
        self.action_low = torch.as_tensor(low, device=self.device)
        self.action_high = torch.as_tensor(high, device=self.device)
        self.action_scale = (self.action_high - self.action_low) / 2.0
        self.action_bias = (self.action_high + self.action_low) / 2.0
        self.to(self.device)

    # ------------------------------------------------------------ structure
    @property
    def networks(self) -> dict[str, EvolvableMLP]:
        return {"actor": self.actor, "critic_1": self.critic_1, "critic_2": self.critic_2}

    def to(self, device: str | torch.device) -> TD3Agent:
        self.device = torch.device(device)
        for net in self.networks.values():
            net.to(self.device)
        for name in ("action_low", "action_high", "action_scale", "action_bias"):
            setattr(self, name, getattr(self, name).to(self.device))
        return self

    def clone(self) -> TD3Agent:
        """A deep, independent copy."""
        return copy.deepcopy(self)

    @property
    def hidden_sizes(self) -> list[int]:
        return self.actor.hidden_sizes

    def state(self) -> dict:
        """Plain data (shapes, activations, learning rates) and CPU tensors that rebuild this agent exactly."""
        return {
            "arch": {name: net.arch() for name, net in self.networks.items()},
            "actor_lr": self.actor_lr,
            "critic_lr": self.critic_lr,
            "action_low": self.action_low.cpu().tolist(),
            "action_high": self.action_high.cpu().tolist(),
            "weights": {
                name: {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
                for name, net in self.networks.items()
            },
        }

    @classmethod
    def from_state(cls, state: dict, device: str | torch.device = "cpu") -> TD3Agent:
        """Rebuild an agent written by :meth:`state`."""
        arch = state["arch"]
        actor = arch["actor"]
        agent = cls(  # a placeholder of the saved shape and caps; its networks are replaced below
            actor["in_dim"],
            np.asarray(state["action_low"], dtype=np.float32),
            np.asarray(state["action_high"], dtype=np.float32),
            actor["hidden_sizes"],
            layer_norm=actor["layer_norm"],
            actor_lr=state["actor_lr"],
            critic_lr=state["critic_lr"],
            max_layers=actor["max_layers"],
            max_units=actor["max_units"],
        )
        for name in ("actor", "critic_1", "critic_2"):
            net = EvolvableMLP(**arch[name])
            net.load_state_dict(state["weights"][name])
            setattr(agent, name, net)
        return agent.to(device)

    def parameters_finite(self) -> bool:
        """Whether every weight of every network is finite."""
        return all(bool(torch.isfinite(p).all()) for net in self.networks.values() for p in net.parameters())

    # -------------------------------------------------------------- acting
    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action in the task's units."""
        return self.actor(obs) * self.action_scale + self.action_bias

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
        """Actions for a batch of observations, with Gaussian noise of std ``noise`` x half the range, clipped."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        action = self.policy(obs_t).cpu().numpy()
        return add_exploration_noise(action, noise, rng, self.action_low.cpu().numpy(), self.action_high.cpu().numpy())


def add_exploration_noise(action, noise, rng, low, high) -> np.ndarray:
    """``action + N(0, (noise * (high - low) / 2)^2)``, clipped to the bounds."""
    if noise > 0:
        action = action + rng.normal(size=action.shape).astype(np.float32) * (noise * (high - low) / 2.0)
    return np.clip(action, low, high).astype(np.float32)


@dataclass
class TrainStats:
    """What one member's training phase did."""

    steps: int
    critic_loss: float
    actor_loss: float
    diverged: bool


def phase_stats(
    agents, steps: int, critic_sum: torch.Tensor, actor_sum: torch.Tensor, actor_updates: int
) -> list[TrainStats]:
    """Per-member :class:`TrainStats` of a stacked phase from its per-member loss sums ``(M,)``."""
    critic_mean = (critic_sum / max(steps, 1)).cpu().numpy()
    actor_mean = (actor_sum / max(actor_updates, 1)).cpu().numpy()
    stats = []
    for i, agent in enumerate(agents):
        finite = bool(np.isfinite(critic_mean[i]) and np.isfinite(actor_mean[i]))
        stats.append(
            TrainStats(
                steps=steps,
                critic_loss=float(critic_mean[i]),
                actor_loss=float(actor_mean[i]),
                diverged=not (finite and agent.parameters_finite()),
            )
        )
    return stats


def critic_input(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    return torch.cat([obs, action], dim=-1)


# The fused Adam kernel does the whole step in one call; on small networks the
# default per-tensor loop costs more than the matmuls.
ADAM_KWARGS = {"fused": True}


class TD3Learner:
    """The state of one training phase: target networks and optimisers, re-created from the agent."""

    def __init__(self, agent: TD3Agent) -> None:
        self.agent = agent
        self.actor_target = copy.deepcopy(agent.actor).requires_grad_(False)
        self.critic_1_target = copy.deepcopy(agent.critic_1).requires_grad_(False)
        self.critic_2_target = copy.deepcopy(agent.critic_2).requires_grad_(False)
        self.actor_params = list(agent.actor.parameters())
        self.critic_params = list(agent.critic_1.parameters()) + list(agent.critic_2.parameters())
        self.actor_optimizer = torch.optim.Adam(self.actor_params, lr=agent.actor_lr, **ADAM_KWARGS)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=agent.critic_lr, **ADAM_KWARGS)
        self.online = [agent.actor, agent.critic_1, agent.critic_2]
        self.targets = [self.actor_target, self.critic_1_target, self.critic_2_target]
        self.online_params = [p for net in self.online for p in net.parameters()]
        self.target_params = [p for net in self.targets for p in net.parameters()]


def td3_update(
    learner: TD3Learner,
    batch: dict[str, torch.Tensor],
    cfg: TD3Config,
    update_actor: bool,
    generator: torch.Generator | None,
    noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One TD3 gradient step on ``batch``; returns (critic loss, actor loss or None).

    ``noise``: the raw ``N(0, 1)`` draws for target-policy smoothing, shaped like
    the batch's actions; drawn from ``generator`` when None.
    """
    agent = learner.agent
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    next_obs, terminated = batch["next_obs"], batch["terminated"]

    # Target: clipped double-Q with target policy smoothing.
    with torch.no_grad():
        if noise is None:
            noise = torch.randn(actions.shape, generator=generator, device=actions.device)
        noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip) * agent.action_scale
        next_actions = learner.actor_target(next_obs) * agent.action_scale + agent.action_bias
        next_actions = (next_actions + noise).clamp(agent.action_low, agent.action_high)
        next_in = critic_input(next_obs, next_actions)
        next_q = torch.min(learner.critic_1_target(next_in), learner.critic_2_target(next_in)).squeeze(-1)
        target_q = rewards + cfg.gamma * (1.0 - terminated) * next_q

    # Twin-Q regression.
    q_in = critic_input(obs, actions)
    q1 = agent.critic_1(q_in).squeeze(-1)
    q2 = agent.critic_2(q_in).squeeze(-1)
    critic_loss = nn.functional.mse_loss(q1, target_q) + nn.functional.mse_loss(q2, target_q)
    learner.critic_optimizer.zero_grad()
    critic_loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_value_(learner.critic_params, cfg.grad_clip)
    learner.critic_optimizer.step()

    if not update_actor:
        return critic_loss.detach(), None

    # Delayed deterministic policy gradient through critic 1, then soft target updates.
    actor_loss = -agent.critic_1(critic_input(obs, agent.policy(obs))).mean()
    learner.actor_optimizer.zero_grad()
    actor_loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_value_(learner.actor_params, cfg.grad_clip)
    learner.actor_optimizer.step()
    with torch.no_grad():
        torch._foreach_lerp_(learner.target_params, learner.online_params, cfg.tau)
    return critic_loss.detach(), actor_loss.detach()


def batch_to_torch(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v).to(device, non_blocking=True) for k, v in batch.items()}


DRAW_BLOCK = 100  # updates whose batch indices and noise are drawn in one call


def phase_draws(
    replay: SharedReplay, seed: int, steps: int, batch_size: int, action_dim: int, device: torch.device
) -> Iterator[tuple[int, np.ndarray, torch.Tensor]]:
    """One member's random draws for a training phase of ``steps`` updates, from ``seed``.

    Yields ``(first update, batch indices (n, batch_size), raw target-policy
    noise (n, batch_size, action_dim))`` per block of ``n <= DRAW_BLOCK``
    updates: one numpy and one torch call per block. Every trainer backend
    draws through this, so a member's batches and noise do not depend on the
    backend.
    """
    rng = np.random.default_rng(seed)
    generator = torch.Generator(device=device).manual_seed(int(seed))
    for start in range(0, steps, DRAW_BLOCK):
        n = min(DRAW_BLOCK, steps - start)
        noise = torch.randn((n, batch_size, action_dim), generator=generator, device=device)
        yield start, replay.sample_indices((n, batch_size), rng), noise


def stacked_draws(
    replay: SharedReplay, seeds, steps: int, batch_size: int, action_dim: int, device: torch.device
) -> Iterator[tuple[int, dict[str, torch.Tensor], torch.Tensor]]:
    """The draws of a stacked phase, update by update: ``(update index, batch, raw noise)``.

    The batch's tensors and the noise ``(M, B, action_dim)`` have one row per
    member, each drawn by the member's own :func:`phase_draws` from its seed.
    """
    draws = [phase_draws(replay, s, steps, batch_size, action_dim, device) for s in seeds]
    for blocks in zip(*draws):  # one block of updates, every member's draws
        start = blocks[0][0]
        indices = np.stack([idx for _, idx, _ in blocks], axis=1)  # (n, M, B)
        noises = torch.stack([noise for _, _, noise in blocks], dim=1)  # (n, M, B, act)
        for k in range(len(indices)):
            yield start + k, batch_to_torch(replay.gather(indices[k]), device), noises[k]


def train_td3(agent: TD3Agent, replay: SharedReplay, steps: int, cfg: TD3Config, seed: int) -> TrainStats:
    """One SEARL training phase of ``steps`` TD3 updates with batches from ``replay``.

    ``seed`` fixes the batch indices and the target-policy noise (see
    :func:`phase_draws`), so the result does not depend on which trainer
    backend ran it.
    """
    learner = TD3Learner(agent)
    action_dim = agent.action_scale.numel()
    critic_sum = torch.zeros((), device=agent.device)
    actor_sum = torch.zeros((), device=agent.device)
    actor_updates = 0
    for start, indices, noises in phase_draws(replay, seed, steps, cfg.batch_size, action_dim, agent.device):
        for k in range(len(indices)):
            batch = batch_to_torch(replay.gather(indices[k]), agent.device)
            update_actor = (start + k + 1) % cfg.policy_delay == 0
            critic_loss, actor_loss = td3_update(learner, batch, cfg, update_actor, None, noise=noises[k])
            critic_sum += critic_loss
            if actor_loss is not None:
                actor_sum += actor_loss
                actor_updates += 1
    critic_mean = float(critic_sum) / max(steps, 1)
    actor_mean = float(actor_sum) / max(actor_updates, 1)
    finite = np.isfinite(critic_mean) and np.isfinite(actor_mean)
    diverged = not (finite and agent.parameters_finite())
    return TrainStats(steps=steps, critic_loss=critic_mean, actor_loss=actor_mean, diverged=diverged)
