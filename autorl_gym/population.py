"""An individual: an agent, its hyperparameters and its lineage."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from autorl_gym.algorithms import Agent, agent_from_state, get_algorithm, kind_of
from autorl_gym.coercion import first_mismatch, int_in, shown
from autorl_gym.config import ACTIVATIONS, MAX_DIM, MAX_LAYERS, MAX_UNITS, SEARLConfig
from autorl_gym.networks import mlp_parameter_count
from autorl_gym.registry import registered


@dataclass
class Individual:
    """One population member.

    :param id: unique id within a run (selected copies get new ids).
    :param parent_id: id this individual was copied from (``None`` for the start population).
    :param generation: generation in which this copy was made.
    :param agent: the TD3 or DQN agent (networks and learning rates).
    :param fitness: fitness of the latest evaluation (``None`` before the first).
    :param fitness_history: fitness of this lineage, oldest first (inherited by copies).
    :param age: generations this lineage's weights have been trained (inherited, +1 per training phase).
    :param last_operator: operator code applied in the latest mutation (-1 for none).
    :param last_mutation: the record of the latest mutation.
    """

    id: int
    parent_id: int | None
    generation: int
    agent: Agent
    fitness: float | None = None
    fitness_history: list[float] = field(default_factory=list)
    age: int = 0
    last_operator: int = -1
    last_mutation: dict[str, Any] = field(default_factory=dict)
    saturation: float = 0.0
    """Fraction of probe states of the replay on which the actor's action lies within 1 % of the bounds."""

    def clone(self, new_id: int, generation: int) -> Individual:
        """An independent copy with a new id whose parent is this individual."""
        return Individual(
            id=new_id,
            parent_id=self.id,
            generation=generation,
            agent=self.agent.clone(),
            fitness=self.fitness,
            fitness_history=list(self.fitness_history),
            age=self.age,
            last_operator=self.last_operator,
            last_mutation=dict(self.last_mutation),
            saturation=self.saturation,
        )

    def state(self) -> dict[str, Any]:
        """Plain data and tensors that rebuild this individual exactly (see :meth:`from_state`)."""
        return {
            "id": self.id,
            "parent_id": self.parent_id,
            "generation": self.generation,
            "fitness": self.fitness,
            "fitness_history": list(self.fitness_history),
            "age": self.age,
            "last_operator": self.last_operator,
            "last_mutation": self.last_mutation,
            "saturation": self.saturation,
            "agent": self.agent.state(),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any], device: str = "cpu") -> Individual:
        """A member of a checkpoint (checked by :func:`check_agent_file`, :func:`check_agent_state` and
        :func:`check_saved_weights`)."""
        fields = {k: v for k, v in state.items() if k != "agent"}
        return cls(agent=agent_from_state(state["agent"], device), **fields)

    def hyperparameters(self) -> dict[str, Any]:
        """The evolving hyperparameters, as plain values."""
        a = self.agent
        hyperparameters = {
            "hidden_sizes": a.hidden_sizes,
            "activation": {name: net.activation for name, net in a.networks.items()},
            **{name: getattr(a, name) for name in a.LEARNING_RATES},  # TD3: actor_lr, critic_lr; DQN: lr
        }
        torso = getattr(a, "torso", None)
        if torso is not None:  # a pixel DQN's convolutional torso
            hyperparameters["activation"]["cnn"] = torso.activation
            hyperparameters["cnn"] = {"channels": torso.channels, "kernels": torso.kernels, "strides": torso.strides}
        return hyperparameters


def check_agent_state(
    agent: dict[str, Any], cfg: SEARLConfig, expected: dict[str, tuple[int | None, int]], kind: str
) -> None:
    """A saved agent's (``state()``) kind, networks, shapes, activations and learning rates, checked against the
    config's caps and the task's dimensions (``expected``: network name -> (in, out)) before anything is built; a
    ``ValueError`` names the first bad one."""
    p, m = cfg.population, cfg.mutation
    saved_kind = kind_of(agent)
    if saved_kind != kind:
        raise ValueError(f"a {saved_kind.upper()} agent, the run's algorithm is {kind!r}")
    if sorted(agent["arch"]) != sorted(expected):
        raise ValueError(f"networks {sorted(agent['arch'])}, the run's agents have {sorted(expected)}")
    for name, (in_dim, out_dim) in expected.items():
        arch = agent["arch"][name]
        sizes = list(arch["hidden_sizes"])
        if arch["out_dim"] != out_dim or (in_dim is not None and arch["in_dim"] != in_dim):
            got = f"{arch['in_dim']} -> {arch['out_dim']}"
            raise ValueError(f"{name} maps {got}, the task needs {in_dim} -> {out_dim}")
        if not 1 <= len(sizes) <= p.max_layers or not all(1 <= int(h) <= p.max_units for h in sizes):
            raise ValueError(f"{name} hidden sizes {sizes[:8]} outside the caps ({p.max_layers} x {p.max_units})")
        if arch["activation"] not in ACTIVATIONS or bool(arch["layer_norm"]) != p.layer_norm:
            raise ValueError(f"{name} activation {arch['activation']!r} / layer_norm {arch['layer_norm']!r}")
    for name in get_algorithm(kind).learning_rates:
        lr = float(agent[name])
        if not m.lr_min <= lr <= m.lr_max:
            raise ValueError(f"{name}={lr!r} outside [lr_min, lr_max] = [{m.lr_min}, {m.lr_max}]")


