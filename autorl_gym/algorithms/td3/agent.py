"""TD3 (Fujimoto et al., 2018), the inner off-policy algorithm of SEARL: the readable reference.

A :class:`TD3Agent` is one actor and ``n_critics`` critics (TD3's two; DDPG's one), each an
:class:`~autorl_gym.networks.EvolvableMLP`, plus the agent's own learning
rates. :class:`TD3Learner` is the state of one SEARL training phase (target
networks re-created from the current networks, fresh Adam optimisers: the
architecture may have changed since the last phase), and :func:`td3_update`
is one gradient step, top to bottom. The phase loop is :mod:`~autorl_gym.algorithms.td3.sequential`; the faster
backends are :mod:`~autorl_gym.algorithms.td3.stacked` and :mod:`~autorl_gym.algorithms.td3.fused`.
"""

from __future__ import annotations

import copy
import functools
import operator

import numpy as np
import torch
from torch import nn

from autorl_gym.algorithms.learner import ADAM_KWARGS, learner_state, restore_networks
from autorl_gym.algorithms.td3.settings import TD3Config
from autorl_gym.networks import EvolvableMLP


class TD3Agent:
    """Actor + ``n_critics`` critics (TD3's twins by default) + learning rates of one population member.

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
        critic_output_scale: float | None = 0.1,
        n_critics: int = 2,
    ) -> None:
        low = np.asarray(action_low, dtype=np.float32)
        high = np.asarray(action_high, dtype=np.float32)
        act_dim = int(low.size)
        net = dict(activation=activation, layer_norm=layer_norm, max_layers=max_layers, max_units=max_units)
        self.actor = EvolvableMLP(
            obs_dim, self.ACTOR_OUTPUTS * act_dim, hidden_sizes, output_activation=self.ACTOR_OUTPUT_ACTIVATION,
            generator=generator, **net,
        )  # fmt: skip
        self.n_critics = int(n_critics)
        for name in critic_names(n_critics):
            setattr(self, name, EvolvableMLP(obs_dim + act_dim, 1, hidden_sizes, generator=generator, **net))
        if critic_output_scale is not None:
            with torch.no_grad():  # small initial Q-values, as the original code ("output_vanish")
                for critic in self.critics:
                    critic.out.weight.mul_(critic_output_scale)
                    critic.out.bias.mul_(critic_output_scale)
        self.actor_lr = float(actor_lr)
        self.critic_lr = float(critic_lr)
        self.device = torch.device(device)
        self.learner: TD3Learner | None = None
        """The learner kept from the last training phase (``RunConfig.reset_learner=False``), else ``None``."""
        self.action_low = torch.as_tensor(low, device=self.device)
        self.action_high = torch.as_tensor(high, device=self.device)
        self.action_scale = (self.action_high - self.action_low) / 2.0
        self.action_bias = (self.action_high + self.action_low) / 2.0
        self.to(self.device)

    KIND = "td3"
    """The registry name of its algorithm (a saved agent's ``kind``)."""
    ACTOR_OUTPUTS = 1
    """Actor outputs per action dimension: the action (SAC's: its mean and ``log_std``)."""
    ACTOR_OUTPUT_ACTIVATION: str | None = "tanh"
    """The actor's output activation (tanh, scaled to the action bounds; SAC's: none, it squashes a sample)."""
    LEARNING_RATES: tuple[str, ...] = ("actor_lr", "critic_lr")
    """The learning rates the hyperparameter operator may change."""
    SHARED_ACTIVATION = False
    """The activation operator draws a new activation for each network on its own (actor, each critic)."""

    @property
    def gaussian_networks(self) -> list[EvolvableMLP]:
        """The networks whose weight matrices the gaussian operator may perturb: the actor's (ERL's, the paper's)."""
        return [self.actor]

    # ------------------------------------------------------------ structure
    @property
    def critics(self) -> list[EvolvableMLP]:
        """Its critics, ``critic_1`` to ``critic_<n>``."""
        return [getattr(self, name) for name in critic_names(self.n_critics)]

    @property
    def networks(self) -> dict[str, EvolvableMLP]:
        return {"actor": self.actor, **{f"critic_{i + 1}": net for i, net in enumerate(self.critics)}}

    @property
    def policy_net(self) -> EvolvableMLP:
        """The network the architecture operator reads sizes from: the actor (also :attr:`gaussian_networks`)."""
        return self.actor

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
            "kind": self.KIND,
            "arch": {name: net.arch() for name, net in self.networks.items()},
            "actor_lr": self.actor_lr,
            "critic_lr": self.critic_lr,
            "action_low": self.action_low.cpu().tolist(),
            "action_high": self.action_high.cpu().tolist(),
            "weights": {
                name: {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
                for name, net in self.networks.items()
            },
            "learner": None if self.learner is None else learner_state(self.learner),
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
            n_critics=len(arch) - 1,
            **cls.saved_settings(state),
        )
        return restore_networks(agent, state, tuple(arch), device)

    @classmethod
    def saved_settings(cls, state: dict) -> dict:
        """The constructor arguments beyond TD3's that :meth:`state` wrote (SAC: its entropy coefficient)."""
        return {}

    def trained_state(self) -> dict:
        """Nothing but the weights and the learner changes in a training phase."""
        return {}

    def load_trained_state(self, state: dict) -> None:
        """Nothing to take over (see :meth:`trained_state`)."""

    def make_learner(self) -> TD3Learner:
        """A fresh learner: target networks copied from the current networks, new Adam optimisers."""
        return TD3Learner(self)

    def parameters_finite(self) -> bool:
        """Whether every weight of every network is finite."""
        return all(bool(torch.isfinite(p).all()) for net in self.networks.values() for p in net.parameters())

    # -------------------------------------------------------------- acting
    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action in the task's units."""
        return self.actor(obs) * self.action_scale + self.action_bias

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """Actions for a batch of observations, with Gaussian noise of std ``noise`` x half the range, clipped
        (``None`` or 0: noise-free)."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        return self.act_from_output(self.actor(obs_t), noise, rng)

    @torch.no_grad()
    def act_from_output(self, output: torch.Tensor, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """:meth:`act` given the actor's output for the batch (a lockstep evaluation computes it for many members
        in one stacked pass)."""
        action = (output * self.action_scale + self.action_bias).cpu().numpy()
        low, high = self.action_low.cpu().numpy(), self.action_high.cpu().numpy()
        return add_exploration_noise(action, noise or 0.0, rng, low, high)


def add_exploration_noise(action, noise, rng, low, high) -> np.ndarray:
    """``action + N(0, (noise * (high - low) / 2)^2)``, clipped to the bounds."""
    if noise > 0:
        action = action + rng.normal(size=action.shape).astype(np.float32) * (noise * (high - low) / 2.0)
    return np.clip(action, low, high).astype(np.float32)


def critic_input(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    return torch.cat([obs, action], dim=-1)


def critic_names(n_critics: int) -> tuple[str, ...]:
    """``critic_1`` to ``critic_<n_critics>``: the names of an actor-critic agent's critics."""
    return tuple(f"critic_{i + 1}" for i in range(n_critics))


