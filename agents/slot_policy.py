"""The learned controller: one small network shared by every slot.

:class:`SlotPolicy` scores the five operators for each slot from that slot's row of the observation (its fitness
history, rank, learning rates, architecture, activations, age, last operator, saturation), the run's progress
(budget spent, replay fill) and whether selection just made the slot an extra copy. The same weights serve every
slot, so one controller acts on a population of any size and learns from every slot's decisions at once. Built on
a meta-env with argument actions (``argument_actions=True``) it also names each operator's argument: a second head
scores the arguments of every operator, and a slot's decision is an operator and one of its arguments. It is
trained on the vectorised meta-environment (:func:`agents.training.slot_policy.train_slot_policy`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from agents.base import action_nvec, names_arguments
from agents.networks import tanh_mlp, tanh_mlp_forward, tanh_mlp_shapes
from agents.pbt import copied_slots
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
from autorl_gym import OPERATORS, shown

FORMAT = "autorl_gym.agents.SlotPolicy"


FORMAT_VERSION = 1


RUN_KEYS = ("budget_spent", "replay_fill")
"""The run-wide observation keys every slot sees (``generation`` is left out: ``budget_spent`` scales it)."""


SKIPPED_KEYS = ("generation",)


N_LAST_OPERATOR = 6  # -1 (none yet) and the five operators, one-hot


def observation_layout(observation_space: spaces.Dict) -> list[dict[str, Any]]:
    """The slot features of a meta-env observation space: per key its trailing shape and bounds (of slot 0)."""
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(f"a SlotPolicy acts on the meta-env's Dict observation, got {observation_space!r}")
    layout = []
    for key, space in observation_space.spaces.items():
        if key in SKIPPED_KEYS or key == "last_operator":
            continue
        if not isinstance(space, spaces.Box):
            raise TypeError(f"observation key {key!r} is not a Box")
        per_run = key in RUN_KEYS
        low, high = (space.low, space.high) if per_run else (space.low[0], space.high[0])
        layout.append(
            {
                "key": key,
                "per_run": per_run,
                "shape": list(np.shape(low)),
                "low": np.asarray(low, dtype=np.float64).reshape(-1).tolist(),
                "high": np.asarray(high, dtype=np.float64).reshape(-1).tolist(),
            }
        )
    if "last_operator" not in observation_space.spaces or "fitness_rank" not in observation_space.spaces:
        raise ValueError("the observation space lacks the meta-env's 'last_operator' or 'fitness_rank' key")
    return layout


SIZED_BY = {"layer_sizes": "max_layers", "fitness": "fitness_history"}
"""The setting whose value is the length of a slot feature."""


def layout_difference(theirs: list[tuple[str, list[int]]], ours: list[tuple[str, list[int]]]) -> str:
    """What differs between an env's slot features and a policy's (``(key, shape)`` pairs), in a few words, e.g.
    ``max_layers is 2 here, 3 for the policy`` or ``lr only here; actor_lr, critic_lr only in the policy (another
    algorithm)``."""
    env, policy = dict(theirs), dict(ours)
    parts = []
    for key in (k for k in env if k in policy and env[k] != policy[k]):
        if key in SIZED_BY and len(env[key]) == len(policy[key]) == 1:
            parts.append(f"{SIZED_BY[key]} is {env[key][0]} here, {policy[key][0]} for the policy")
        else:
            parts.append(f"{key} has shape {env[key]} here, {policy[key]} in the policy")
    only_env, only_policy = [k for k in env if k not in policy], [k for k in policy if k not in env]
    if only_env:
        parts.append(f"{', '.join(only_env)} only here")
    if only_policy:
        parts.append(f"{', '.join(only_policy)} only in the policy")
    if only_env or only_policy:
        parts[-1] += " (another algorithm)"
    return "; ".join(parts) or "the same features in another order"


MAX_ARGUMENTS = 64
"""The most arguments a saved policy may declare for one operator (the meta-env's have at most 6)."""


def plain_arguments(arguments: Any) -> dict[str, list[Any]]:
    """An env's ``arguments`` (:func:`autorl_gym.mutation.operator_arguments`) as JSON holds them (tuples as lists),
    the form a policy keeps, saves and compares."""
    return json.loads(json.dumps({str(op): list(values) for op, values in dict(arguments).items()}))


def checked_arguments(arguments: Any, path: Path) -> dict[str, list[Any]] | None:
    """A saved policy's ``arguments`` (``None``: an operator-only policy), checked: one list per operator, in the
    operators' order, each at most :data:`MAX_ARGUMENTS` long; one ``ValueError`` naming ``path`` otherwise."""
    if arguments is None:
        return None
    ok = isinstance(arguments, dict) and list(arguments) == list(OPERATORS)
    ok = ok and all(isinstance(v, list) and len(v) <= MAX_ARGUMENTS for v in arguments.values())
    if not ok:
        raise ValueError(
            f"{path}: arguments {shown(arguments)}: must map each operator {list(OPERATORS)}, in that order, to a list "
            f"of at most {MAX_ARGUMENTS} arguments"
        )
    return arguments


SAVED_EXTRAS = (("greedy", None), ("trained_episodes", 0), ("training", {}))
"""What ``policy.json`` records beyond the network (and its default where absent)."""


def checked_layout(layout: Any, path: Path) -> list[dict[str, Any]]:
    """A saved policy's slot features, checked before anything is sized from them: each a key, whether it is
    per run, a shape (up to 4 sizes) and as many finite bounds as the shape holds (so the shapes are bounded by the
    file); one ``ValueError`` naming ``path`` and the first bad entry."""
    if not isinstance(layout, list) or not layout:
        raise ValueError(
            f"{path}: layout {'is missing' if layout is None else shown(layout)}: must be a list of features"
        )
    for item in layout:
        ok = isinstance(item, dict) and isinstance(item.get("key"), str) and isinstance(item.get("per_run"), bool)
        shape = item.get("shape") if ok else None
        ok = ok and isinstance(shape, list) and len(shape) <= 4
        ok = ok and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
        for side in ("low", "high"):
            bounds = item.get(side) if ok else None
            ok = ok and isinstance(bounds, list) and len(bounds) == math.prod(shape)
            ok = ok and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in bounds
            )
        if not ok:
            raise ValueError(
                f"{path}: layout entry {shown(item)}: must hold a key, per_run, a shape and finite low and high bounds "
                f"of that shape"
            )
    return layout


