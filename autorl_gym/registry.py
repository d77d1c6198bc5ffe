"""The algorithm registry: every inner algorithm SEARL can tune is registered by one call, as Gymnasium registers
an environment (``gymnasium.register(id, entry_point)``)::

    from autorl_gym import register_algorithm

    register_algorithm("my_td3", "my_package.my_td3:MyTD3")

The entry point names an :class:`~autorl_gym.algorithms.base.Algorithm` subclass; it is imported the first time the
algorithm is needed (a run, a saved agent of its kind, the configuration's sections). From then on
``algorithm="my_td3"`` works in :class:`~autorl_gym.config.SEARLConfig`, :class:`~autorl_gym.env.SEARLEnv` and every
method. An installed package makes its algorithm known to every process, the CLI and Ray's workers included
(``autorl-gym run --algorithm my_td3``), by an entry point in the group ``autorl_gym.algorithms``, as Gymnasium's
plugins declare theirs::

    [project.entry-points."autorl_gym.algorithms"]
    my_td3 = "my_package.my_td3:MyTD3"

Each is registered, by name, the first time the registry is read; nothing is imported until it is used.
``examples/custom_algorithm.py`` is the guide.

The order of registration is the order in which ``algorithm="auto"`` tries the algorithms on a task's action space.
"""

from __future__ import annotations

import functools
import importlib
import re
from typing import TYPE_CHECKING

from autorl_gym.coercion import shown

if TYPE_CHECKING:
    from autorl_gym.algorithms.base import Algorithm

_ENTRY_POINTS: dict[str, str] = {}
"""Name -> ``"module:Class"``, in registration order."""
NAME = re.compile(r"[a-z][a-z0-9_]*")
ENTRY_POINT = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


def register_algorithm(name: str, entry_point: str) -> None:
    """Register an inner algorithm under ``name``.

    :param name: its value of ``RunConfig.algorithm`` and the ``kind`` of its saved agents: lower-case letters,
        digits and ``_``, starting with a letter; not ``"auto"``.
    :param entry_point: ``"module:Class"``, an :class:`~autorl_gym.algorithms.base.Algorithm` subclass whose agent
        class has ``KIND == name``. It is imported lazily, on first use.
    :raises ValueError: a malformed name or entry point, or a name already registered to another entry point
        (registering the same pair again does nothing).
    """
    if not isinstance(name, str) or not NAME.fullmatch(name) or name == "auto":
        raise ValueError(
            f"invalid algorithm name {shown(name)}: lower-case letters, digits and '_', starting with a letter, "
            "and not 'auto'"
        )
    if not isinstance(entry_point, str) or not ENTRY_POINT.fullmatch(entry_point):
        raise ValueError(f"invalid entry point {shown(entry_point)} for algorithm {name!r}: must be 'module:Class'")
    if _ENTRY_POINTS.get(name, entry_point) != entry_point:
        raise ValueError(f"algorithm {name!r} is already registered as {_ENTRY_POINTS[name]!r}")
    _ENTRY_POINTS[name] = entry_point
    get_algorithm.cache_clear()


PLUGIN_GROUP = "autorl_gym.algorithms"
"""The entry-point group in which installed packages declare their algorithms (name = "module:Class")."""


@functools.cache
def load_plugins() -> tuple[str, ...]:
    """Register every algorithm that installed packages declare in :data:`PLUGIN_GROUP` (once per process; their
    modules are imported only when used). Returns their names."""
    from importlib.metadata import entry_points

    names = []
    for entry in entry_points(group=PLUGIN_GROUP):
        register_algorithm(entry.name, entry.value)
        names.append(entry.name)
    return tuple(names)


def registered() -> tuple[str, ...]:
    """The registered algorithms' names, in registration order (the built-in ones, then installed plugins, then
    those registered by a call)."""
    load_plugins()
    return tuple(_ENTRY_POINTS)


def algorithm_names() -> tuple[str, ...]:
    """The values ``RunConfig.algorithm`` takes: ``"auto"`` and every registered name."""
    return ("auto", *registered())


@functools.cache
def get_algorithm(name: str) -> type[Algorithm]:
    """The algorithm registered as ``name``, imported on first use.

    :param name: a registered name (not ``"auto"``: :func:`autorl_gym.algorithms.resolve_algorithm` resolves it).
    :raises ValueError: ``name`` is not registered (naming the registered ones), or its entry point does not
        import to an ``Algorithm`` whose agents are of that kind.
    """
    from autorl_gym.algorithms.base import Algorithm

    if name not in registered():
        raise ValueError(f"invalid algorithm={shown(name)}: must be one of {algorithm_names()}")
    entry_point = _ENTRY_POINTS[name]
    module, _, attribute = entry_point.partition(":")
    try:
        algorithm = getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"algorithm {name!r}: its entry point {entry_point!r} does not import ({exc})") from None
    if not (isinstance(algorithm, type) and issubclass(algorithm, Algorithm)):
        raise ValueError(f"algorithm {name!r}: {entry_point!r} is not a subclass of autorl_gym Algorithm")
    if algorithm.name != name:
        raise ValueError(
            f"algorithm {name!r}: {entry_point!r}'s agents are of kind {algorithm.name!r}; its agent class's KIND "
            "must be the registered name"
        )
    return algorithm


# The built-in algorithms, in the order "auto" tries them.
register_algorithm("td3", "autorl_gym.algorithms.td3:TD3")
register_algorithm("dqn", "autorl_gym.algorithms.dqn:DQN")
register_algorithm("sac", "autorl_gym.algorithms.sac:SAC")
register_algorithm("ddpg", "autorl_gym.algorithms.ddpg:DDPG")
