"""The seam between SEARL and its inner algorithms: what a task is, what an agent offers, what an algorithm provides.

SEARL itself (:class:`~autorl_gym.searl.SEARL`) never asks which algorithm runs: it probes the task once
(:class:`TaskSpec`), looks the algorithm up in the registry (:func:`autorl_gym.registry.get_algorithm`) and from
then on calls the run's :class:`Algorithm` object and the :class:`Agent` protocol. A new algorithm is one folder
(or module) that defines an :class:`Algorithm` subclass, and one :func:`~autorl_gym.registry.register_algorithm`
call (``examples/custom_algorithm.py`` is the guide). It must provide:

* an agent class meeting :class:`Agent` (its ``KIND`` is the registered name; networks the operators grow and
  re-activate, learning rates the hyperparameter operator changes, ``act``, ``clone``, ``state``/``from_state``,
  ``make_learner``);
* the class attributes of :class:`Algorithm` without a default (``agent_class``, ``space_description``) and the
  methods below that raise ``NotImplementedError``; its networks are declared once, by :meth:`Algorithm.networks`;
* at least a reference trainer backend (``"sequential"``) meeting :class:`autorl_gym.trainers.Trainer`, every other
  backend equal to it in a test (``tests/test_algorithm_contract.py`` runs the contract over every registered one).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np
import torch

from autorl_gym.coercion import check
from autorl_gym.devices import check_device
from autorl_gym.tasks import TaskSpec

if TYPE_CHECKING:
    from autorl_gym.config import SEARLConfig
    from autorl_gym.evaluation import Rollout
    from autorl_gym.networks import EvolvableMLP
    from autorl_gym.replay import ReplayMemory
    from autorl_gym.trainers import Trainer


def kept_learner_trainer(name: str) -> str:
    """The backend for ``trainer=name`` with ``reset_learner=False``: only the reference keeps the members' target
    networks and optimisers between phases, so ``"auto"`` is ``"sequential"`` and another name is refused."""
    if name not in ("auto", "sequential"):
        raise ValueError(
            f"invalid trainer={name!r} with reset_learner=False: only 'sequential' keeps the members' target "
            "networks and optimisers between training phases"
        )
    return "sequential"


class Agent(Protocol):
    """What every inner agent offers the rest of SEARL (TD3's and DQN's agents do)."""

    KIND: ClassVar[str]
    """The registry name of its algorithm (a saved agent's ``kind``; :attr:`Algorithm.name` is read from it)."""
    SHARED_ACTIVATION: ClassVar[bool]
    """One new activation for all networks (the activation operator), or one each."""
    LEARNING_RATES: ClassVar[tuple[str, ...]]
    """The learning-rate attributes the hyperparameter operator may change (:attr:`Algorithm.learning_rates`)."""
    device: torch.device
    learner: Any
    """The target networks and optimisers of a training phase (:mod:`~autorl_gym.algorithms.learner`)."""

    @property
    def networks(self) -> dict[str, EvolvableMLP]:
        """Name -> network, every one the operators grow and re-activate."""
        ...

    @property
    def policy_net(self) -> EvolvableMLP:
        """The network whose sizes the architecture operator reads (and, with ``lockstep``, the one a lockstep
        evaluation stacks; with ``measures_saturation``, the tanh network whose saturation is measured)."""
        ...

    @property
    def gaussian_networks(self) -> list[EvolvableMLP]:
        """The networks whose weight matrices the gaussian operator perturbs."""
        ...

    @property
    def hidden_sizes(self) -> list[int]: ...

    def act(self, obs: np.ndarray, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """Actions for a batch of observations; ``noise=None``: noise-free."""
        ...

    def act_from_output(self, output: torch.Tensor, noise: float | None, rng: np.random.Generator) -> np.ndarray:
        """Only where the algorithm has ``lockstep``: :meth:`act` given ``policy_net``'s output for the batch (the
        lockstep evaluation stacks many members' policy networks into one pass)."""
        ...

    def clone(self) -> Agent: ...

    def state(self) -> dict[str, Any]: ...

    @classmethod
    def from_state(cls, state: dict[str, Any], device: str | torch.device = "cpu") -> Agent: ...

    def make_learner(self) -> Any: ...

    def trained_state(self) -> dict[str, Any]:
        """What a training phase changes besides the weights and the learner, as plain data (SAC: its
        ``log_alpha``; TD3 and DQN: nothing), for an executor to send back."""
        ...

    def load_trained_state(self, state: dict[str, Any]) -> None:
        """Take over a :meth:`trained_state`."""
        ...

    def parameters_finite(self) -> bool: ...

    def to(self, device: str | torch.device) -> Agent: ...


class Algorithm:
    """One inner algorithm of a run: built once per run with the run's resolved config and task
    (``algorithm(cfg, spec)``), it makes the run's agents, replays and trainer, and says how they are evaluated,
    stored, checked and restored. The class attributes and class methods describe the algorithm without a run."""

    agent_class: ClassVar[type]
    """Its agent class (meeting :class:`Agent`). Its ``KIND`` is this algorithm's :attr:`name`, its
    ``LEARNING_RATES`` this algorithm's :attr:`learning_rates`: both are read from it, never declared twice."""
    name: ClassVar[str]
    """Its name in ``RunConfig.algorithm`` and in a saved agent's ``kind`` (``agent_class.KIND``)."""
    learning_rates: ClassVar[tuple[str, ...]]
    """The learning rates its agents hold (``agent_class.LEARNING_RATES``; checked against ``lr_min``/``lr_max``)."""
    settings: ClassVar[type | None] = None
    """Its settings dataclass, the configuration's section named after it (``cfg.td3``; ``None``: it has none).
    Field names must differ from every other section's; a ``validate()`` method checks their ranges."""
    space_description: ClassVar[str]
    """The action spaces it handles, in words (for errors)."""
    auto: ClassVar[bool] = True
    """Whether ``algorithm="auto"`` picks it for the spaces it handles (the first in the registry that does)."""
    backends: ClassVar[tuple[str, ...]] = ("sequential",)
    """Its trainer backends; ``"sequential"`` is the reference."""
    agent_networks: ClassVar[tuple[frozenset[str], ...]]
    """The sets of network names a saved agent of this kind may hold (the keys :meth:`networks` may have)."""
    lockstep: ClassVar[bool] = False
    """Whether its members may be evaluated in lockstep (``evaluator="lockstep"``: one stacked actor pass)."""
    pixels: ClassVar[bool] = False
    """Whether its agents can read frame stacks (a convolutional torso)."""
    measures_saturation: ClassVar[bool] = False
    """Whether its agents have a bounded (tanh) policy network whose saturation the observation reports."""
    random_search_space: ClassVar[Any]
    """The :class:`~autorl_gym.search_space.SearchSpace` random search draws its trials from (the paper's)."""
    cnn_search_space: ClassVar[Any] = None
    """With ``pixels``: the :class:`~autorl_gym.search_space.CNNSearchSpace` of a trial's torso."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        agent = cls.__dict__.get("agent_class")
        if agent is not None:  # the name and the rates are the agent's
            cls.name = agent.KIND
            cls.learning_rates = tuple(agent.LEARNING_RATES)

    # ------------------------------------------------------------ without a run
    @classmethod
    def handles(cls, space: gym.Space) -> bool:
        """Whether this algorithm can act in an action space like ``space``."""
        raise NotImplementedError

    @classmethod
    def check_task(cls, spec: TaskSpec) -> None:
        """One ``ValueError`` where this algorithm cannot run on the task (beyond its action space)."""
        if spec.pixels and not cls.pixels:
            raise ValueError(
                f"task {spec.task!r} has pixel observations {spec.observation_space}: {cls.name.upper()} has no "
                "CNN torso (algorithm='dqn' has one)"
            )

    @classmethod
    def resolve_trainer(
        cls, name: str, device: str | torch.device, population_size: int, pixels: bool, keep_learner: bool
    ) -> str:
        """The concrete backend for ``trainer=name`` (``"auto"`` resolved by this algorithm's rule), checked to run
        here; one ``ValueError`` otherwise. Only the reference keeps members' learners between phases."""
        check_device(device)
        if name != "auto" and name not in cls.backends:
            raise ValueError(
                f"invalid trainer={name!r} for algorithm={cls.name!r}: {cls.name.upper()} trains with "
                + " or ".join(repr(b) for b in cls.backends)
            )
        if keep_learner:
            return kept_learner_trainer(name)
        return cls.auto_trainer(device, population_size, pixels) if name == "auto" else cls.check_backend(name, device)

    @classmethod
    def auto_trainer(cls, device: str | torch.device, population_size: int, pixels: bool) -> str:
        """What ``trainer="auto"`` is for this algorithm (the reference unless a subclass measured better)."""
        return "sequential"

    @classmethod
    def check_backend(cls, name: str, device: str | torch.device) -> str:
        """``name`` after checking that it can run on ``device`` (one clear error otherwise)."""
        return name

    @classmethod
    def default_exploration(cls) -> float:
        """The exploration a trained agent acts with outside a run (``predict(deterministic=False)``): the
        configuration's default."""
        raise NotImplementedError

    @classmethod
    def agent_from_state(cls, state: dict[str, Any], device: str | torch.device = "cpu") -> Agent:
        """Rebuild one of its agents from the agent's ``state()`` (checked before: :mod:`autorl_gym.population`)."""
        return cls.agent_class.from_state(state, device)

    @classmethod
    def check_settings(cls, cfg: SEARLConfig) -> None:
        """One ``ValueError`` where a setting of its own section does not fit the run: ``replay_capacity`` below its
        batch size, or a learning rate of its own (a field ending in ``_lr``, as SAC's ``alpha_lr``) outside
        ``[lr_min, lr_max]``, the bounds its observation shows. Called by :meth:`SEARLConfig.validate` for a named
        algorithm, and by :func:`autorl_gym.algorithms.resolve_run` for the one ``"auto"`` picks."""
        if cls.settings is None:
            return
        section, m = cfg.section(cls.name), cfg.mutation
        batch, capacity = section.batch_size, cfg.run.replay_capacity
        check(capacity >= batch, "replay_capacity", capacity, f">= the batch size of {cls.name.upper()} ({batch})")
        for name in (f.name for f in dataclasses.fields(section) if f.name.endswith("_lr")):
            lr = getattr(section, name)
            check(m.lr_min <= lr <= m.lr_max, name, lr, f"within [lr_min, lr_max] = [{m.lr_min}, {m.lr_max}]")

    @classmethod
    def check_saved_agent(cls, agent: dict[str, Any]) -> None:
        """Checks of a saved agent beyond its networks (its top-level sizes), before anything is built."""

    @classmethod
    def check_fits(cls, agent: Agent, spec: TaskSpec) -> None:
        """One ``ValueError`` where ``agent`` cannot act in the task of ``spec``."""
        raise NotImplementedError

    # ----------------------------------------------------------------- a run
    def __init__(self, cfg: SEARLConfig, spec: TaskSpec) -> None:
        self.cfg, self.spec = cfg, spec
        self.check_task(spec)

    @property
    def mutation_cfg(self):
        """The mutation settings of this algorithm's members."""
        return self.cfg.mutation

    @property
    def exploration(self) -> float:
        """The exploration setting its members act with during evaluation (noise or epsilon)."""
        raise NotImplementedError

    def new_agent(self, start: dict[str, Any], generator: torch.Generator) -> Agent:
        """A start member with ``start``'s hidden sizes, activation and learning rates."""
        raise NotImplementedError

    def new_replay(self) -> ReplayMemory:
        raise NotImplementedError

    def make_trainer(self) -> Trainer:
        """The run's trainer: ``cfg.run.trainer`` (already resolved) of this algorithm."""
        raise NotImplementedError

    def networks(self) -> dict[str, tuple[int | None, int]]:
        """Its agents' networks for this task, declared once: name -> (inputs, outputs) (``None`` inputs: they
        read a torso's evolving features, :meth:`torso_features` at the start). Saved agents are checked against
        it; the memory estimate and the stacked trainers' cost model are read from it."""
        raise NotImplementedError

    def torso_features(self) -> int:
        """The features a start member's torso gives its networks (with ``pixels``)."""
        raise NotImplementedError

    @property
    def batch_size(self) -> int:
        """Transitions per gradient step: its section's ``batch_size``."""
        return self.cfg.section(self.name).batch_size

    @property
    def noisy_layers(self) -> bool:
        """Whether its networks' layers are noisy (each holds noise buffers: the memory estimate)."""
        return False

    def network_widths(self, hidden: Sequence[int]) -> tuple[list[list[int]], bool, int]:
        """For the memory estimate before anything is built: each start network's widths (inputs, hidden sizes,
        outputs), whether its layers are noisy, and the batch size of its updates (all read from :meth:`networks`
        and the settings)."""
        widths = [[self.torso_features() if i is None else i, *hidden, o] for i, o in self.networks().values()]
        return widths, self.noisy_layers, self.batch_size

    def store(self, replay: ReplayMemory, result: Rollout) -> None:
        """A rollout's transitions into ``replay``."""
        t = result.transitions
        replay.add(t["obs"], t["actions"], t["rewards"], t["next_obs"], t["terminated"])

    def after_start_evaluation(self, population: Sequence[Any], reward_range: tuple[float, float]) -> None:
        """Called once, after the start population's evaluation, before anything has trained."""

    def after_evaluation(self, reward_range: tuple[float, float], generation: int) -> None:
        """Called after every later evaluation with the rewards it saw."""

    def restored(self, population: Sequence[Any]) -> None:
        """Called after a checkpoint's population was loaded."""


__all__ = ["Agent", "Algorithm", "TaskSpec"]