class TD3Learner:
    """The state of a training phase: target networks and optimisers, made from the agent (SEARL makes them anew
    every phase; :mod:`~autorl_gym.algorithms.learner` keeps them where ``reset_learner`` is off)."""

    def __init__(self, agent: TD3Agent) -> None:
        self.agent = agent
        self.actor_target = copy.deepcopy(agent.actor).requires_grad_(False)
        self.critic_targets = [copy.deepcopy(critic).requires_grad_(False) for critic in agent.critics]
        for name, target in zip(critic_names(agent.n_critics), self.critic_targets):
            setattr(self, f"{name}_target", target)  # critic_1_target, ...
        self.actor_params = list(agent.actor.parameters())
        self.critic_params = [p for critic in agent.critics for p in critic.parameters()]
        self.actor_optimizer = torch.optim.Adam(self.actor_params, lr=agent.actor_lr, **ADAM_KWARGS)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=agent.critic_lr, **ADAM_KWARGS)
        self.online = [agent.actor, *agent.critics]
        self.targets = [self.actor_target, *self.critic_targets]
        self.online_params = [p for net in self.online for p in net.parameters()]
        self.target_params = [p for net in self.targets for p in net.parameters()]

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.actor_optimizer, self.critic_optimizer]

    def learning_rates(self) -> list[float]:
        """The agent's current rate of each of :attr:`optimizers`."""
        return [self.agent.actor_lr, self.agent.critic_lr]


def td3_update(
    learner: TD3Learner,
    batch: dict[str, torch.Tensor],
    cfg: TD3Config,
    update_actor: bool,
    noise: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One TD3 gradient step on ``batch``; returns (critic loss, actor loss or None).

    ``noise``: the raw ``N(0, 1)`` draws for target-policy smoothing, shaped like
    the batch's actions (a trainer draws them per member from its seed:
    :func:`autorl_gym.trainers.phase.phase_draws`).
    """
    agent = learner.agent
    obs, actions, rewards = batch["obs"], batch["actions"], batch["rewards"]
    next_obs, terminated = batch["next_obs"], batch["terminated"]

    # Target: clipped double-Q (the least of the critics' targets) with target policy smoothing.
    with torch.no_grad():
        noise = (noise * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip) * agent.action_scale
        next_actions = learner.actor_target(next_obs) * agent.action_scale + agent.action_bias
        next_actions = (next_actions + noise).clamp(agent.action_low, agent.action_high)
        next_in = critic_input(next_obs, next_actions)
        next_q = functools.reduce(torch.min, [target(next_in) for target in learner.critic_targets]).squeeze(-1)
        target_q = rewards + cfg.gamma * (1.0 - terminated) * next_q

    # Twin-Q regression (every critic on the same target).
    q_in = critic_input(obs, actions)
    losses = [nn.functional.mse_loss(critic(q_in).squeeze(-1), target_q) for critic in agent.critics]
    critic_loss = functools.reduce(operator.add, losses)
    learner.critic_optimizer.zero_grad()
    critic_loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_value_(learner.critic_params, cfg.grad_clip)
    learner.critic_optimizer.step()

    if not update_actor:
        return critic_loss.detach(), None

    # Delayed deterministic policy gradient through critic 1, then soft target updates.
    pre = agent.actor.pre_output(obs)
    pi = torch.tanh(pre) * agent.action_scale + agent.action_bias
    actor_loss = -agent.critic_1(critic_input(obs, pi)).mean()
    if cfg.preactivation_penalty > 0:  # keeps a gradient where tanh is flat (see TD3Config.preactivation_penalty)
        actor_loss = actor_loss + cfg.preactivation_penalty * pre.square().mean()
    learner.actor_optimizer.zero_grad()
    actor_loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_value_(learner.actor_params, cfg.grad_clip)
    learner.actor_optimizer.step()
    with torch.no_grad():
        torch._foreach_lerp_(learner.target_params, learner.online_params, cfg.tau)
    return critic_loss.detach(), actor_loss.detach()
