"""The older learned controller: a small MLP over the whole flattened meta-observation, one categorical per slot,
trained with REINFORCE (:mod:`agents.training.reinforce`). ``controller="learned"`` loads the
:class:`~agents.slot_policy.SlotPolicy` unless it is given the directory of one of these (:mod:`agents.learned`)."""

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
from agents.networks import tanh_mlp, tanh_mlp_forward, tanh_mlp_shapes
from agents.saved import (
    METADATA_FILE,
    WEIGHTS_FILE,
    GeneratorState,
    check_shapes,
    count,
    read_metadata,
    read_weights,
    sizes,
)
from autorl_gym import shown

FORMAT = "autorl_gym.agents.LearnedMutationPolicy"


FORMAT_VERSION = 1


def _keys_fit(obs_keys: Any, obs_dim: int) -> bool:
    """Whether ``obs_keys`` are ``[key, shape]`` pairs (shapes of up to 4 sizes) of ``obs_dim`` values in all."""

    def pair(item: Any) -> bool:
        if not isinstance(item, list) or len(item) != 2 or not isinstance(item[0], str):
            return False
        shape = item[1]
        return (
            isinstance(shape, list)
            and len(shape) <= 4
            and all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= obs_dim for n in shape)
        )

    return (
        isinstance(obs_keys, list)
        and all(map(pair, obs_keys))
        and sum(math.prod(shape) for _, shape in obs_keys) == obs_dim
    )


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


class LearnedMutationPolicy(GeneratorState):
    """A trainable controller: MLP policy over the flattened meta-observation, a categorical per slot.

    It acts on the Dict observation of ``SEARLEnv`` (flattened exactly as
    ``gymnasium.spaces.flatten`` / ``gymnasium.wrappers.FlattenObservation``
    do) or on the flat vector of a ``FlattenObservation``-wrapped env.
    :meth:`train` improves it with REINFORCE across meta-episodes
    (:func:`agents.training.reinforce.train_reinforce`). Untrained, it is close to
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
        from agents.training.reinforce import ReturnBaseline  # here: agents.training imports this module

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
        """Train with REINFORCE for ``episodes`` meta-episodes; see :func:`agents.training.reinforce.train_reinforce`.

        The running baseline (``self.baseline``) persists across calls, so training can go on in chunks.

        :returns: one dict per meta-episode (task, return, final best fitness, ...).
        """
        from agents.training.reinforce import train_reinforce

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
        """Rebuild a policy written by :meth:`save`. Both files are checked before anything is built
        (:func:`read_metadata`, :func:`read_weights`: bounded, regular files, no code run), and the sizes
        ``policy.json`` declares (``n_slots``, ``n_ops``, hidden sizes, ``obs_keys``) against ``policy.pt``'s own
        tensors.

        :param greedy: override the saved acting mode.
        :param seed: seed of the loaded policy's generators (sampled actions).
        :raises ValueError: one line naming the file: missing, not a saved policy, malformed, or not fitting.
        """
        directory = Path(directory)
        metadata = read_metadata(directory, cls.__name__, FORMAT, FORMAT_VERSION)
        state = read_weights(directory)
        meta = directory / METADATA_FILE
        n_slots, n_ops = count(metadata, "n_slots", meta), count(metadata, "n_ops", meta)
        hidden = sizes(metadata, "hidden_sizes", meta)
        if not {"obs_low", "obs_high"} <= set(state) or state["obs_low"].ndim != 1:
            raise ValueError(f"{directory / WEIGHTS_FILE} is not the state_dict of a LearnedMutationPolicy")
        obs_dim = state["obs_low"].numel()
        declared = {"obs_low": [obs_dim], "obs_high": [obs_dim], **tanh_mlp_shapes(obs_dim, hidden, n_slots * n_ops)}
        check_shapes(state, declared, directory)
        if metadata.get("obs_dim", obs_dim) != obs_dim:
            raise ValueError(f"{meta}: obs_dim {shown(metadata['obs_dim'])}, its {WEIGHTS_FILE} reads {obs_dim}")
        low, high = state["obs_low"].numpy(), state["obs_high"].numpy()
        observation_space: spaces.Space = spaces.Box(low=low, high=high, dtype=np.float32)
        obs_keys = metadata.get("obs_keys")
        if obs_keys is not None:
            if not _keys_fit(obs_keys, obs_dim):
                raise ValueError(
                    f"{meta}: obs_keys {shown(obs_keys)}: must be [key, shape] pairs of {obs_dim} values in all"
                )
            parts, start = {}, 0
            for key, shape in obs_keys:
                part = slice(start, start + math.prod(shape))
                parts[key] = spaces.Box(low=low[part].reshape(shape), high=high[part].reshape(shape), dtype=np.float32)
                start = part.stop
            observation_space = spaces.Dict(parts)
        saved_greedy, episodes = metadata.get("greedy"), metadata.get("trained_episodes", 0)
        if not isinstance(saved_greedy, bool) or isinstance(episodes, bool) or not isinstance(episodes, int):
            raise ValueError(f"{meta}: greedy {shown(saved_greedy)} or trained_episodes {shown(episodes)} malformed")
        action_space = spaces.MultiDiscrete([n_ops] * n_slots)
        policy = cls(observation_space, action_space, hidden, saved_greedy if greedy is None else greedy, seed)
        policy.net.load_state_dict(state)
        policy.trained_episodes = episodes
        return policy

    def __repr__(self) -> str:
        return f"LearnedMutationPolicy(slots={self.n_slots}, hidden_sizes={self.hidden_sizes}, greedy={self.greedy})"
