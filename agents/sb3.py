"""Stable-Baselines3 on the meta-environment: a ``VecEnv`` adapter for the vector env, and a controller of a PPO
policy trained on it (the ``sb3`` extra: ``pip install 'autorl-gym[sb3]'``).

:func:`make_sb3_vec_env` presents a :class:`~autorl_gym.vector_env.SEARLVectorEnv` as Stable-Baselines3's
``VecEnv``: each run's ``Dict`` observation flattened (``gymnasium.spaces.flatten``) and rescaled to [-1, 1] by the
observation space's bounds (all finite), its ``MultiDiscrete`` action space as it is (with ``argument_actions=True`` a
flat ``[5, A] * N``: SB3's ``MultiCategorical`` gives the operator and the argument bin of each slot one categorical
head each), and SB3's own autoreset: a run that ends is reset in the same step, its last observation in
``info["terminal_observation"]`` (the vector env itself resets on the next step, Gymnasium 1.x's ``NEXT_STEP``).

:class:`SB3Policy` acts with the policy network of a PPO model trained on such an env (a flat MLP over the whole
population's observation, so for one population size). It is saved as the other learned controllers are, a
tensor-only ``policy.pt`` and a ``policy.json`` (nothing is unpickled on load), and samples from its own seeded
generator.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from agents.base import action_nvec, names_arguments
from agents.saved import METADATA_FILE, WEIGHTS_FILE, GeneratorState, check_shapes, read_metadata, read_weights, sizes

SB3_MISSING = "Stable-Baselines3 is needed here: pip install 'autorl-gym[sb3]'"

FORMAT = "autorl_gym.agents.SB3Policy"

FORMAT_VERSION = 1

MAX_UNITS = 4096
"""The widest hidden layer a saved policy may declare (checked before the network is built)."""


def _require_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        raise ImportError(SB3_MISSING) from None
    return stable_baselines3


def flat_bounds(observation_space: spaces.Dict) -> tuple[np.ndarray, np.ndarray]:
    """The flattened observation's bounds (``gymnasium.spaces.flatten_space``), checked finite."""
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(f"the adapter flattens the meta-env's Dict observation, got {observation_space!r}")
    flat = spaces.flatten_space(observation_space)
    low, high = flat.low.astype(np.float64), flat.high.astype(np.float64)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ValueError("the observation space has unbounded entries: they cannot be rescaled")
    return low, high


