"""Rainbow-style DQN (Hessel et al., 2018) for ``Discrete`` actions, without prioritised replay (as SEARL): the
readable reference.

A :class:`DQNAgent` is one Q-function of evolvable MLPs and its learning rate;
each part of Rainbow except prioritised replay can be switched off: dueling
streams, NoisyNet layers, the C51 categorical return distribution; n-step
returns are prepared in the replay by :func:`n_step_transitions` and double
Q-learning is a setting of the update (:class:`~autorl_gym.algorithms.dqn.settings.DQNConfig`).
:class:`DQNLearner` is the state of one SEARL training phase (target networks
re-created from the current networks, a fresh Adam optimiser: the architecture
may have changed since the last phase), and :func:`dqn_update` is one gradient
step, top to bottom. The phase loop lives in :mod:`autorl_gym.algorithms.dqn.sequential`.

The whole Rainbow-style agent and its update are in this one file, to be read top to
bottom as the reference the stacked backend is tested against.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn

from autorl_gym.algorithms.dqn.settings import DQNConfig
from autorl_gym.algorithms.learner import ADAM_KWARGS, learner_state, restore_networks
from autorl_gym.cnn import EvolvableCNN, adapt_linear_input
from autorl_gym.networks import EvolvableMLP

SETTINGS: tuple[str, ...] = (
    "obs_dim", "n_actions", "hidden_sizes", "activation", "layer_norm", "lr", "max_layers", "max_units",
    "dueling", "noisy", "noisy_std", "distributional", "atoms", "v_min", "v_max", "pixels",
)  # fmt: skip
"""The :class:`DQNAgent` constructor's settings that :meth:`DQNAgent.state` records (all but generator, device)."""


