"""A learned controller: a small MLP over the flattened meta-observation, one categorical per slot."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from agents.base import action_nvec
from agents.reinforce import ReturnBaseline, train_reinforce

FORMAT = "autorl_gym.agents.LearnedMutationPolicy"
FORMAT_VERSION = 1
WEIGHTS_FILE = "policy.pt"
METADATA_FILE = "policy.json"


def tanh_mlp(
    n_in: int, hidden_sizes: tuple[int, ...], n_out: int, generator: torch.Generator
) -> tuple[nn.ModuleList, nn.Linear]:
    """The hidden layers and output layer of a learned controller's tanh MLP, drawn from ``generator``.

    Hidden layers: uniform in +-1/sqrt(fan-in), zero biases; the output layer starts near zero, so an untrained
    controller is close to uniform (SEARL's default). ``skip_init``: torch's global RNG is left untouched.
    """
    sizes = [n_in, *hidden_sizes]
    hidden = nn.ModuleList(nn.utils.skip_init(nn.Linear, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
    out = nn.utils.skip_init(nn.Linear, sizes[-1], n_out)
    with torch.no_grad():
        for layer in hidden:
            bound = 1.0 / math.sqrt(layer.in_features)
            layer.weight.uniform_(-bound, bound, generator=generator)
            layer.bias.zero_()
        out.weight.uniform_(-0.01, 0.01, generator=generator)
        out.bias.zero_()
    return hidden, out


def tanh_mlp_forward(hidden: nn.ModuleList, out: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    for layer in hidden:
        x = torch.tanh(layer(x))
    return out(x)


class PolicyNetwork(nn.Module):
    """Flat observation -> operator logits ``(batch, n_slots, n_ops)``.

    Inputs are rescaled to [-1, 1] with the observation space's bounds (the
    meta-env's Boxes are finite), so no running statistics are needed. The
    output layer starts near zero: an untrained policy is close to uniform,
    i.e. to SEARL's default.
    """

    def __init__(
        self,
        obs_low: np.ndarray,
        obs_high: np.ndarray,
        n_slots: int,
        n_ops: int,
        hidden_sizes: tuple[int, ...],
        generator: torch.Generator,
    ) -> None:
        super().__init__()
        self.n_slots, self.n_ops = n_slots, n_ops
        self.register_buffer("obs_low", torch.as_tensor(obs_low, dtype=torch.float32))
        self.register_buffer("obs_high", torch.as_tensor(obs_high, dtype=torch.float32))
        self.hidden, self.out = tanh_mlp(int(self.obs_low.numel()), hidden_sizes, n_slots * n_ops, generator)

    def forward(self, flat_obs: torch.Tensor) -> torch.Tensor:
        span = self.obs_high - self.obs_low
        x = torch.where(
            span > 0, 2.0 * (flat_obs - self.obs_low) / span.clamp_min(1e-12) - 1.0, torch.zeros_like(flat_obs)
        )
        return tanh_mlp_forward(self.hidden, self.out, x.clamp(-5.0, 5.0)).view(-1, self.n_slots, self.n_ops)


class LearnedMutationPolicy:
    """A trainable controller: MLP policy over the flattened meta-observation, a categorical per slot.

    It acts on the Dict observation of ``SEARLEnv`` (flattened exactly as
    ``gymnasium.spaces.flatten`` / ``gymnasium.wrappers.FlattenObservation``
    do) or on the flat vector of a ``FlattenObservation``-wrapped env.
    :meth:`train` improves it with REINFORCE across meta-episodes
    (:func:`agents.reinforce.train_reinforce`). Untrained, it is close to
    uniform (SEARL's default). Example::

        env = SEARLEnv(task_pool=TRAIN_TASKS, **CHEAP_META_EPISODE)
        policy = LearnedMutationPolicy(env.observation_space, env.action_space, seed=0)
        policy.train(env, episodes=30)
        policy.save("runs/controller")
        policy = LearnedMutationPolicy.load("runs/controller", greedy=True)

    :param observation_space: the meta-env's ``Dict`` observation space, or its flattened ``Box``.
    :param action_space: the meta-env's ``MultiDiscrete`` action space (the same number of operators per slot).
    :param hidden_sizes: hidden layer sizes of the MLP (tanh).
    :param greedy: act with the most probable operator instead of sampling.
    :param seed: seeds the policy's ``torch.Generator`` (weights, sampled actions) and its
        ``numpy.random.Generator`` (meta-episode seeds during training).
    """

    def __init__(
        self,
        observation_space: spaces.Dict | spaces.Box,
        action_space: spaces.MultiDiscrete,
        hidden_sizes: tuple[int, ...] | list[int] = (64, 64),
        greedy: bool = False,
        seed: int | None = None,
    ) -> None:
        nvec = action_nvec(action_space, same_operators=True)
        if isinstance(observation_space, spaces.Dict):
            if not all(isinstance(s, spaces.Box) for s in observation_space.spaces.values()):
                raise TypeError("a Dict observation space must hold only Box spaces")
            flat_space = spaces.flatten_space(observation_space)
        elif isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1:
            flat_space = observation_space
        else:
            raise TypeError(f"observation_space must be the meta-env's Dict or a flat Box, got {observation_space!r}")
        if not (np.all(np.isfinite(flat_space.low)) and np.all(np.isfinite(flat_space.high))):
            raise ValueError("the observation space must have finite bounds (they rescale the inputs)")
        if not hidden_sizes or any(int(h) < 1 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes must be one or more positive sizes, got {hidden_sizes!r}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.obs_dim = int(flat_space.shape[0])
        self.n_slots, self.n_ops = int(nvec.size), int(nvec[0])
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.greedy = greedy
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(int(self.rng.integers(2**62)))
        self.net = PolicyNetwork(
            flat_space.low, flat_space.high, self.n_slots, self.n_ops, self.hidden_sizes, self.generator
        )
        self.trained_episodes = 0
        self.baseline = ReturnBaseline()

    # ---------------------------------------------------------------- acting
    def flatten(self, observation: dict[str, np.ndarray] | np.ndarray) -> np.ndarray:
        """The flat float32 vector of a Dict observation (as ``FlattenObservation``), or a flat one checked."""
        if isinstance(observation, dict):
            if not isinstance(self.observation_space, spaces.Dict):
                raise TypeError("this policy was built for flat observations; pass the flattened vector")
            flat = spaces.flatten(self.observation_space, observation)
        else:
            flat = np.asarray(observation)
        flat = np.asarray(flat, dtype=np.float32).reshape(-1)
        if flat.shape != (self.obs_dim,):
            raise ValueError(f"observation has {flat.size} values, the policy expects {self.obs_dim}")
        return flat

    def logits(self, observation: dict[str, np.ndarray] | np.ndarray) -> torch.Tensor:
        """Operator logits ``(n_slots, n_ops)`` for one observation (no gradient)."""
        with torch.no_grad():
            return self.net(torch.from_numpy(self.flatten(observation))[None])[0]

    def act(self, observation: dict[str, np.ndarray] | np.ndarray, greedy: bool | None = None) -> np.ndarray:
        """One operator code per slot: sampled (from the policy's generator) or, if greedy, the most probable."""
        logits = self.logits(observation)
        if self.greedy if greedy is None else greedy:
            return logits.argmax(dim=-1).numpy().astype(np.int64)
        probs = torch.softmax(logits, dim=-1)
        return torch.multinomial(probs, 1, generator=self.generator).squeeze(-1).numpy().astype(np.int64)

    def __call__(self, observation: dict[str, np.ndarray] | np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.act(observation)

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless ``env``'s spaces fit this policy (slots, operators, observation size)."""
        action_space = env.action_space
        nvec = np.asarray(getattr(action_space, "nvec", []), dtype=np.int64).reshape(-1)
        if nvec.size != self.n_slots or np.any(nvec != self.n_ops):
            raise ValueError(
                f"env action space {action_space} does not fit the policy "
                f"({self.n_slots} slots x {self.n_ops} operators)"
            )
        obs_dim = int(spaces.flatdim(env.observation_space))
        if obs_dim != self.obs_dim:
            raise ValueError(f"env observation flattens to {obs_dim} values, the policy expects {self.obs_dim}")

    # -------------------------------------------------------------- training
    def train(self, env: Any, episodes: int, **kwargs: Any) -> list[dict[str, Any]]:
        """Train with REINFORCE for ``episodes`` meta-episodes; see :func:`agents.reinforce.train_reinforce`.

        The running baseline (``self.baseline``) persists across calls, so training can go on in chunks.

        :returns: one dict per meta-episode (task, return, final best fitness, ...).
        """
        kwargs.setdefault("baseline", self.baseline)
        return train_reinforce(self, env, episodes, **kwargs)

    # ------------------------------------------------------------ save/load
    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``policy.pt`` (a tensor-only state_dict) and ``policy.json`` (metadata) into ``directory``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save(self.net.state_dict(), directory / WEIGHTS_FILE)
        obs_keys = None
        if isinstance(self.observation_space, spaces.Dict):
            obs_keys = [[key, list(space.shape)] for key, space in self.observation_space.spaces.items()]
        metadata = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_slots": self.n_slots,
            "n_ops": self.n_ops,
            "obs_dim": self.obs_dim,
            "obs_keys": obs_keys,
            "hidden_sizes": list(self.hidden_sizes),
            "greedy": self.greedy,
            "trained_episodes": self.trained_episodes,
        }
        (directory / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
        return directory

    @classmethod
    def load(
        cls, directory: str | os.PathLike, greedy: bool | None = None, seed: int | None = None
    ) -> LearnedMutationPolicy:
        """Rebuild a policy written by :meth:`save`; weights are read with ``torch.load(weights_only=True)``.

        :param greedy: override the saved acting mode.
        :param seed: seed of the loaded policy's generators (sampled actions).
        :raises ValueError: the files are missing or not a saved policy.
        """
        directory = Path(directory)
        try:
            metadata = json.loads((directory / METADATA_FILE).read_text())
            state = torch.load(directory / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{directory} does not hold a saved LearnedMutationPolicy: {error}") from error
        if metadata.get("format") != FORMAT or metadata.get("version") != FORMAT_VERSION:
            raise ValueError(f"{directory / METADATA_FILE} is not a {FORMAT} v{FORMAT_VERSION} file")
        if not isinstance(state, dict) or not {"obs_low", "obs_high"} <= set(state):
            raise ValueError(f"{directory / WEIGHTS_FILE} is not the state_dict of a LearnedMutationPolicy")
        low, high = state["obs_low"].numpy(), state["obs_high"].numpy()
        flat = spaces.Box(low=low, high=high, dtype=np.float32)
        observation_space: spaces.Space = flat
        if metadata["obs_keys"] is not None:
            parts, start = {}, 0
            for key, shape in metadata["obs_keys"]:
                size = int(np.prod(shape))
                part = slice(start, start + size)
                parts[key] = spaces.Box(low=low[part].reshape(shape), high=high[part].reshape(shape), dtype=np.float32)
                start += size
            observation_space = spaces.Dict(parts)
        action_space = spaces.MultiDiscrete([metadata["n_ops"]] * metadata["n_slots"])
        saved_greedy = bool(metadata["greedy"])
        policy = cls(
            observation_space, action_space, metadata["hidden_sizes"], saved_greedy if greedy is None else greedy, seed
        )
        policy.net.load_state_dict(state)
        policy.trained_episodes = int(metadata.get("trained_episodes", 0))
        return policy

    def __repr__(self) -> str:
        return f"LearnedMutationPolicy(slots={self.n_slots}, hidden_sizes={self.hidden_sizes}, greedy={self.greedy})"
