"""Reading validated configuration tables: one-line errors that name the field.

Every section of a scenario file is read through these helpers by the module that owns it
(``swarm.scenario`` for most sections, ``swarm.link`` for ``[link]``, ``swarm.mavlink_config``
for ``[mavlink]``), so every bad value reads the same way::

    link.loss: must be a number >= 0 and <= 1, got 1.5

Unknown keys are errors: a misspelt key must not silently fall back to a default.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line naming the field."""


MISSING: Any = object()


def render(value: Any) -> str:
    """A value as the user wrote it (TOML-like), for error messages."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        inner = ", ".join(render(v) for v in value[:6])
        return f"[{inner}{', ...' if len(value) > 6 else ''}]"
    return repr(value)


class Table:
    """One TOML table being read: remembers which keys were used, so leftovers are errors."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{path or 'scenario'}: must be a table, got {render(data)}")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, default: Any = MISSING) -> Any:
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is MISSING:
            raise ScenarioError(f"{self.name(key)}: required key is missing")
        return default

    def has(self, key: str) -> bool:
        return key in self.data

    def finish(self, allowed: Sequence[str] = ()) -> None:
        known = self.used | set(allowed)
        for key in self.data:
            if key not in known:
                import difflib  # here, not at the top: every agent imports this module, few ever err

                close = difflib.get_close_matches(key, sorted(known), n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise ScenarioError(f"{self.name(key)}: unknown key{hint}")


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def number(
    value: Any,
    name: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    integer: bool = False,
) -> Any:
    """A finite number (or an integer) within the given bounds."""
    kind = "an integer" if integer else "a number"
    bounds = [f"{op} {b:g}" for op, b in ((">", gt), (">=", ge), ("<", lt), ("<=", le)) if b is not None]
    need = kind + (" " + " and ".join(bounds) if bounds else "")
    ok_type = isinstance(value, int) and not isinstance(value, bool) if integer else is_number(value)
    if not ok_type or (not integer and not math.isfinite(value)):
        raise ScenarioError(f"{name}: must be {need}, got {render(value)}")
    if (
        (gt is not None and not value > gt)
        or (ge is not None and not value >= ge)
        or (lt is not None and not value < lt)
        or (le is not None and not value <= le)
    ):
        raise ScenarioError(f"{name}: must be {need}, got {render(value)}")
    return int(value) if integer else float(value)


def string(value: Any, name: str, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{name}: must be a string, got {render(value)}")
    if choices is not None and value not in choices:
        raise ScenarioError(f"{name}: must be one of {' | '.join(choices)}, got {render(value)}")
    return value


def boolean(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{name}: must be true or false, got {render(value)}")
    return value


def vector(value: Any, name: str, length: int | None = None) -> tuple[float, ...]:
    what = f"a list of {length} numbers" if length is not None else "a list of numbers"
    if not isinstance(value, list | tuple) or not all(is_number(v) and math.isfinite(v) for v in value):
        raise ScenarioError(f"{name}: must be {what}, got {render(value)}")
    if length is not None and len(value) != length:
        raise ScenarioError(f"{name}: must be {what}, got {len(value)}")
    if not value:
        raise ScenarioError(f"{name}: must be {what}, got an empty list")
    return tuple(float(v) for v in value)


def array_of_tables(value: Any, name: str) -> list[Any]:
    """``[[name]]`` entries as a list (each still to be read with :class:`Table`)."""
    if not isinstance(value, list | tuple):
        raise ScenarioError(f"{name}: must be an array of tables [[{name}]], got {render(value)}")
    return list(value)


def id_range(ids: Sequence[int]) -> str:
    """``0..21`` for ids 0..N-1, else the ids listed."""
    if list(ids) == list(range(len(ids))):
        return f"0..{len(ids) - 1}"
    return ", ".join(str(i) for i in ids)


def freeze(value: Any) -> Any:
    """Nested mappings and lists as read-only mappings and tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """The inverse of :func:`freeze`: plain dicts and lists."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [thaw(v) for v in value]
    return value