def rescale(flat: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Flattened observations ``(..., D)`` rescaled to [-1, 1] by their bounds (0 where a bound is a point), float32."""
    span = high - low
    scaled = np.where(span > 0, 2.0 * (flat - low) / np.where(span > 0, span, 1.0) - 1.0, 0.0)
    return np.clip(scaled, -1.0, 1.0).astype(np.float32)


def flatten_batch(observation_space: spaces.Dict, batch: dict[str, np.ndarray]) -> np.ndarray:
    """A vector env's batched ``Dict`` observation as ``(M, D)`` flat rows (``gymnasium.spaces.flatten`` each)."""
    runs = len(next(iter(batch.values())))
    return np.stack([spaces.flatten(observation_space, {k: v[i] for k, v in batch.items()}) for i in range(runs)])


def make_sb3_vec_env(env: Any) -> Any:
    """``env``, a :class:`~autorl_gym.vector_env.SEARLVectorEnv`, as a Stable-Baselines3 ``VecEnv`` (an instance of
    ``SB3VecEnv``, a subclass of SB3's ``VecEnv`` made at first use, so that importing this module needs no SB3).

    Observations are flat rows rescaled to [-1, 1] (:func:`rescale`); rewards the meta-env's; ``dones`` where a run
    terminated or was truncated, that run then reset at once (``seed=None``: its next seed from its own generator),
    its last observation in ``infos[i]["terminal_observation"]``. ``infos[i]`` also holds the run's ``task`` and
    ``best_fitness``. ``seed(s)`` seeds the next ``reset`` (run ``i``: ``s + i``), as SB3's envs do; ``get_attr``,
    ``set_attr`` and ``env_method`` reach each run's ``SEARLEnv``.
    """
    return _vec_env_class()(env)


@functools.cache
def _vec_env_class() -> type:
    base = _require_sb3().common.vec_env.VecEnv
    return type("SB3VecEnv", (_SB3VecEnvMixin, base), {"__doc__": make_sb3_vec_env.__doc__})


class _SB3VecEnvMixin:
    def __init__(self, env: Any) -> None:
        self.venv = env
        self.single_space = env.single_observation_space
        self.low, self.high = flat_bounds(self.single_space)
        box = spaces.Box(-1.0, 1.0, shape=self.low.shape, dtype=np.float32)
        super().__init__(env.num_envs, box, env.single_action_space)
        self._actions: np.ndarray | None = None

    def _flat(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        return rescale(flatten_batch(self.single_space, batch), self.low, self.high)

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=list(self._seeds))  # None: the run draws its next seed
        self._reset_seeds()
        self._reset_options()
        return self._flat(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = np.asarray(terminated) | np.asarray(truncated)
        flat = self._flat(obs)
        infos: list[dict[str, Any]] = [
            {
                "task": str(self.venv.envs[i].task),
                "best_fitness": float(np.asarray(info["best_fitness"])[i]),
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
            }
            for i in range(self.num_envs)
        ]
        if dones.any():  # SB3 resets in the same step: the vector env would only on the next one
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = flat[i]
            obs, _ = self.venv.reset(options={"reset_mask": dones})
            flat = self._flat(obs)
        return flat, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._get_indices(indices):
            setattr(self.venv.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list:
        runs = [self.venv.envs[i] for i in self._get_indices(indices)]
        return [getattr(run, method_name)(*method_args, **method_kwargs) for run in runs]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def ppo_policy_kwargs(net_arch: Sequence[int] = (64, 64)) -> dict[str, Any]:
    """The ``policy_kwargs`` of a PPO model an :class:`SB3Policy` can be made from (and :meth:`SB3Policy.load`
    rebuilds): tanh MLPs of ``net_arch`` for the policy and the value function, apart."""
    return {"net_arch": {"pi": list(net_arch), "vf": list(net_arch)}, "activation_fn": torch.nn.Tanh}


class SB3Policy(GeneratorState):
    """A controller acting with a Stable-Baselines3 PPO model's policy network on the flat, rescaled observation
    (:func:`make_sb3_vec_env`'s); each entry of the action sampled from its categorical head with the controller's own
    generator (``greedy``: the most probable).

    Built from a trained model (:meth:`from_model`) or a saved directory (:meth:`load`). It acts on meta-envs with
    the same observation layout (population size, algorithm) and action space as the env it was trained on.

    :param policy: an SB3 ``ActorCriticPolicy`` over a ``MultiDiscrete`` action space.
    :param observation_space: the meta-env's ``Dict`` observation space it was trained on.
    :param net_arch: its hidden layers (tanh), for saving.
    :param argument_actions: whether its action space is the meta-env's with argument actions.
    """

    def __init__(
        self,
        policy: Any,
        observation_space: spaces.Dict,
        net_arch: Sequence[int],
        argument_actions: bool,
        greedy: bool = False,
        seed: int | None = None,
    ) -> None:
        self.policy = policy.eval()
        self.observation_space = observation_space
        self.low, self.high = flat_bounds(observation_space)
        self.nvec = np.asarray(policy.action_space.nvec, dtype=np.int64).reshape(-1)
        self.net_arch = [int(h) for h in net_arch]
        self.greedy = greedy
        self.generator = torch.Generator().manual_seed(int(np.random.default_rng(seed).integers(2**62)))
        self.argument_actions = bool(argument_actions)
        self.training: dict[str, Any] = {}

    @classmethod
    def from_model(cls, model: Any, env: Any, net_arch: Sequence[int], seed: int | None = None) -> SB3Policy:
        """The controller of a ``stable_baselines3.PPO`` model (made with :func:`ppo_policy_kwargs`) trained on
        meta-envs like ``env`` (a ``SEARLEnv``: its observation space and whether it has argument actions)."""
        return cls(model.policy, env.observation_space, net_arch, names_arguments(env), seed=seed)

    def logits(self, observation: dict[str, np.ndarray]) -> list[torch.Tensor]:
        """Each action entry's logits (one tensor per entry) for one observation."""
        flat = rescale(spaces.flatten(self.observation_space, observation), self.low, self.high)
        with torch.no_grad():
            distribution = self.policy.get_distribution(torch.from_numpy(flat)[None])
        return [d.logits[0] for d in distribution.distribution]

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any] | None = None) -> np.ndarray:
        entries = self.logits(observation)
        if self.greedy:
            return np.array([int(t.argmax()) for t in entries], dtype=np.int64)
        return np.array(
            [int(torch.multinomial(torch.softmax(t, -1), 1, generator=self.generator)) for t in entries],
            dtype=np.int64,
        )

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless ``env`` has the observation layout and action space it was trained on."""
        if self.argument_actions and not names_arguments(env):
            raise ValueError(
                "this SB3 policy names the operators' arguments: the meta-env needs argument_actions=True "
                "(CLI: --argument-actions)"
            )
        nvec = action_nvec(env.action_space)
        if nvec.shape != self.nvec.shape or np.any(nvec != self.nvec):
            raise ValueError(
                f"the env's action space {env.action_space} is not the SB3 policy's "
                f"MultiDiscrete({self.nvec.tolist()}): another population size or algorithm"
            )
        low, high = flat_bounds(env.observation_space)
        if low.shape != self.low.shape or not (np.allclose(low, self.low) and np.allclose(high, self.high)):
            raise ValueError(
                f"the env's flattened observation ({low.size} entries) is not the one the SB3 policy was trained on "
                f"({self.low.size}): another population size, algorithm or setting"
            )

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``policy.pt`` (the policy's tensors) and ``policy.json`` (sizes, spaces, training record)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save(self.policy.state_dict(), directory / WEIGHTS_FILE)
        boxes = self.observation_space.spaces.items()
        space = {k: {"shape": list(s.shape), "low": s.low.tolist(), "high": s.high.tolist()} for k, s in boxes}
        metadata = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "net_arch": self.net_arch,
            "nvec": self.nvec.tolist(),
            "argument_actions": self.argument_actions,
            "observation_space": space,
            "greedy": self.greedy,
            "training": self.training,
        }
        (directory / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike, greedy: bool | None = None, seed: int | None = None) -> SB3Policy:
        """Rebuild a controller written by :meth:`save`: ``policy.json`` and ``policy.pt`` read and checked
        (bounded, regular files, tensors only, no code run), the declared sizes bounded before the network is built
        and ``policy.pt``'s tensors compared with it.

        :raises ValueError: one line naming the file.
        """
        _require_sb3()
        from stable_baselines3.common.policies import ActorCriticPolicy

        directory = Path(directory)
        meta = directory / METADATA_FILE
        metadata = read_metadata(directory, cls.__name__, FORMAT, FORMAT_VERSION)
        state = read_weights(directory)
        net_arch = sizes(metadata, "net_arch", meta)
        nvec = sizes(metadata, "nvec", meta)
        if len(net_arch) > 8 or max(net_arch) > MAX_UNITS or len(nvec) > 4096 or max(nvec) > 4096:
            raise ValueError(f"{meta}: net_arch {net_arch} or nvec of {len(nvec)} entries out of bounds")
        observation_space = _space_from_json(metadata.get("observation_space"), meta)
        low, high = flat_bounds(observation_space)
        if low.size > 2**16:
            raise ValueError(f"{meta}: an observation of {low.size:,} entries: more than any meta-env has")
        saved_greedy, named = metadata.get("greedy", False), metadata.get("argument_actions", False)
        if not isinstance(saved_greedy, bool) or not isinstance(named, bool):
            raise ValueError(f"{meta}: greedy {saved_greedy!r} or argument_actions {named!r}: must be true or false")
        training = metadata.get("training", {})
        if not isinstance(training, dict):
            raise ValueError(f"{meta}: training is a {type(training).__name__}, not a mapping")
        box = spaces.Box(-1.0, 1.0, shape=low.shape, dtype=np.float32)
        policy = ActorCriticPolicy(box, spaces.MultiDiscrete(nvec), lambda _: 0.0, **ppo_policy_kwargs(net_arch))
        check_shapes(state, {k: list(v.shape) for k, v in policy.state_dict().items()}, directory)
        policy.load_state_dict(state)
        out = cls(policy, observation_space, net_arch, named, saved_greedy if greedy is None else greedy, seed)
        out.training = training
        return out

    def __repr__(self) -> str:
        return f"SB3Policy(net_arch={self.net_arch}, nvec={self.nvec.tolist()}, greedy={self.greedy})"


def _space_from_json(data: Any, path: Path) -> spaces.Dict:
    """The ``Dict`` observation space :meth:`SB3Policy.save` wrote, checked: per key a shape (up to 4 sizes, at
    most 2**16 entries) and finite bounds of that shape."""
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{path}: observation_space is missing or not a mapping of keys to boxes")
    boxes = {}
    for key, item in data.items():
        shape = item.get("shape") if isinstance(item, dict) else None
        ok = isinstance(shape, list) and len(shape) <= 4 and all(isinstance(n, int) and 0 <= n <= 2**16 for n in shape)
        ok = ok and int(np.prod(shape)) <= 2**16
        try:
            low = np.asarray(item["low"], dtype=np.float64) if ok else None
            high = np.asarray(item["high"], dtype=np.float64) if ok else None
        except (TypeError, ValueError):
            ok = False
        ok = ok and low.shape == tuple(shape) == high.shape and np.isfinite(low).all() and np.isfinite(high).all()
        if not ok:
            raise ValueError(f"{path}: observation_space entry {key!r} must hold a shape and finite bounds of it")
        boxes[key] = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
    return spaces.Dict(boxes)


def saved_sb3_policy(directory: str | os.PathLike) -> dict[str, Any] | None:
    """The ``policy.json`` of the :class:`SB3Policy` saved in ``directory``, or ``None`` where it holds none (a
    ``policy.json`` that cannot be read is left to the loader that says why)."""
    try:
        return read_metadata(Path(directory), "SB3Policy", FORMAT, FORMAT_VERSION)
    except ValueError:
        return None


__all__ = ["SB3Policy", "flat_bounds", "saved_sb3_policy", "make_sb3_vec_env", "ppo_policy_kwargs"]
