"""Checking a setting's value against its dataclass field: one clear error naming the field, the value and what is
allowed (used by :mod:`autorl_gym.config`)."""

from __future__ import annotations

import difflib
import math
import numbers
import os
import reprlib
import stat
import types
import typing
from typing import Any


def bounded(text: str, limit: int = 300) -> str:
    """``text`` cut to ``limit`` characters (an error message never prints a hostile value whole)."""
    return text if len(text) <= limit else text[:limit] + "..."


def shown(value: Any, limit: int = 120) -> str:
    """``repr(value)``, :func:`bounded` to ``limit`` characters."""
    short = reprlib.Repr()
    short.maxstring = short.maxother = limit
    short.maxlist = short.maxtuple = short.maxdict = 8
    return bounded(short.repr(value), limit)


def rounded(value: Any, digits: int = 3) -> Any:
    """``value`` with every float in it (in dicts, lists and tuples too) to ``digits`` significant digits, for
    messages and logs (``0.00096``, not ``0.0009599999999999999``)."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}")
    if isinstance(value, dict):
        return {k: rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v, digits) for v in value]
    return value


def first_mismatch(got: dict[str, Any], declared: dict[str, Any]) -> str | None:
    """The first key whose value in ``got`` (saved shapes) differs from ``declared`` (in ``declared``'s order, then
    the keys only ``got`` has), or ``None`` where the two are equal."""
    if got == declared:
        return None
    return ([k for k in declared if got.get(k) != declared[k]] or [k for k in got if k not in declared])[0]


def check(ok: bool, name: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ValueError(f"invalid {name}={shown(value)}: must be {allowed}")


def int_in(value: Any, low: int, high: int, what: str) -> int:
    """``value`` if it is an integer (not a bool) in ``low..high``; one ``ValueError`` naming ``what`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{what} {shown(value)}: must be an integer in {low}..{high:,}")
    return value


def closest(value: Any, names: Any) -> str | None:
    """The name in ``names`` closest to ``value`` (difflib, as a "did you mean"), or ``None``."""
    close = difflib.get_close_matches(str(value), [str(n) for n in names], n=1, cutoff=0.5)
    return close[0] if close else None


def did_you_mean(value: Any, names: Any) -> str:
    """``"; did you mean 'x'?"`` for the name in ``names`` closest to ``value``, else ``""``."""
    close = closest(value, names)
    return f"; did you mean {close!r}?" if close else ""


def suggest(key: str, valid: Any) -> str:
    return did_you_mean(key, valid) or f"; valid names: {', '.join(sorted(valid))}"


def coerce(klass: type, name: str, value: Any) -> Any:
    """Check ``value`` against the field's annotation; accept lists for tuples and ints for floats."""
    hint = typing.get_type_hints(klass)[name]
    origin = typing.get_origin(hint)
    if origin is tuple:
        (item_type, _ellipsis) = typing.get_args(hint)
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise TypeError(f"invalid {name}={shown(value)}: must be a list of {item_type.__name__}")
        return tuple(coerce_scalar(name, v, item_type) for v in value)
    if origin in (typing.Union, types.UnionType):
        (kind,) = [a for a in typing.get_args(hint) if a is not type(None)]  # only Optional[X] is used
        return None if value is None else coerce_scalar(name, value, kind)
    return coerce_scalar(name, value, hint)


def coerce_scalar(name: str, value: Any, kind: type) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise TypeError(f"invalid {name}={shown(value)}: must be true or false")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise TypeError(f"invalid {name}={shown(value)}: must be an integer")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"invalid {name}={shown(value)}: must be a number")
        if not math.isfinite(value):
            raise ValueError(f"invalid {name}={shown(value)}: must be finite")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise TypeError(f"invalid {name}={shown(value)}: must be a string")
        return value
    raise AssertionError(f"unsupported field type {kind} for {name}")  # pragma: no cover


MAX_CONFIG_BYTES = 1_000_000


def read_config_text(path: str | os.PathLike, where: str) -> str:
    """The text of the config file ``path``, read bounded (:data:`MAX_CONFIG_BYTES`), from a regular file only (a
    FIFO would block the reader, ``/dev/zero`` never end); one ``ValueError`` naming ``where`` otherwise."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise ValueError(f"{where} is not a regular file")
        with open(path, encoding="utf-8") as f:
            text = f.read(MAX_CONFIG_BYTES + 1)
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {where}: {exc}") from exc
    if len(text) > MAX_CONFIG_BYTES:
        raise ValueError(f"{where} is larger than {MAX_CONFIG_BYTES:,} bytes; a config is a few kB")
    return text


def load_yaml(text: str, where: str) -> Any:
    """``yaml.safe_load`` that refuses aliases (a few hundred bytes of them expand to gigabytes, and a config
    needs none) and duplicate keys (the later one would silently win)."""
    import yaml

    class Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                raise yaml.YAMLError(f"YAML aliases are not allowed in a config ({self.peek_event().start_mark})")
            return super().compose_node(parent, index)

        def construct_mapping(self, node, deep=False):
            seen: set = set()
            duplicates: set[str] = set()
            for key_node, _ in node.value:  # one pass: a set, not a count per key (20k keys took 11 s)
                key = self.construct_object(key_node, deep=True)
                try:
                    hash(key)
                    marker = (True, key)
                except TypeError:  # an unhashable (list or mapping) key: compared by its text
                    marker = (False, repr(key))
                if marker in seen:
                    duplicates.add(str(key))
                seen.add(marker)
            if duplicates:
                raise yaml.YAMLError(f"duplicate keys {bounded(str(sorted(duplicates)))} ({node.start_mark})")
            return super().construct_mapping(node, deep)

    try:
        return yaml.load(text, Loader=Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ValueError(f"{where} is not a valid config: {bounded(str(exc))}") from exc
    except RecursionError:  # thousands of nested brackets: no config is nested deeper than its sections
        raise ValueError(f"{where} is not a valid config: nested too deeply") from None