def check_agent_file(agent: Any) -> None:
    """A saved agent (``state()``, as ``best_agent.pt`` holds it), checked before anything is built: its kind, its
    networks, every size against the code's limits (``MAX_LAYERS``, ``MAX_UNITS``: not the caps the file itself
    names) and its weights' memory against this machine's. One ``ValueError`` names the first bad entry."""
    if not isinstance(agent, dict):
        raise ValueError(f"the agent is a {type(agent).__name__}, not a mapping")
    kind = kind_of(agent)
    if kind not in registered():
        raise ValueError(f"agent kind {shown(kind)}: must be one of {sorted(registered())}")
    algorithm = get_algorithm(kind)
    arch = agent.get("arch")
    if not isinstance(arch, dict) or frozenset(arch) not in algorithm.agent_networks:
        names = sorted(arch) if isinstance(arch, dict) else arch
        raise ValueError(
            f"networks {shown(names)}: a {kind.upper()} agent has {[sorted(n) for n in algorithm.agent_networks]}"
        )
    params, features = 0, None
    torso = agent.get("pixels") if algorithm.pixels else None
    if torso is not None:  # first: its output is what the streams read
        from autorl_gym.cnn import check_layers, spatial_sizes, torso_features

        if not isinstance(torso, dict):
            raise ValueError("the agent's torso settings are not a mapping")
        try:
            check_layers(torso.get("channels"), torso.get("kernels"), torso.get("strides"),
                         int_in(torso.get("max_conv_layers"), 1, 6, "max_conv_layers"),
                         int_in(torso.get("max_channels"), 1, MAX_UNITS, "max_channels"))  # fmt: skip
        except TypeError as exc:
            raise ValueError(f"the agent's torso: {exc}") from None
        hw = torso.get("input_hw")
        if not isinstance(hw, list) or len(hw) != 2:
            raise ValueError(f"torso input_hw {shown(hw)}: must be [height, width]")
        for n in hw:
            int_in(n, 1, MAX_UNITS, "torso input_hw")
        sizes = spatial_sizes(hw, torso["kernels"], torso["strides"])
        if len(sizes) != len(torso["kernels"]) + 1:
            raise ValueError(f"torso input_hw {hw} too small for its kernels and strides")
        channels = [int_in(torso.get("in_channels"), 1, MAX_UNITS, "torso in_channels"), *torso["channels"]]
        params += sum(a * b * k * k + b for a, b, k in zip(channels, channels[1:], torso["kernels"]))
        features = torso_features(hw, channels, torso["kernels"], torso["strides"])
    for name, net in arch.items():
        if not isinstance(net, dict):
            raise ValueError(f"network {name!r} is not a mapping")
        sizes = net.get("hidden_sizes")
        if not isinstance(sizes, list) or not 1 <= len(sizes) <= MAX_LAYERS:
            raise ValueError(f"{name} hidden sizes {shown(sizes)}: 1 to {MAX_LAYERS} layers")
        if features is None:
            widths = [int_in(net.get("in_dim"), 1, MAX_DIM, f"{name} in_dim")]
        elif net.get("in_dim") != features:  # a pixel stream reads the torso's features, however many
            raise ValueError(f"{name} in_dim {shown(net.get('in_dim'))}: the torso gives {features:,} features")
        else:
            widths = [features]
        widths += [int_in(h, 1, MAX_UNITS, f"{name} hidden size") for h in sizes]
        widths.append(int_in(net.get("out_dim"), 1, MAX_DIM, f"{name} out_dim"))
        int_in(net.get("max_layers"), 1, MAX_LAYERS, f"{name} max_layers")
        int_in(net.get("max_units"), 1, MAX_UNITS, f"{name} max_units")
        if net.get("activation") not in ACTIVATIONS:
            raise ValueError(f"{name} activation {shown(net.get('activation'))}: must be one of {ACTIVATIONS}")
        params += mlp_parameter_count(widths, noisy=bool(net.get("noisy")), norm_every_layer=True)
    algorithm.check_saved_agent(agent)
    from autorl_gym.replay import physical_memory

    need, have = 4 * params, physical_memory()
    if need > have // 2:
        raise ValueError(f"the agent's networks need {need / 2**30:.1f} GiB, more than half this machine's memory")


def check_saved_weights(agent: dict[str, Any]) -> None:
    """Every network's saved weights (of an agent :func:`check_agent_file` passed) against the shapes its saved
    architecture declares, before anything is built: each network is made on torch's ``meta`` device (shapes, no
    memory), so that an architecture larger than the file's own tensors (a few kB declaring gigabytes) is one
    ``ValueError`` naming the network and the weight, not a network built to be refused."""
    import torch

    from autorl_gym.cnn import EvolvableCNN
    from autorl_gym.networks import EvolvableMLP

    weights = agent.get("weights")
    if not isinstance(weights, dict):
        raise ValueError("the agent's weights are not a mapping of its networks")
    declared = {name: (EvolvableMLP, arch) for name, arch in agent["arch"].items()}
    if agent.get("pixels") is not None:
        declared["torso"] = (EvolvableCNN, {"activation": agent.get("activation", "relu"), **agent["pixels"]})
    for name, (network, arch) in declared.items():
        with torch.device("meta"):
            shapes = {k: list(v.shape) for k, v in network(**arch).state_dict().items()}
        saved = weights.get(name)
        if not isinstance(saved, dict) or not all(isinstance(v, torch.Tensor) for v in saved.values()):
            raise ValueError(f"the {name} weights are not a mapping of tensors")
        got = {k: list(v.shape) for k, v in saved.items()}
        key = first_mismatch(got, shapes)
        if key is not None:
            raise ValueError(
                f"{name} weights: size mismatch for {shown(key)}: {shown(got.get(key))} saved, "
                f"{shown(shapes.get(key))} declared by its architecture"
            )