def layout_features(layout: list[dict[str, Any]]) -> int:
    return sum(int(np.prod(item["shape"])) for item in layout) + N_LAST_OPERATOR + 1  # + the copy flag


def copy_flags(info: dict[str, Any] | None, batch_shape: tuple[int, ...]) -> np.ndarray:
    """Which slots selection just filled with an extra copy (``info["selected"]``, :func:`agents.pbt.copied_slots`),
    for one run ``(n_slots,)`` or a vector env's ``(M, n_slots)``; all False without ``selected``."""
    selected = None if info is None else info.get("selected")
    if selected is None:
        return np.zeros(batch_shape, dtype=bool)
    if len(batch_shape) == 1:
        return copied_slots(selected)
    return np.stack([copied_slots(row) for row in selected])


class SlotNetwork(nn.Module):
    """Slot features ``(..., features)`` -> ``(..., n_out)`` scores (the operators' logits, then those of each
    operator's arguments); starts near uniform."""

    def __init__(self, n_features: int, n_out: int, hidden_sizes: tuple[int, ...], generator: torch.Generator):
        super().__init__()
        self.hidden, self.out = tanh_mlp(n_features, hidden_sizes, n_out, generator)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return tanh_mlp_forward(self.hidden, self.out, features)


class SlotPolicy(GeneratorState):
    """A controller scoring each slot's operators with one network shared by all slots.

    Inputs are the slot's row of every per-slot observation key and the run-wide ``budget_spent`` and
    ``replay_fill``, each rescaled to [-1, 1] with the observation space's bounds, ``last_operator`` one-hot,
    and whether selection just filled the slot with an extra copy of a member (from ``info["selected"]``, as
    the PBT controller reads it). Untrained it is close to uniform (SEARL's default). It acts on any
    population size whose observation has the same per-slot keys and shapes (``max_layers``,
    ``fitness_history``, the algorithm's learning-rate keys).

    With ``arguments`` (a meta-env's ``env.arguments``, whose actions then name them: ``argument_actions=True``)
    the network also scores each operator's arguments, and a slot's decision is ``(operator, bin)``: the operator
    from the operator head, then bin ``b = 1 + k`` for argument ``k`` drawn from that operator's own head (``noop``,
    which has none, gets bin 0). The probability of a decision is ``p(operator) p(argument | operator)``; untrained,
    both are near uniform. Such a policy acts only on meta-envs whose operators have the same arguments.

    :param observation_space: a meta-env's ``Dict`` observation space (one run's, not a vector env's batch).
    :param action_space: its ``MultiDiscrete`` action space (for the operator count).
    :param hidden_sizes: the shared network's hidden layers (tanh).
    :param greedy: act with each slot's most probable operator (and argument) instead of sampling.
    :param seed: seeds the policy's torch generator (weights, sampled actions) and numpy generator (training).
    :param arguments: each operator's arguments (``env.arguments``) to name; ``None``: operators only.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.MultiDiscrete,
        hidden_sizes: Sequence[int] = (64, 64),
        greedy: bool = False,
        seed: int | None = None,
        layout: list[dict[str, Any]] | None = None,
        arguments: dict[str, Any] | None = None,
    ) -> None:
        nvec = action_nvec(action_space, same_operators=arguments is None)  # with arguments: [ops, bins] pairs
        if not hidden_sizes or any(int(h) < 1 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes must be one or more positive sizes, got {hidden_sizes!r}")
        self.arguments = None if arguments is None else plain_arguments(arguments)
        if self.arguments is not None and list(self.arguments) != list(OPERATORS):
            raise ValueError(f"arguments must name every operator {list(OPERATORS)}, got {list(self.arguments)}")
        self.n_ops = int(nvec[0])
        self.layout = layout if layout is not None else observation_layout(observation_space)
        self.argument_counts = [len(v) for v in self.arguments.values()] if self.arguments else []
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.greedy = greedy
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(int(self.rng.integers(2**62)))
        n_out = self.n_ops + sum(self.argument_counts)
        self.net = SlotNetwork(layout_features(self.layout), n_out, self.hidden_sizes, self.generator)
        self.trained_episodes = 0
        self.training: dict[str, Any] = {}

    @property
    def argument_actions(self) -> bool:
        """Whether it names the operators' arguments (it then needs a meta-env with ``argument_actions=True``)."""
        return self.arguments is not None

    # ---------------------------------------------------------------- acting
    def features(self, observation: dict[str, np.ndarray], info: dict[str, Any] | None = None) -> torch.Tensor:
        """``(..., n_slots, features)`` for one observation or a vector env's batch of them (and its info)."""
        rank = np.asarray(observation["fitness_rank"], dtype=np.float32)
        batch_shape = rank.shape  # (n_slots,) or (M, n_slots)
        parts = []
        for item in self.layout:
            value = np.asarray(observation[item["key"]], dtype=np.float32)
            low = np.asarray(item["low"], dtype=np.float32)
            high = np.asarray(item["high"], dtype=np.float32)
            if item["per_run"]:
                value = np.broadcast_to(value.reshape(*batch_shape[:-1], 1, -1), (*batch_shape, low.size))
            else:
                value = value.reshape(*batch_shape, -1)
            span = high - low
            scaled = np.where(span > 0, 2.0 * (value - low) / np.maximum(span, 1e-12) - 1.0, 0.0)
            parts.append(np.clip(scaled, -5.0, 5.0))
        last = np.asarray(observation["last_operator"]).astype(np.int64).reshape(batch_shape) + 1
        parts.append(np.eye(N_LAST_OPERATOR, dtype=np.float32)[np.clip(last, 0, N_LAST_OPERATOR - 1)])
        parts.append(np.where(copy_flags(info, batch_shape), 1.0, -1.0)[..., None])
        return torch.from_numpy(np.concatenate(parts, axis=-1).astype(np.float32))

    def logits(self, observation: dict[str, np.ndarray], info: dict[str, Any] | None = None) -> torch.Tensor:
        """Operator logits ``(..., n_slots, n_ops)`` (no gradient)."""
        with torch.no_grad():
            return self.net(self.features(observation, info))[..., : self.n_ops]

    def act(
        self, observation: dict[str, np.ndarray], info: dict[str, Any] | None = None, greedy: bool | None = None
    ) -> np.ndarray:
        """The env's action: one operator code per slot, or with arguments ``(operator, bin)`` pairs, flat (a batch of
        observations gives ``(M, n_slots)`` or ``(M, 2 n_slots)``)."""
        with torch.no_grad():
            scores = self.net(self.features(observation, info))
        return self.env_action(self.choose(scores, greedy))

    def _argument_logits(self, scores: torch.Tensor) -> list[torch.Tensor | None]:
        """Each operator's argument logits ``(..., count)`` from the network's scores (``None``: no arguments)."""
        out, start = [], self.n_ops
        for n in self.argument_counts:
            out.append(scores[..., start : start + n] if n else None)
            start += n
        return out

    def choose(self, scores: torch.Tensor, greedy: bool | None = None) -> np.ndarray:
        """Decisions from the network's scores ``(..., n_slots, n_out)``: operator codes ``(..., n_slots)``, or with
        arguments ``(..., n_slots, 2)`` (operator, bin); sampled from the policy's generator (the operators, then
        each operator's arguments, so the draws do not depend on which operators came out), or the most probable
        where ``greedy``."""
        greedy = self.greedy if greedy is None else greedy
        batch = scores.shape[:-1]

        def pick(logits: torch.Tensor) -> torch.Tensor:
            if greedy:
                return logits.argmax(dim=-1)
            probs = torch.softmax(logits, dim=-1).reshape(-1, logits.shape[-1])
            return torch.multinomial(probs, 1, generator=self.generator).reshape(batch)

        codes = pick(scores[..., : self.n_ops])
        if self.arguments is None:
            return codes.numpy().astype(np.int64)
        bins = torch.zeros_like(codes)
        for op, logits in enumerate(self._argument_logits(scores)):
            if logits is not None:
                bins = torch.where(codes == op, 1 + pick(logits), bins)
        return torch.stack([codes, bins], dim=-1).numpy().astype(np.int64)

    def env_action(self, decisions: np.ndarray) -> np.ndarray:
        """The env's action from :meth:`choose`'s decisions: the codes as they are, or ``(operator, bin)`` pairs
        flattened to ``(..., 2 n_slots)``."""
        if self.arguments is None:
            return decisions
        return decisions.reshape(*decisions.shape[:-2], -1)

    def operator_log_probs(self, scores: torch.Tensor) -> torch.Tensor:
        """``log p(operator)`` ``(..., n_ops)`` from the network's scores."""
        return torch.log_softmax(scores[..., : self.n_ops], dim=-1)

    def log_prob(self, scores: torch.Tensor, decisions: torch.Tensor) -> torch.Tensor:
        """The log-probability ``(D,)`` of decisions ``(D,)`` (codes) or ``(D, 2)`` (operator, bin) under scores
        ``(D, n_out)``: ``log p(operator) + log p(argument | operator)``."""
        codes = decisions if self.arguments is None else decisions[:, 0]
        out = self.operator_log_probs(scores).gather(-1, codes[:, None]).squeeze(-1)
        for op, logits in enumerate(self._argument_logits(scores)):
            if logits is None:
                continue
            mine = codes == op
            index = (decisions[:, 1] - 1).clamp(0, logits.shape[-1] - 1)
            chosen = torch.log_softmax(logits, -1).gather(-1, index[:, None]).squeeze(-1)
            out = out + torch.where(mine, chosen, torch.zeros_like(chosen))
        return out

    def entropy(self, scores: torch.Tensor) -> torch.Tensor:
        """The mean entropy of one decision: ``H(operator) + sum_k p(k) H(argument | k)``."""
        log_p = self.operator_log_probs(scores)
        total = -(log_p.exp() * log_p).sum(-1)
        for op, logits in enumerate(self._argument_logits(scores)):
            if logits is not None:
                log_q = torch.log_softmax(logits, -1)
                total = total - log_p[..., op].exp() * (log_q.exp() * log_q).sum(-1)
        return total.mean()

    def __call__(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        return self.act(observation, info)

    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` unless ``env``'s spaces fit: its slot features and operator count, and for a policy
        that names arguments, argument actions with the same arguments."""
        nvec = action_nvec(env.action_space)
        if self.arguments is not None:
            if not names_arguments(env):
                raise ValueError(
                    "this SlotPolicy names the operators' arguments: the meta-env needs argument_actions=True "
                    "(CLI: --argument-actions)"
                )
            theirs = plain_arguments(env.arguments)
            if theirs != self.arguments:
                differ = [op for op in OPERATORS if theirs.get(op) != self.arguments.get(op)]
                raise ValueError(
                    f"the meta-env's arguments differ from the policy's for {', '.join(differ)}: "
                    f"{shown({op: theirs.get(op) for op in differ})} here, "
                    f"{shown({op: self.arguments.get(op) for op in differ})} in the policy"
                )
            nvec = nvec[0::2]
        if np.any(nvec != self.n_ops):
            raise ValueError(f"env action space {env.action_space} does not offer the policy's {self.n_ops} operators")
        theirs = [(i["key"], i["shape"]) for i in observation_layout(env.observation_space)]
        ours = [(i["key"], i["shape"]) for i in self.layout]
        if theirs != ours:
            raise ValueError(f"the observation's slot features differ: {layout_difference(theirs, ours)}")

    # ------------------------------------------------------------ save/load
    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``policy.pt`` (tensors only) and ``policy.json`` (layout, sizes, training record)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        torch.save(self.net.state_dict(), directory / WEIGHTS_FILE)
        metadata = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_ops": self.n_ops,
            "layout": self.layout,
            "hidden_sizes": list(self.hidden_sizes),
            "greedy": self.greedy,
            **({"arguments": self.arguments} if self.arguments is not None else {}),
            "trained_episodes": self.trained_episodes,
            "training": self.training,
        }
        (directory / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike, greedy: bool | None = None, seed: int | None = None) -> SlotPolicy:
        """Rebuild a policy written by :meth:`save`. Both files are checked before anything is built
        (:func:`~agents.saved.read_metadata`, :func:`~agents.saved.read_weights`: bounded, regular files, no code
        run), and the sizes ``policy.json`` declares (layout, hidden sizes, ``n_ops``) against ``policy.pt``'s own
        tensors.

        :raises ValueError: one line naming the file: missing, not a saved SlotPolicy, malformed, or not fitting.
        """
        directory = Path(directory)
        metadata = read_metadata(directory, cls.__name__, FORMAT, FORMAT_VERSION)
        state = read_weights(directory)
        meta = directory / METADATA_FILE
        n_ops, hidden = count(metadata, "n_ops", meta), sizes(metadata, "hidden_sizes", meta)
        layout = checked_layout(metadata.get("layout"), meta)
        arguments = checked_arguments(metadata.get("arguments"), meta)
        n_out = n_ops + (sum(len(v) for v in arguments.values()) if arguments else 0)
        check_shapes(state, tanh_mlp_shapes(layout_features(layout), hidden, n_out), directory)
        saved_greedy, episodes, training = (metadata.get(k, d) for k, d in SAVED_EXTRAS)
        if not isinstance(saved_greedy, bool) or isinstance(episodes, bool) or not isinstance(episodes, int):
            raise ValueError(f"{meta}: greedy {shown(saved_greedy)} or trained_episodes {shown(episodes)} malformed")
        if not isinstance(training, dict):
            raise ValueError(f"{meta}: training is a {type(training).__name__}, not a mapping")
        if arguments is not None and n_ops != len(OPERATORS):
            raise ValueError(f"{meta}: n_ops is {n_ops}, but arguments are given for {len(OPERATORS)} operators")
        action_space = spaces.MultiDiscrete([n_ops])
        chosen_greedy = saved_greedy if greedy is None else greedy
        policy = cls(spaces.Dict(), action_space, hidden, chosen_greedy, seed, layout, arguments)
        policy.net.load_state_dict(state)
        policy.trained_episodes = episodes
        policy.training = training
        return policy

    def __repr__(self) -> str:
        named = ", arguments=True" if self.arguments is not None else ""
        return (
            f"SlotPolicy(hidden_sizes={self.hidden_sizes}, greedy={self.greedy}{named}, "
            f"episodes={self.trained_episodes})"
        )


def saved_slot_policy(directory: str | os.PathLike) -> dict[str, Any] | None:
    """The ``policy.json`` of the :class:`SlotPolicy` saved in ``directory``, or ``None`` where it holds another saved
    controller or none (a ``policy.json`` that cannot be read is left to the loader that says why)."""
    try:
        return read_metadata(Path(directory), "SlotPolicy", FORMAT, FORMAT_VERSION)
    except ValueError:
        return None


__all__ = [
    "SlotPolicy",
    "checked_layout",
    "copy_flags",
    "layout_difference",
    "observation_layout",
    "saved_slot_policy",
]