class DQNAgent:
    """The Q-networks + learning rate of one population member.

    Dueling: a ``value`` network (``atoms`` outputs, 1 without C51) and an
    ``advantage`` network (``n_actions x atoms``, ``n_actions`` without C51),
    combined per atom as ``value + advantage - mean over actions of advantage``;
    otherwise one ``q`` network (``n_actions x atoms`` or ``n_actions``). Every
    network is an :class:`EvolvableMLP` of the same hidden sizes (the
    architecture operator grows them alike). With C51 the combined outputs are
    logits of a categorical distribution over :attr:`support` (``atoms`` evenly
    spaced values in ``[v_min, v_max]``), softmaxed over the atoms; the Q-value
    is its expectation.

    For the rest of the system a DQN agent is an :class:`~autorl_gym.algorithms.base.Agent`:
    :attr:`policy_net` is the network the architecture operator reads the
    sizes from (``advantage`` or ``q``), :attr:`gaussian_networks` those the
    gaussian operator perturbs (every stream), :attr:`LEARNING_RATES` the one
    learning rate the hyperparameter operator may change, :attr:`lr` (the
    Q-networks' one Adam optimiser's).
    """

    KIND = "dqn"
    """The registry name of its algorithm (a saved agent's ``kind``)."""
    LEARNING_RATES: tuple[str, ...] = ("lr",)
    SHARED_ACTIVATION = True
    """The activation operator draws one new activation for the whole Q-function (every stream and the torso), as
    the original code: they compute one function together."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden_sizes,
        activation: str = "relu",
        layer_norm: bool = True,
        lr: float = 1e-3,
        max_layers: int = 3,
        max_units: int = 500,
        generator: torch.Generator | None = None,
        device: str | torch.device = "cpu",
        dueling: bool = True,
        noisy: bool = True,
        noisy_std: float = 0.5,
        distributional: bool = True,
        atoms: int = 51,
        v_min: float = -10.0,
        v_max: float = 10.0,
        pixels: dict | None = None,
    ) -> None:
        if int(n_actions) < 1:
            raise ValueError(f"invalid n_actions={n_actions!r}: must be >= 1")
        if distributional and (int(atoms) < 2 or not float(v_min) < float(v_max)):
            raise ValueError(f"invalid C51 support: atoms={atoms!r} must be >= 2 and v_min={v_min!r} < v_max={v_max!r}")
        self.obs_dim, self.n_actions = int(obs_dim), int(n_actions)
        self.layer_norm = bool(layer_norm)
        self.max_layers, self.max_units = int(max_layers), int(max_units)
        self.dueling, self.noisy, self.noisy_std = bool(dueling), bool(noisy), float(noisy_std)
        self.distributional = bool(distributional)
        self.atoms, self.v_min, self.v_max = int(atoms), float(v_min), float(v_max)
        width = self.atoms if self.distributional else 1  # outputs per action
        net = dict(
            activation=activation, layer_norm=layer_norm, max_layers=max_layers, max_units=max_units,
            generator=generator, noisy=noisy, noisy_std=noisy_std,
        )  # fmt: skip
        # Pixels: a convolutional torso shared by the streams (``pixels``: EvolvableCNN's settings, as its arch()).
        self.torso: EvolvableCNN | None = None
        features = obs_dim
        if pixels is not None:
            cnn = {"activation": activation, **pixels}
            self.torso = EvolvableCNN(generator=generator, **cnn)
            features = self.torso.out_features
        if self.dueling:
            self.network_names: tuple[str, ...] = ("value", "advantage")
            self.value = EvolvableMLP(features, width, hidden_sizes, **net)
            self.advantage = EvolvableMLP(features, self.n_actions * width, hidden_sizes, **net)
        else:
            self.network_names = ("q",)
            self.q = EvolvableMLP(features, self.n_actions * width, hidden_sizes, **net)
        self.lr = float(lr)
        self.device = torch.device(device)
        self.support = torch.linspace(self.v_min, self.v_max, self.atoms) if self.distributional else None
        self.learner: DQNLearner | None = None
        """The learner kept from the last training phase (``RunConfig.reset_learner=False``), else ``None``."""
        self.to(self.device)

    # ------------------------------------------------------------ structure
    @property
    def networks(self) -> dict[str, EvolvableMLP]:
        return {name: getattr(self, name) for name in self.network_names}

    @property
    def policy_net(self) -> EvolvableMLP:
        """The network whose sizes the architecture operator reads (every stream has them)."""
        return self.advantage if self.dueling else self.q

    @property
    def gaussian_networks(self) -> list[EvolvableMLP]:
        """The networks whose weight matrices (the noisy layers' means) the gaussian operator may perturb: every
        stream's, as the original code perturbs every matrix of the network."""
        return list(self.networks.values())

    @property
    def hidden_sizes(self) -> list[int]:
        return self.policy_net.hidden_sizes

    def to(self, device: str | torch.device) -> DQNAgent:
        self.device = torch.device(device)
        for net in self.networks.values():
            net.to(self.device)
        if self.torso is not None:
            self.torso.to(self.device)
        if self.support is not None:
            self.support = self.support.to(self.device)
        return self

    def clone(self) -> DQNAgent:
        """A deep, independent copy."""
        return copy.deepcopy(self)

    def settings(self) -> dict:
        """The constructor's settings (hidden sizes and activation: the current ones of :attr:`policy_net`)."""
        return {
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "hidden_sizes": self.hidden_sizes,
            "activation": self.policy_net.activation,
            "layer_norm": self.layer_norm,
            "lr": self.lr,
            "max_layers": self.max_layers,
            "max_units": self.max_units,
            "dueling": self.dueling,
            "noisy": self.noisy,
            "noisy_std": self.noisy_std,
            "distributional": self.distributional,
            "atoms": self.atoms,
            "v_min": self.v_min,
            "v_max": self.v_max,
            "pixels": None if self.torso is None else self.torso.arch(),
        }

    def state(self) -> dict:
        """Plain data (settings, shapes, activations, learning rate) and CPU tensors that rebuild this agent exactly
        (the current noise is not part of it: a rebuilt agent is noise-free)."""
        nets = {**self.networks, **({"torso": self.torso} if self.torso is not None else {})}
        return {
            "kind": self.KIND,
            **self.settings(),
            "arch": {name: net.arch() for name, net in self.networks.items()},
            "weights": {
                name: {k: v.detach().cpu().clone() for k, v in net.state_dict().items()} for name, net in nets.items()
            },
            "learner": None if self.learner is None else learner_state(self.learner),
        }

    @classmethod
    def from_state(cls, state: dict, device: str | torch.device = "cpu") -> DQNAgent:
        """Rebuild an agent written by :meth:`state`."""
        if state.get("kind") != "dqn":
            raise ValueError(f"not a DQN agent state: kind={state.get('kind')!r}")
        # a placeholder of the saved shape and caps; its networks are replaced below
        agent = cls(**{k: state.get(k) for k in SETTINGS})
        if agent.torso is not None:
            agent.torso.load_state_dict(state["weights"]["torso"])
        return restore_networks(agent, state, agent.network_names, device)

    def trained_state(self) -> dict:
        """Nothing but the weights and the learner changes in a training phase."""
        return {}

    def load_trained_state(self, state: dict) -> None:
        """Nothing to take over (see :meth:`trained_state`)."""

    def make_learner(self) -> DQNLearner:
        """A fresh learner: target networks copied from the current networks, new Adam optimisers."""
        return DQNLearner(self)

    def set_support(self, v_min: float, v_max: float) -> None:
        """Put the C51 atoms on ``[v_min, v_max]`` (before the first training phase: the logits keep their
        meaning only as atom indices)."""
        if not float(v_min) < float(v_max):
            raise ValueError(f"invalid C51 support: v_min={v_min!r} must be < v_max={v_max!r}")
        self.v_min, self.v_max = float(v_min), float(v_max)
        if self.distributional:
            self.support = torch.linspace(self.v_min, self.v_max, self.atoms, device=self.device)

    def parameters_finite(self) -> bool:
        """Whether every weight (means and noise scales) of every network is finite."""
        nets = [*self.networks.values(), *([self.torso] if self.torso is not None else [])]
        return all(bool(torch.isfinite(p).all()) for net in nets for p in net.parameters())

    # ------------------------------------------------------------- mutation
    TORSO_CHANGES: tuple[str, ...] = ("add_layer", "add_channels", "change_kernel")

    def mutate_torso(self, rng: np.random.Generator, change: str | None = None) -> dict:
        """One of the torso's changes (``change``, or uniform among :attr:`TORSO_CHANGES`); when it changes the
        number of features, every stream's first layer is adapted (:func:`~autorl_gym.cnn.adapt_linear_input`:
        the old columns kept). Returns the torso's record with ``change`` prefixed ``cnn_`` (``cnn_none`` with a
        ``reason`` where it could not apply: nothing changed)."""
        if self.torso is None:
            raise ValueError("mutate_torso: this agent has no convolutional torso (not a pixel task)")
        if change is None:
            change = self.TORSO_CHANGES[int(rng.integers(len(self.TORSO_CHANGES)))]
        elif change not in self.TORSO_CHANGES:
            raise ValueError(f"invalid torso change={change!r}: must be one of {self.TORSO_CHANGES}")
        record = getattr(self.torso, change)(rng)
        before, after = record["out_features"]
        if before != after:
            generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
            for net in self.networks.values():
                net.hidden[0] = adapt_linear_input(net.hidden[0], after, generator)
                net.in_dim = after
        return {**record, "change": f"cnn_{record['change']}"}

    # ---------------------------------------------------------------- noise
    def sample_noise(self, generator: torch.Generator | None) -> None:
        """Fresh NoisyNet noise in every network, in :attr:`networks` order (a no-op when not ``noisy``)."""
        for net in self.networks.values():
            net.sample_noise(generator)

    def clear_noise(self) -> None:
        """Switch the noise off in every network: the noise-free Q-function."""
        for net in self.networks.values():
            net.clear_noise()

    # ------------------------------------------------------------ Q-values
    def features(self, obs: torch.Tensor, torso: EvolvableCNN | None = None) -> torch.Tensor:
        """What the streams read: the observation vector, or for pixels the torso's features of the frames
        (uint8 or float 0..255, scaled by 1/255 here)."""
        if self.torso is None:
            return obs
        return (torso if torso is not None else self.torso)(obs.float() / 255.0)

    def logits(
        self, obs: torch.Tensor, networks: dict[str, EvolvableMLP] | None = None, torso: EvolvableCNN | None = None
    ) -> torch.Tensor:
        """The combined outputs ``(B, n_actions, atoms)`` (C51 logits) or ``(B, n_actions)`` (Q-values).

        ``networks`` (and ``torso``): networks of this agent's shape to use instead of its own (the targets).
        """
        nets = self.networks if networks is None else networks
        obs = self.features(obs, torso)
        lead = obs.shape[:-1]
        width = self.atoms if self.distributional else 1
        if self.dueling:
            value = nets["value"](obs).reshape(*lead, 1, width)
            advantage = nets["advantage"](obs).reshape(*lead, self.n_actions, width)
            out = value + advantage - advantage.mean(dim=-2, keepdim=True)
        else:
            out = nets["q"](obs).reshape(*lead, self.n_actions, width)
        return out if self.distributional else out.squeeze(-1)

    def expected_q(self, logits: torch.Tensor) -> torch.Tensor:
        """Q-values ``(B, n_actions)`` from :meth:`logits`' output: the C51 distribution's mean, else themselves."""
        if not self.distributional:
            return logits
        return (torch.softmax(logits, dim=-1) * self.support).sum(dim=-1)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Expected Q-values ``(B, n_actions)`` under the networks' current noise."""
        return self.expected_q(self.logits(obs))

    @torch.no_grad()
    def act(self, obs: np.ndarray, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """Actions ``(B,)`` int64 for observations ``(B, obs_dim)``.

        ``noise=None``: greedy on the noise-free network (noise switched off; no draw from ``rng``). A float:
        exploring, with exactly these draws from ``rng``, always the same count whatever the outcomes: (1) only
        if ``noisy``, one ``rng.integers(2**62)`` that seeds the torch generator of fresh noise for every
        network (:meth:`sample_noise`; the noise stays on afterwards); (2) ``rng.random(B)``: row ``i``
        explores where it is ``< noise`` (epsilon); (3) ``rng.integers(n_actions, size=B)``: the uniform
        random actions of the exploring rows. Other rows act greedily on the (noisy) Q-values.
        """
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        if noise is None:
            self.clear_noise()
            return self.q_values(obs_t).argmax(dim=-1).cpu().numpy().astype(np.int64)
        if self.noisy:
            self.sample_noise(torch.Generator().manual_seed(int(rng.integers(2**62))))
        greedy = self.q_values(obs_t).argmax(dim=-1).cpu().numpy()
        explore = rng.random(len(greedy)) < noise
        random_actions = rng.integers(self.n_actions, size=len(greedy))
        return np.where(explore, random_actions, greedy).astype(np.int64)


# -------------------------------------------------------------------- n-step returns
def n_step_transitions(transitions: dict[str, np.ndarray], n: int, gamma: float) -> dict[str, np.ndarray]:
    """One member's rollout (time order) as n-step transitions, one per step.

    Input: ``obs (T, d)``, ``actions (T,)``, ``rewards (T,)``, ``next_obs (T, d)``,
    ``terminated (T,)`` (true episode end), ``truncated (T,)`` (ended by a time
    limit: the next row starts a new episode). The end of the arrays is an
    episode boundary too (a rollout may stop mid-episode). For each ``t``, with
    ``m <= n`` the steps ``t..t+m-1`` that stay inside ``t``'s episode:
    ``obs[t]``, ``actions[t]``, ``rewards = sum_{k<m} gamma^k r[t+k]``,
    ``next_obs = next_obs[t+m-1]``, ``terminated = terminated[t+m-1]`` (an
    episode can only terminate at its last step) and ``discounts = gamma^m``,
    the bootstrap factor (the update multiplies it by ``1 - terminated``). A
    truncated window therefore bootstraps from its last ``next_obs`` with
    ``gamma^m``. ``n=1`` returns the input's transitions with ``discounts =
    gamma``. Rewards and discounts come back as float32 (summed in float64);
    the other fields keep their dtypes; ``truncated`` is not returned.
    """
    if n < 1:
        raise ValueError(f"invalid n={n!r}: must be >= 1")
    rewards = np.asarray(transitions["rewards"], dtype=np.float64).reshape(-1)
    terminated = np.asarray(transitions["terminated"])
    truncated = np.asarray(transitions["truncated"])
    steps = len(rewards)
    t = np.arange(steps)
    boundary = (terminated.reshape(-1) != 0) | (truncated.reshape(-1) != 0)
    if steps:
        boundary[-1] = True
    # last step of each step's episode: the first boundary at or after t
    end = np.minimum.accumulate(np.where(boundary, t, steps)[::-1])[::-1]
    m = np.minimum(n, end - t + 1)  # steps in each window, 1..n
    returns = np.zeros(steps)
    for k in range(n):  # vectorised over t; steps past the window add nothing
        returns += np.where(k < m, gamma**k * rewards[np.minimum(t + k, max(steps - 1, 0))], 0.0)
    last = t + m - 1
    return {
        "obs": np.asarray(transitions["obs"]),
        "actions": np.asarray(transitions["actions"]),
        "rewards": returns.astype(np.float32),
        "next_obs": np.asarray(transitions["next_obs"])[last],
        "terminated": terminated[last],
        "discounts": (float(gamma) ** m).astype(np.float32),
    }


# -------------------------------------------------------------------- C51
CLIPPED_SUPPORT: tuple[float, float] = (-10.0, 10.0)
"""The C51 support where rewards are clipped to [-1, 1] (Rainbow's, and the original SEARL code's)."""


def discounted_horizon(gamma: float, horizon: int | None) -> float | None:
    """``sum_{k < horizon} gamma^k``: the most a return can weigh a per-step reward bound (``None``: unbounded,
    ``gamma = 1`` without a time limit)."""
    if horizon is None:
        return None if gamma >= 1 else 1.0 / (1.0 - gamma)
    return float(horizon) if gamma >= 1 else (1.0 - gamma ** int(horizon)) / (1.0 - gamma)


def c51_support(
    reward_low: float, reward_high: float, gamma: float, horizon: int | None
) -> tuple[tuple[float, float], str]:
    """The C51 support for a task whose rewards are not clipped, from the per-step rewards seen in
    ``[reward_low, reward_high]``, and one line saying how it was chosen.

    Every discounted return of an episode of at most ``horizon`` steps (the task's time limit) whose rewards lie
    in that range lies in ``[min(reward_low, 0), max(reward_high, 0)] x sum_{k < horizon} gamma^k`` (0 included:
    an episode may end at once), and so does every n-step target built from them. Where nothing bounds the
    returns (no reward but 0 seen, or ``gamma = 1`` without a time limit) it falls back to
    :data:`CLIPPED_SUPPORT`.
    """
    weight = discounted_horizon(gamma, horizon)
    seen = f"per-step rewards seen in [{reward_low:g}, {reward_high:g}]"
    low, high = min(float(reward_low), 0.0), max(float(reward_high), 0.0)
    if weight is None or not (math.isfinite(low) and math.isfinite(high)) or low == high:
        why = "no time limit and gamma = 1" if weight is None else seen
        return CLIPPED_SUPPORT, f"C51 support {list(CLIPPED_SUPPORT)} (the clipped-reward default: {why})"
    support = (low * weight, high * weight)
    steps = "unlimited" if horizon is None else f"{horizon}-step"
    return support, (
        f"C51 support [{support[0]:.4g}, {support[1]:.4g}]: {seen}, with 0, x {weight:.4g} (the sum of gamma^k "
        f"over the task's {steps} episodes)"
    )


def categorical_projection(
    next_probs: torch.Tensor,
    rewards: torch.Tensor,
    bootstrap: torch.Tensor,
    support: torch.Tensor,
    v_min: float,
    v_max: float,
) -> torch.Tensor:
    """C51's target: the distribution of ``rewards + bootstrap * Z``, ``Z ~ next_probs`` on ``support``,
    projected onto ``support``.

    Each shifted atom ``Tz = r + bootstrap * z_j``, clamped to ``[v_min, v_max]``,
    splits its mass ``p_j`` between the two neighbouring atoms in proportion
    to closeness; one that lands exactly on an atom gives it all of ``p_j``
    (the original code's ``u - b`` / ``b - l`` weights both vanish there, losing
    the mass). ``next_probs (B, atoms)``, ``rewards``, ``bootstrap (B,)``; every
    output row sums to its input row's sum (1).
    """
    atoms = support.numel()
    delta = (v_max - v_min) / (atoms - 1)
    tz = (rewards.unsqueeze(-1) + bootstrap.unsqueeze(-1) * support).clamp(v_min, v_max)
    b = ((tz - v_min) / delta).clamp(0, atoms - 1)  # float rounding must not leave the support
    lower = b.floor()
    upper_weight = b - lower  # 0 on an exact hit: all the mass stays at the lower (= upper) atom
    lower_idx = lower.long()
    upper_idx = b.ceil().long()
    projected = torch.zeros_like(next_probs)
    projected.scatter_add_(-1, lower_idx, next_probs * (1.0 - upper_weight))
    projected.scatter_add_(-1, upper_idx, next_probs * upper_weight)
    return projected


# -------------------------------------------------------------------- learning
class DQNLearner:
    """The state of a training phase: target networks and the optimiser, made from the agent (SEARL makes them
    anew every phase; :mod:`~autorl_gym.algorithms.learner` keeps them where ``reset_learner`` is off)."""

    def __init__(self, agent: DQNAgent) -> None:
        self.agent = agent
        self.target_networks = {name: copy.deepcopy(net).requires_grad_(False) for name, net in agent.networks.items()}
        self.target_torso = None if agent.torso is None else copy.deepcopy(agent.torso).requires_grad_(False)
        self.online = list(agent.networks.values()) + ([agent.torso] if agent.torso is not None else [])
        self.targets = list(self.target_networks.values()) + ([self.target_torso] if agent.torso is not None else [])
        self.online_params = [p for net in self.online for p in net.parameters()]
        self.target_params = [p for net in self.targets for p in net.parameters()]
        self.optimizer = torch.optim.Adam(self.online_params, lr=agent.lr, **ADAM_KWARGS)

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.optimizer]

    def learning_rates(self) -> list[float]:
        """The agent's current rate of :attr:`optimizers`' one optimiser."""
        return [self.agent.lr]


def dqn_update(
    learner: DQNLearner, batch: dict[str, torch.Tensor], cfg: DQNConfig, generator: torch.Generator
) -> torch.Tensor:
    """One DQN gradient step on ``batch``; returns the (detached) loss.

    ``batch``: ``obs (B, d)``, ``actions (B,)`` int64, ``rewards (B,)`` (n-step
    returns), ``next_obs``, ``terminated``, ``discounts (B,)`` (``gamma^m``, see
    :func:`n_step_transitions`). With noisy networks, fresh noise is drawn from
    ``generator`` first: for the online networks, then for the target networks
    (each in :attr:`DQNAgent.networks` order, one draw per network); the same
    noise serves the whole step.
    """
    agent = learner.agent
    if agent.noisy:
        agent.sample_noise(generator)
        for net in learner.target_networks.values():
            net.sample_noise(generator)
    obs, next_obs = batch["obs"], batch["next_obs"]
    actions = batch["actions"].reshape(-1).long()
    rewards = batch["rewards"]
    bootstrap = batch["discounts"] * (1.0 - batch["terminated"])
    rows = torch.arange(len(actions), device=actions.device)

    # Target: the next action by the online (double Q) or the target network, valued by the target.
    with torch.no_grad():
        target_logits = agent.logits(next_obs, learner.target_networks, learner.target_torso)
        chooser = agent.logits(next_obs) if cfg.double_q else target_logits
        next_actions = agent.expected_q(chooser).argmax(dim=-1)
        next_out = target_logits[rows, next_actions]
        if agent.distributional:
            next_probs = torch.softmax(next_out, dim=-1)
            target = categorical_projection(next_probs, rewards, bootstrap, agent.support, agent.v_min, agent.v_max)
        else:
            target = rewards + bootstrap * next_out

    # Cross-entropy to the projected distribution (C51), else Huber regression.
    out = agent.logits(obs)[rows, actions]
    if agent.distributional:
        loss = -(target * torch.log_softmax(out, dim=-1)).sum(dim=-1).mean()
    else:
        loss = nn.functional.smooth_l1_loss(out, target)
    learner.optimizer.zero_grad()
    loss.backward()
    if cfg.dqn_grad_clip > 0:
        nn.utils.clip_grad_norm_(learner.online_params, cfg.dqn_grad_clip)
    learner.optimizer.step()
    with torch.no_grad():
        torch._foreach_lerp_(learner.target_params, learner.online_params, cfg.dqn_tau)
    return loss.detach()
