"""A member's learner (target networks and optimisers) kept from one training phase to the next.

SEARL re-creates every member's target networks and Adam optimisers at the start of each training phase
(``RunConfig.reset_learner``, the paper's and the original code's rule): a mutation may have changed the networks'
shapes. A baseline whose networks never change shape (``single``, random-search trials, PBT's survivors) may keep
them instead, as TD3 and DQN alone do. Then the learner lives on the agent (``agent.learner``), travels with its
clones and its checkpoints (:func:`learner_state`, :func:`load_learner_state`), and is dropped by every mutation
that changes the networks (:func:`after_mutation`).

A learner (``TD3Learner``, ``DQNLearner``) exposes ``targets`` (its target networks, in a fixed order),
``optimizers`` (its Adam optimisers) and ``learning_rates()`` (the agent's current rate of each optimiser).
"""

from __future__ import annotations

from typing import Any

import torch

ADAM_KWARGS = {"fused": True}
"""Every algorithm's Adam: the fused kernel does the whole step in one call; on small networks the default per-tensor
loop costs more than the matmuls."""

KEEPS_LEARNER: frozenset[str] = frozenset({"noop", "hyperparameter"})
"""The operators after which a kept learner stays valid: nothing changed, or only a learning rate (which the kept
optimiser takes over)."""


def phase_learner(agent: Any, keep: bool) -> Any:
    """The learner of ``agent``'s next training phase: its kept one (``keep``, where it has one; its optimisers
    set to the agent's current learning rates), else a fresh ``agent.make_learner()``. With ``keep`` it stays on
    the agent for the next phase; without, the agent keeps none."""
    learner = getattr(agent, "learner", None) if keep else None
    if learner is None:
        learner = agent.make_learner()
    else:
        for optimizer, lr in zip(learner.optimizers, learner.learning_rates()):
            for group in optimizer.param_groups:
                group["lr"] = lr
    agent.learner = learner if keep else None
    return learner


def after_mutation(agent: Any, operator: str) -> None:
    """Drop ``agent``'s kept learner unless ``operator`` left its networks as they were (:data:`KEEPS_LEARNER`):
    new weights, another activation or another shape need new targets and fresh optimiser moments."""
    if operator not in KEEPS_LEARNER:
        agent.learner = None


def restore_networks(agent: Any, state: dict[str, Any], names, device: Any) -> Any:
    """``agent`` (a placeholder of the saved shape) with the networks ``names`` of an agent's ``state()`` rebuilt
    from their saved architecture and weights, moved to ``device``, and the learner it kept, if any."""
    from autorl_gym.networks import EvolvableMLP

    for name in names:
        net = EvolvableMLP(**state["arch"][name])
        net.load_state_dict(state["weights"][name])
        setattr(agent, name, net)
    agent.to(device)
    if state.get("learner") is not None:
        agent.learner = restore_learner(agent, state["learner"])
    return agent


def restore_learner(agent: Any, state: Any) -> Any:
    """A learner of ``agent`` holding ``state`` (a :func:`learner_state`, checked by :func:`load_learner_state`)."""
    learner = agent.make_learner()
    load_learner_state(learner, state)
    return learner


def learner_state(learner: Any) -> dict[str, Any]:
    """Plain data and CPU tensors of a learner: its target networks' weights and its optimisers' moments (their
    settings are the run's and are not stored)."""
    return {
        "targets": [{k: v.detach().cpu().clone() for k, v in net.state_dict().items()} for net in learner.targets],
        "optimizers": [
            {
                int(index): {
                    k: (v.detach().cpu().clone() if isinstance(v, torch.Tensor) else v) for k, v in moments.items()
                }
                for index, moments in optimizer.state_dict()["state"].items()
            }
            for optimizer in learner.optimizers
        ],
    }


def load_learner_state(learner: Any, state: Any) -> None:
    """Load a :func:`learner_state` into a fresh ``learner`` of the same agent, checked first: the right number
    of target networks and optimisers, the targets' tensors of the networks' names and shapes, the moments of
    existing parameters with their shapes and a finite step count. One ``ValueError`` names the first bad entry;
    nothing is loaded before everything is checked."""
    if not isinstance(state, dict) or set(state) != {"targets", "optimizers"}:
        raise ValueError("the learner state must have exactly 'targets' and 'optimizers'")
    targets, optimizers = state["targets"], state["optimizers"]
    if not isinstance(targets, list) or len(targets) != len(learner.targets):
        need = len(learner.targets)
        raise ValueError(f"the learner state has {_count(targets)} target networks, the agent needs {need}")
    for i, (saved, net) in enumerate(zip(targets, learner.targets)):
        expected = net.state_dict()
        if not isinstance(saved, dict) or set(saved) != set(expected):
            raise ValueError(f"target network {i} has other tensors than its network")
        for key, tensor in saved.items():
            _check_tensor(tensor, expected[key].shape, f"target network {i} {key}")
    if not isinstance(optimizers, list) or len(optimizers) != len(learner.optimizers):
        need = len(learner.optimizers)
        raise ValueError(f"the learner state has {_count(optimizers)} optimisers, the agent needs {need}")
    for i, (saved, optimizer) in enumerate(zip(optimizers, learner.optimizers)):
        params = [p for group in optimizer.param_groups for p in group["params"]]
        if not isinstance(saved, dict) or not all(isinstance(k, int) and 0 <= k < len(params) for k in saved):
            raise ValueError(f"optimiser {i}'s moments name parameters it does not have ({len(params)})")
        for index, moments in saved.items():
            if not isinstance(moments, dict) or set(moments) != {"step", "exp_avg", "exp_avg_sq"}:
                raise ValueError(f"optimiser {i} parameter {index}: Adam's moments are step, exp_avg, exp_avg_sq")
            step = moments["step"]
            _check_tensor(step, torch.Size([]), f"optimiser {i} parameter {index} step")
            if not float(step) >= 0:
                raise ValueError(f"optimiser {i} parameter {index}: step {float(step)!r} must be >= 0")
            for key in ("exp_avg", "exp_avg_sq"):
                _check_tensor(moments[key], params[index].shape, f"optimiser {i} parameter {index} {key}")
    for saved, net in zip(targets, learner.targets):
        net.load_state_dict(saved)
    for saved, optimizer in zip(optimizers, learner.optimizers):
        template = optimizer.state_dict()
        optimizer.load_state_dict({"state": saved, "param_groups": template["param_groups"]})


def _count(value: Any) -> str:
    return str(len(value)) if isinstance(value, list) else f"a {type(value).__name__}, not a list of"


def _check_tensor(value: Any, shape: torch.Size, what: str) -> None:
    if not isinstance(value, torch.Tensor) or not value.is_floating_point():
        raise ValueError(f"{what} must be a float tensor, got {type(value).__name__}")
    if value.shape != shape:
        raise ValueError(f"{what} has shape {list(value.shape)}, the network's is {list(shape)}")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{what} is not finite")
