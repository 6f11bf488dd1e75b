"""Every wire message and key expression of the swarm, in one place (docs/ARCHITECTURE.md, "Wire").

Layout of every message (little-endian, no padding)::

    b"CG"  version:u8 (= 1)  type:u8  fields...

Fields are float64 (``d``), uint32 (``I``) or int32 (``i``). Diagnostics carries the surface
dimension ``n`` and the neighbour count as uint32 prefixes before its variable-length parts.

Receivers validate everything (magic, version, type, exact length, finite values, id = key) and
raise :class:`MessageError` with a stable ``reason`` code, which they count in a
:class:`RejectCounter`; a sequence number going backwards is caught by :class:`SequenceGuard`.
:func:`decode_or_count` does all of this in one call and never raises on bad input, so a
malformed sample can never take down a process that serves others.

Sequence numbers are uint32: at 50 Hz they wrap after ~2.7 years, which no run reaches, so
wrap-around is treated as going backwards (and needs an explicit ``SequenceGuard.reset``).
"""

from __future__ import annotations

import math
import operator
import struct
import threading
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, fields
from functools import partial
from typing import Any, ClassVar, TypeVar

from cgvf import compiled

MAGIC = b"CG"
VERSION = 1
MAX_ROBOT_ID = 2**31 - 1
"""Robot ids are uint32 on the wire but must fit int32 too (Diagnostics' neighbour ids)."""
MAX_DIMENSION = 1024
MAX_NEIGHBOURS = 65535
_UINT32_MAX = 2**32 - 1

REASONS = (
    "short",
    "magic",
    "version",
    "type",
    "length",
    "non_finite",
    "id_mismatch",
    "seq_backwards",
    "seq_jump",
    "from_future",
    "range",
)
"""Stable reject reason codes; receivers report counts under exactly these names."""

_HEADER = struct.Struct("<2sBB")


class MessageError(ValueError):
    """A received payload was rejected.

    Parameters
    ----------
    reason : str
        One of :data:`REASONS`; stable, so it can be counted and reported.
    detail : str
        A human-readable explanation naming the field.
    """

    def __init__(self, reason: str, detail: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"MessageError.reason: must be one of {REASONS}, got {reason!r}")
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


# --------------------------------------------------------------------------- keys


def _check_segment(value: str, field_name: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{field_name}: must be a non-empty string, got {value!r}")
    bad = set(value) & set("/*$?#")
    if bad:
        raise ValueError(f"{field_name}: must not contain {''.join(sorted(bad))!r}, got {value!r}")
    return value


def _check_id(robot_id: int, field_name: str = "robot_id") -> int:
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or not 0 <= robot_id <= MAX_ROBOT_ID:
        raise ValueError(f"{field_name}: must be an integer in [0, {MAX_ROBOT_ID}], got {robot_id!r}")
    return robot_id


class _Keys:
    """Key expressions under ``cgvf/<swarm>/...``; use the module instance :data:`keys`."""

    @staticmethod
    def prefix(swarm: str) -> str:
        return f"cgvf/{_check_segment(swarm, 'swarm.id')}"

    def _robot(self, kind: str, swarm: str, robot_id: int) -> str:
        return f"{self.prefix(swarm)}/{kind}/{_check_id(robot_id)}"

    def omega(self, swarm: str, robot_id: int) -> str:
        return self._robot("omega", swarm, robot_id)

    def omega_all(self, swarm: str) -> str:
        """Every robot's state on the all-to-all key (the neighbourhood scheme off)."""
        return f"{self.prefix(swarm)}/omega/*"

    # The neighbourhood scheme (agent/neighbourhood.py): every state on the key of the cell of its
    # Omega in the drifting frame, every k-th also on an all-robots slow key. A robot id is the
    # last segment of all three forms, so ``parse_robot_id`` reads each.

    def omega_cell(self, swarm: str, cell: tuple[int, int], robot_id: int) -> str:
        """``cgvf/<swarm>/omega/c/<cx>/<cy>/<id>``: robot ``robot_id``'s full-rate state in ``cell``."""
        return f"{self.prefix(swarm)}/omega/c/{int(cell[0])}/{int(cell[1])}/{_check_id(robot_id)}"

    def omega_cell_any(self, swarm: str, robot_id: int) -> str:
        """Robot ``robot_id``'s full-rate state in any cell (its publication right)."""
        return f"{self.prefix(swarm)}/omega/c/*/*/{_check_id(robot_id)}"

    def omega_cell_all(self, swarm: str, cell: tuple[int, int]) -> str:
        """Every robot's full-rate state in one cell."""
        return f"{self.prefix(swarm)}/omega/c/{int(cell[0])}/{int(cell[1])}/*"

    def omega_cells_all(self, swarm: str) -> str:
        """Every robot's full-rate state in any cell (the recorder, the live view)."""
        return f"{self.prefix(swarm)}/omega/c/*/*/*"

    def omega_slow(self, swarm: str, robot_id: int) -> str:
        """``cgvf/<swarm>/omega/a/<id>``: the copy of every k-th state that every robot hears."""
        return f"{self.prefix(swarm)}/omega/a/{_check_id(robot_id)}"

    def omega_slow_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/omega/a/*"

    def omega_any(self, swarm: str) -> str:
        """Every RobotState key of either scheme (access rules)."""
        return f"{self.prefix(swarm)}/omega/**"

    @staticmethod
    def is_omega_slow(key: object) -> bool:
        """True for a slow-key RobotState (a copy of a full-rate one)."""
        return "/omega/a/" in str(key)

    def target(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/target"

    def estimate(self, swarm: str, robot_id: int) -> str:
        return self._robot("estimate", swarm, robot_id)

    def estimate_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/estimate/*"

    def cmd(self, swarm: str, robot_id: int) -> str:
        return self._robot("cmd", swarm, robot_id)

    def cmd_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/cmd/*"

    def pose(self, swarm: str, robot_id: int) -> str:
        return self._robot("pose", swarm, robot_id)

    def pose_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/pose/*"

    def diag(self, swarm: str, robot_id: int) -> str:
        return self._robot("diag", swarm, robot_id)

    def diag_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/diag/*"

    def stats(self, swarm: str, role: str, process_id: int) -> str:
        return f"{self.prefix(swarm)}/stats/{_check_segment(role, 'role')}/{_check_id(process_id, 'id')}"

    def stats_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/stats/**"

    def alive(self, swarm: str, role: str, process_id: int) -> str:
        """Liveliness token key ``cgvf/<swarm>/alive/<role>/<id>`` (role: agent, target, bridge, ...)."""
        return f"{self.prefix(swarm)}/alive/{_check_segment(role, 'role')}/{_check_id(process_id, 'id')}"

    def alive_all(self, swarm: str, role: str | None = None) -> str:
        """Every liveliness token of the swarm, or of one role."""
        if role is None:
            return f"{self.prefix(swarm)}/alive/**"
        return f"{self.prefix(swarm)}/alive/{_check_segment(role, 'role')}/*"

    def ready(self, swarm: str, role: str, process_id: int) -> str:
        """Start-barrier token ``cgvf/<swarm>/ready/<role>/<id>``: declared once the process (or, for
        role ``vehicle``, the vehicle: armed, in GUIDED/OFFBOARD, holding) can start at the epoch."""
        return f"{self.prefix(swarm)}/ready/{_check_segment(role, 'role')}/{_check_id(process_id, 'id')}"

    def ready_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/ready/**"

    def startup(self, swarm: str, vehicle_id: int, phase: str) -> str:
        """Liveliness token ``cgvf/<swarm>/startup/vehicle/<id>/<phase>`` of a vehicle's start-up phase
        (the bridge holds exactly one per vehicle), so a waiting launcher can say what it waits for."""
        vehicle = _check_id(vehicle_id, "id")
        return f"{self.prefix(swarm)}/startup/vehicle/{vehicle}/{_check_segment(phase, 'phase')}"

    def startup_all(self, swarm: str) -> str:
        return f"{self.prefix(swarm)}/startup/vehicle/*/*"

    def epoch(self, swarm: str) -> str:
        """The run's :class:`EpochAnnouncement` (published and answered to queries by the target)."""
        return f"{self.prefix(swarm)}/epoch"

    def clock(self, swarm: str, robot_id: int) -> str:
        """An agent's clock queryable ``cgvf/<swarm>/clock/<id>``, answered with a :class:`ClockReading`."""
        return self._robot("clock", swarm, robot_id)


keys = _Keys()


def parse_role_id(key: object) -> tuple[str, int]:
    """(role, id) of a ``.../ready/<role>/<id>`` or ``.../alive/<role>/<id>`` key.

    Raises
    ------
    ValueError
        If the key does not end in ``<role>/<id>``.
    """
    parts = str(key).split("/")
    if len(parts) < 5:
        raise ValueError(f"key {str(key)!r}: expected cgvf/<swarm>/<kind>/<role>/<id>")
    return parts[3], parse_robot_id(key)


def parse_robot_id(key: object) -> int:
    """The robot id in the last segment of a key (``cgvf/demo/omega/3`` -> 3).

    Parameters
    ----------
    key : str or zenoh.KeyExpr
        The sample's key expression.

    Raises
    ------
    ValueError
        If the last segment is not a decimal id in [0, MAX_ROBOT_ID].
    """
    text = str(key)
    last = text.rsplit("/", 1)[-1]
    if not last.isdigit() or not last.isascii():
        raise ValueError(f"key {text!r}: last segment must be a robot id, got {last!r}")
    return _check_id(int(last), f"key {text!r} robot id")


def parse_kind(key: object) -> str:
    """The message kind segment of a key (``cgvf/demo/omega/3`` -> ``"omega"``)."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != "cgvf":
        raise ValueError(f"key {str(key)!r}: not under cgvf/<swarm>/")
    return parts[2]


# --------------------------------------------------------------------------- messages

_M = TypeVar("_M", bound="_Message")


def _as_floats(value: Any, count: int, where: str) -> tuple[float, ...]:
    try:
        items = tuple(map(float, value))  # one C-level pass: every published message comes here
    except TypeError as error:
        raise ValueError(f"{where}: must be a sequence of {count} numbers, got {value!r}") from error
    if count >= 0 and len(items) != count:
        raise ValueError(f"{where}: must have {count} values, got {len(items)}")
    return items


def _as_uint32(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        try:
            as_int = int(value)  # numpy integers
        except (TypeError, ValueError) as error:
            raise ValueError(f"{where}: must be an integer, got {value!r}") from error
        if as_int != value:
            raise ValueError(f"{where}: must be an integer, got {value!r}")
        value = as_int
    if not 0 <= value <= _UINT32_MAX:
        raise ValueError(f"{where}: must be in [0, {_UINT32_MAX}], got {value}")
    return value


def _header(buf: bytes, type_code: int, name: str) -> None:
    if len(buf) < _HEADER.size:
        raise MessageError("short", f"{name}: {len(buf)} bytes, shorter than the {_HEADER.size}-byte header")
    magic, version, got_type = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise MessageError("magic", f"{name}: magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise MessageError("version", f"{name}: version {version}, this build speaks {VERSION}")
    if got_type != type_code:
        raise MessageError("type", f"{name}: type code {got_type}, expected {type_code}")


def _check_finite(name: str, field_name: str, values: Iterable[float]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise MessageError("non_finite", f"{name}.{field_name}: {v!r}")


_KEYS_SEEN: set[tuple[str, str, int | None]] = set()
"""(key, kind, robot id) triples that passed :func:`_check_key`: a receiver sees the same few
keys at every sample, so each is checked once. Bounded by ``_KEYS_SEEN_MAX`` (cleared when full);
set membership and ``add`` are atomic, so Zenoh's threads may share it."""
_KEYS_SEEN_MAX = 65536


def _check_key(msg: _Message, key: object | None) -> None:
    if key is None:
        return
    robot_id = getattr(msg, "robot_id", None)
    text = key if type(key) is str else str(key)
    seen = (text, msg.KIND, robot_id)
    if seen in _KEYS_SEEN:
        return
    # Fast path for the common, correct case; anything else is diagnosed below.
    if text.startswith("cgvf/") and text.endswith(
        f"/{msg.KIND}" if robot_id is None else f"/{msg.KIND}/{robot_id}"
    ) and text.count("/") == (2 if robot_id is None else 3):
        if len(_KEYS_SEEN) >= _KEYS_SEEN_MAX:
            _KEYS_SEEN.clear()
        _KEYS_SEEN.add(seen)
        return
    try:
        kind = parse_kind(key)
    except ValueError as error:
        raise MessageError("type", str(error)) from None
    if kind != msg.KIND:
        raise MessageError("type", f"{type(msg).__name__} on key {str(key)!r} (expected .../{msg.KIND}/...)")
    if robot_id is None:
        return
    try:
        key_id = parse_robot_id(key)
    except ValueError as error:
        raise MessageError("id_mismatch", str(error)) from None
    if key_id != robot_id:
        raise MessageError("id_mismatch", f"{type(msg).__name__}.robot_id {robot_id} but key {str(key)!r}")
    # a longer correct key (a cell's, the slow one) is remembered too: checked once, not per message
    if len(_KEYS_SEEN) >= _KEYS_SEEN_MAX:
        _KEYS_SEEN.clear()
    _KEYS_SEEN.add(seen)


def _slot_setters(cls: type[_Message]) -> tuple[tuple[Any, int, int], ...]:
    """(slot setter, first index, stop index) of each field of ``cls``, kept on the class: the
    frozen slots dataclass's own member descriptors, resolved once, so a decode sets each field
    without ``object.__setattr__``'s lookup (it runs for every neighbour's state at 50 Hz)."""
    setters = []
    for field_name, start, stop in cls._SLICES:
        descriptor = getattr(cls, field_name, None)
        set_field = getattr(descriptor, "__set__", None)
        if set_field is None:  # not a slot (a subclass without slots): the generic path
            set_field = partial(_set_attribute, field_name=field_name)
        setters.append((set_field, start, stop))
    cls._SETTERS = tuple(setters)
    return cls._SETTERS


def _set_attribute(msg: object, value: Any, field_name: str) -> None:
    object.__setattr__(msg, field_name, value)


class _Message:
    """Shared machinery of the fixed-layout messages: a struct built from ``_LAYOUT``."""

    __slots__ = ()
    TYPE: ClassVar[int]
    KIND: ClassVar[str]
    # (field name, struct code, count); count 0 = scalar.
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]]
    _STRUCT: ClassVar[struct.Struct]
    # (field name, first index, stop index or 0 for a scalar) into the unpacked tuple.
    _SLICES: ClassVar[tuple[tuple[str, int, int], ...]]
    _FLOATS: ClassVar[operator.itemgetter[Any]]
    _HAS_ID: ClassVar[bool]
    _SETTERS: ClassVar[tuple[tuple[Any, int, int], ...]]  # from_bytes's, made on first use

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        layout = cls.__dict__.get("_LAYOUT")
        if layout is not None:
            cls._STRUCT = struct.Struct("<2sBB" + "".join(code * max(count, 1) for _, code, count in layout))
            slices, floats, i = [], [], 3
            for field_name, code, count in layout:
                width = max(count, 1)
                slices.append((field_name, i, i + count if count else 0))
                if code == "d":
                    floats.extend(range(i, i + width))
                i += width
            cls._SLICES = tuple(slices)
            if len(floats) < 2:
                raise TypeError(f"{cls.__name__}: the finite check expects at least two float fields")
            cls._FLOATS = operator.itemgetter(*floats)
            cls._HAS_ID = layout[0][0] == "robot_id"

    def __post_init__(self) -> None:
        # Every message an agent publishes is built here, 50 times a second: the common, valid
        # case in one pass without building error texts; anything unusual (numpy integers, bools,
        # a wrong length, a value out of range) goes through the checks below, which name the field.
        try:
            for field_name, code, count in self._LAYOUT:
                value = getattr(self, field_name)
                if count:
                    value = tuple(map(float, value))
                    if len(value) != count:
                        raise ValueError(field_name)
                elif code == "I":
                    limit = MAX_ROBOT_ID if field_name == "robot_id" else _UINT32_MAX
                    if type(value) is not int or not 0 <= value <= limit:
                        raise ValueError(field_name)
                else:
                    value = float(value)
                object.__setattr__(self, field_name, value)
        except (TypeError, ValueError):
            self._check_fields()

    def _check_fields(self) -> None:
        name = type(self).__name__
        for field_name, code, count in self._LAYOUT:
            value = getattr(self, field_name)
            where = f"{name}.{field_name}"
            if count:
                object.__setattr__(self, field_name, _as_floats(value, count, where))
            elif code == "I":
                value = _as_uint32(value, where)
                if field_name == "robot_id":
                    _check_id(value, where)
                object.__setattr__(self, field_name, value)
            else:
                object.__setattr__(self, field_name, float(value))

    def to_bytes(self) -> bytes:
        """Encode as ``b"CG" version type fields...`` (little-endian)."""
        values: list[Any] = []
        for field_name, _, count in self._LAYOUT:
            value = getattr(self, field_name)
            if count:
                values.extend(value)
            else:
                values.append(value)
        return self._STRUCT.pack(MAGIC, VERSION, self.TYPE, *values)

    @classmethod
    def from_bytes(cls: type[_M], buf: bytes | bytearray | memoryview, key: object | None = None) -> _M:
        """Decode and validate a payload.

        Parameters
        ----------
        buf : bytes-like
            The payload.
        key : str or zenoh.KeyExpr, optional
            The sample's key; when given, its kind must match the message and its robot id
            must equal the message's ``robot_id``.

        Raises
        ------
        MessageError
            With reason short, magic, version, type, length, non_finite, id_mismatch or range.
        """
        if len(buf) != cls._STRUCT.size:
            _header(bytes(buf), cls.TYPE, cls.__name__)  # a header problem is the better reason
            raise MessageError("length", f"{cls.__name__}: {len(buf)} bytes, expected {cls._STRUCT.size}")
        flat = cls._STRUCT.unpack(buf)
        if flat[0] != MAGIC or flat[1] != VERSION or flat[2] != cls.TYPE:
            _header(bytes(buf), cls.TYPE, cls.__name__)
        # This runs for every sample of every neighbour at 50 Hz: one C-level pass over the floats,
        # and the per-field diagnosis only once something is wrong.
        if not all(map(math.isfinite, cls._FLOATS(flat))):
            for field_name, start, stop in cls._SLICES:
                values = flat[start:stop] if stop else (flat[start],)
                if isinstance(values[0], float):
                    _check_finite(cls.__name__, field_name, values)
        if cls._HAS_ID and flat[3] > MAX_ROBOT_ID:
            raise MessageError("range", f"{cls.__name__}.robot_id: {flat[3]} > {MAX_ROBOT_ID}")
        msg = object.__new__(cls)
        setters = cls.__dict__.get("_SETTERS")
        if setters is None:
            setters = _slot_setters(cls)
        for set_field, start, stop in setters:
            set_field(msg, flat[start] if stop == 0 else flat[start:stop])
        if key is not None:
            _check_key(msg, key)
        return msg

    def key(self, swarm: str) -> str:
        """The key this message is published on."""
        robot_id = getattr(self, "robot_id", None)
        if robot_id is None:
            return f"{keys.prefix(swarm)}/{self.KIND}"
        return f"{keys.prefix(swarm)}/{self.KIND}/{robot_id}"


@dataclass(frozen=True, slots=True)
class RobotState(_Message):
    """Robot i's virtual coordinates, published at the publish rate on ``cgvf/<swarm>/omega/<id>``.

    Attributes
    ----------
    robot_id : int
    seq : int
        Per-sender sequence number (uint32), strictly increasing.
    t_send : float
        Swarm time at which ``omega_rad`` was valid [s].
    omega_rad : tuple of 2 floats
        Omega_i [rad].
    omega_rate_rad_s : tuple of 2 floats
        dOmega_i/dt (desired_law) [rad/s] when ``omega_rad`` was valid: what the robot reported,
        for tools that watch the swarm. Receivers never extrapolate a neighbour with it (the
        barrier's stiffness makes it jitter); they predict along the target's drift and bound
        the error by ``speed_bound_rad_s`` (docs/NETWORKED.md).
    speed_bound_rad_s : float
        The sender's promise: its speed relative to the target's drift stays below this while the
        message is younger than the neighbour timeout [rad/s] (``cgvf.networked.SpeedPromises``);
        receivers bound how far it can be from its prediction by this times the message's age.
    """

    TYPE: ClassVar[int] = 1
    KIND: ClassVar[str] = "omega"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_send", "d", 0),
        ("omega_rad", "d", 2),
        ("omega_rate_rad_s", "d", 2),
        ("speed_bound_rad_s", "d", 0),
    )

    robot_id: int
    seq: int
    t_send: float
    omega_rad: tuple[float, float]
    omega_rate_rad_s: tuple[float, float]
    speed_bound_rad_s: float = 50.0


_STATE_STRUCT = RobotState._STRUCT
_STATE_FLOATS = RobotState._FLOATS
_STATE_HEADER = (MAGIC, VERSION, RobotState.TYPE)
_STATE_KIND = RobotState.KIND


def robot_state_fields(
    buf: bytes, key: str
) -> tuple[int, int, float, tuple[float, float], float] | None:
    """``(robot_id, seq, t_send, omega_rad, speed_bound_rad_s)`` of a well-formed RobotState on a
    key already checked for its id (``_check_key``'s cache), or None for anything else.

    The receive path's shortcut for the common case: what it returns is what
    ``RobotState.from_bytes(buf, key)`` holds, with no object built. None says nothing about why;
    the caller then runs ``from_bytes`` (or :func:`decode_or_count`), which names the reason,
    and remembers the key once it is correct."""
    if len(buf) != _STATE_STRUCT.size or type(key) is not str:
        return None
    flat = _STATE_STRUCT.unpack(buf)
    robot_id = flat[3]
    if (
        flat[:3] != _STATE_HEADER
        or robot_id > MAX_ROBOT_ID
        or not all(map(math.isfinite, _STATE_FLOATS(flat)))
        or (key, _STATE_KIND, robot_id) not in _KEYS_SEEN
    ):
        return None
    return robot_id, flat[4], flat[5], flat[6:8], flat[10]


@dataclass(frozen=True, slots=True)
class TargetState(_Message):
    """The virtual target's Omega* and its rate (dynamic_virtual_target), on ``cgvf/<swarm>/target``."""

    TYPE: ClassVar[int] = 2
    KIND: ClassVar[str] = "target"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("seq", "I", 0),
        ("t_send", "d", 0),
        ("omega_rad", "d", 2),
        ("omega_rate_rad_s", "d", 2),
    )

    seq: int
    t_send: float
    omega_rad: tuple[float, float]
    omega_rate_rad_s: tuple[float, float]


@dataclass(frozen=True, slots=True)
class EstimateState(_Message):
    """Robot i's estimate of Omega* [rad] for the distributed estimator, on ``.../estimate/<id>``."""

    TYPE: ClassVar[int] = 3
    KIND: ClassVar[str] = "estimate"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_send", "d", 0),
        ("omega_hat_rad", "d", 2),
    )

    robot_id: int
    seq: int
    t_send: float
    omega_hat_rad: tuple[float, float]


@dataclass(frozen=True, slots=True)
class VelocityCommand(_Message):
    """Velocity command u_i in the swarm's ENU frame [m/s], agent -> bridge, on ``.../cmd/<id>``."""

    TYPE: ClassVar[int] = 4
    KIND: ClassVar[str] = "cmd"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_send", "d", 0),
        ("vel_enu_m_s", "d", 3),
    )

    robot_id: int
    seq: int
    t_send: float
    vel_enu_m_s: tuple[float, float, float]


_CMD_STRUCT = VelocityCommand._STRUCT
_ENCODE_ERRORS = (struct.error, TypeError, ValueError)


def encode_robot_state(
    robot_id: int, seq: int, t_send: float, omega_rad: Sequence[float], omega_rate_rad_s: Sequence[float],
    speed_bound_rad_s: float,
) -> bytes:
    """``RobotState(...).to_bytes()``, the same bytes, without the object for a sender's own
    ints and floats; anything else is built as the message, which checks it and names the field."""
    if type(robot_id) is int and type(seq) is int and robot_id <= MAX_ROBOT_ID:
        try:
            (w1, w2), (r1, r2) = omega_rad, omega_rate_rad_s
            return _STATE_STRUCT.pack(
                MAGIC, VERSION, RobotState.TYPE, robot_id, seq, t_send, w1, w2, r1, r2, speed_bound_rad_s
            )
        except _ENCODE_ERRORS:
            pass
    return RobotState(robot_id, seq, t_send, omega_rad, omega_rate_rad_s, speed_bound_rad_s).to_bytes()  # type: ignore[arg-type]


def encode_velocity_command(robot_id: int, seq: int, t_send: float, vel_enu_m_s: Sequence[float]) -> bytes:
    """``VelocityCommand(...).to_bytes()`` as :func:`encode_robot_state` is RobotState's."""
    if type(robot_id) is int and type(seq) is int and robot_id <= MAX_ROBOT_ID:
        try:
            v1, v2, v3 = vel_enu_m_s
            return _CMD_STRUCT.pack(MAGIC, VERSION, VelocityCommand.TYPE, robot_id, seq, t_send, v1, v2, v3)
        except _ENCODE_ERRORS:
            pass
    return VelocityCommand(robot_id, seq, t_send, vel_enu_m_s).to_bytes()  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class VehiclePose(_Message):
    """A vehicle's measured position [m] and velocity [m/s] in ENU, bridge -> agent, on ``.../pose/<id>``.

    ``t_send`` is the measurement time (swarm time [s]), not the publish time.
    """

    TYPE: ClassVar[int] = 5
    KIND: ClassVar[str] = "pose"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_send", "d", 0),
        ("pos_enu_m", "d", 3),
        ("vel_enu_m_s", "d", 3),
    )

    robot_id: int
    seq: int
    t_send: float
    pos_enu_m: tuple[float, float, float]
    vel_enu_m_s: tuple[float, float, float]


_POSE_STRUCT = VehiclePose._STRUCT


def encode_vehicle_pose(
    robot_id: int, seq: int, t_send: float, pos_enu_m: Sequence[float], vel_enu_m_s: Sequence[float]
) -> bytes:
    """``VehiclePose(...).to_bytes()`` as :func:`encode_robot_state` is RobotState's: what the
    bridge sends for every telemetry pose of every vehicle."""
    if type(robot_id) is int and type(seq) is int and robot_id <= MAX_ROBOT_ID:
        try:
            (p1, p2, p3), (v1, v2, v3) = pos_enu_m, vel_enu_m_s
            return _POSE_STRUCT.pack(MAGIC, VERSION, VehiclePose.TYPE, robot_id, seq, t_send, p1, p2, p3, v1, v2, v3)
        except _ENCODE_ERRORS:
            pass
    return VehiclePose(robot_id, seq, t_send, pos_enu_m, vel_enu_m_s).to_bytes()  # type: ignore[arg-type]


_DIAG_HEAD = struct.Struct("<2sBBIIdII")  # header, robot_id, seq, t_s, n, neighbour count
_DIAG_TAIL = struct.Struct("<IIIId")  # four counters, t_compute_s
_DIAG_VECTORS = ("x", "omega", "omega_hat", "omega_rate", "phi", "eta", "u")


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """One robot's full state per control step, for the recorder, on ``cgvf/<swarm>/diag/<id>``.

    Positions and velocities are in the swarm frame (ENU, REP 103), the frame f(Omega) is in;
    Omega is the surface's virtual coordinates (w1, w2) [rad]. Times are swarm time [s]
    (``swarm.clock``: 0 at the epoch), except ``t_compute_s``, a duration on the process's clock.

    Attributes
    ----------
    robot_id : int
        The robot i (uint32, equal to the key's ``<id>``); no unit.
    seq : int
        Counts this robot's Diagnostics from 1 (uint32, wraps); no unit.
    t_s : float
        Swarm time of the control step [s].
    x : tuple of n floats
        Position x_i [m], swarm frame (ENU); from the vehicle's pose in mavlink mode.
    omega : tuple of 2 floats
        Omega_i [rad] at ``t_s``.
    omega_hat : tuple of 2 floats
        The robot's Omega* at ``t_s`` [rad]: the target's broadcast extrapolated, or the
        consensus estimate (cgvf.estimator) for a robot that does not hear the target.
    omega_rate : tuple of 2 floats
        dOmega_i/dt over the last tick as the robot moved (safety limits included) [rad/s];
        zero before the first tick.
    phi : tuple of n floats
        Surface error phi_i = x_i - f(Omega_i) (err_phi) [m], swarm frame.
    eta : tuple of 2 floats
        Repulsion eta_i (de_eta): a term of dOmega_i/dt (desired_law) [rad/s].
    u : tuple of n floats
        Velocity command u_i (desired_law) [m/s], swarm frame (ENU); the law's, before the
        mavlink mode's lag compensation (VelocityCommand carries what is sent).
    min_neighbour_distance : float
        Smallest ||Omega_i - Omega_k|| over N_i(t) [rad], Omega space (not metres); ``inf`` when
        N_i(t) is empty (the only non-finite value a Diagnostics may carry).
    neighbour_ids : tuple of int
        N_i(t) at this step: the robots within the sensing radius in Omega; ids, no unit.
    missed_deadlines : int
        Control ticks skipped because a tick overran the next one's deadline [ticks].
    link_dropped : int
        Received messages the scenario's link model (``[link]`` loss and bursts) dropped,
        summed over senders [messages].
    link_delayed : int
        Received messages the link model delivered later than they arrived [messages].
    rx_rejected : int
        Payloads this process rejected on receive (:data:`REASONS`: malformed, wrong key,
        duplicate or out-of-window sequence number, from the future), over every stream it
        hears [payloads]; the count by reason stays in the process (its ``RejectCounter``).
    t_compute_s : float
        Time the control step took on the process's monotonic clock (``time.perf_counter``,
        not CPU time) [s].

    The four counters are cumulative since the process started, pre-epoch included (uint32).
    """

    TYPE: ClassVar[int] = 6
    KIND: ClassVar[str] = "diag"

    robot_id: int
    seq: int
    t_s: float
    x: tuple[float, ...]
    omega: tuple[float, float]
    omega_hat: tuple[float, float]
    omega_rate: tuple[float, float]
    phi: tuple[float, ...]
    eta: tuple[float, float]
    u: tuple[float, ...]
    min_neighbour_distance: float
    neighbour_ids: tuple[int, ...]
    missed_deadlines: int = 0
    link_dropped: int = 0
    link_delayed: int = 0
    rx_rejected: int = 0
    t_compute_s: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        where = "Diagnostics.robot_id"
        set_(self, "robot_id", _check_id(_as_uint32(self.robot_id, where), where))
        set_(self, "seq", _as_uint32(self.seq, "Diagnostics.seq"))
        set_(self, "t_s", float(self.t_s))
        x = _as_floats(self.x, -1, "Diagnostics.x")
        n = len(x)
        if not 1 <= n <= MAX_DIMENSION:
            raise ValueError(f"Diagnostics.x: dimension must be in [1, {MAX_DIMENSION}], got {n}")
        set_(self, "x", x)
        for field_name, count in (("omega", 2), ("omega_hat", 2), ("omega_rate", 2), ("phi", n),
                                  ("eta", 2), ("u", n)):
            set_(self, field_name, _as_floats(getattr(self, field_name), count, f"Diagnostics.{field_name}"))
        set_(self, "min_neighbour_distance", float(self.min_neighbour_distance))
        ids = tuple(_check_id(_as_uint32(i, "Diagnostics.neighbour_ids"), "Diagnostics.neighbour_ids")
                    for i in self.neighbour_ids)
        if len(ids) > MAX_NEIGHBOURS:
            raise ValueError(f"Diagnostics.neighbour_ids: at most {MAX_NEIGHBOURS}, got {len(ids)}")
        set_(self, "neighbour_ids", ids)
        for field_name in ("missed_deadlines", "link_dropped", "link_delayed", "rx_rejected"):
            set_(self, field_name, _as_uint32(getattr(self, field_name), f"Diagnostics.{field_name}"))
        set_(self, "t_compute_s", float(self.t_compute_s))

    @property
    def n(self) -> int:
        """Surface dimension n (length of x, phi and u)."""
        return len(self.x)

    def to_bytes(self) -> bytes:
        """Encode; ``n`` and the neighbour count are uint32 prefixes in the fixed head."""
        n, k = len(self.x), len(self.neighbour_ids)
        body = struct.pack(
            f"<{3 * n + 9}d{k}i",
            *self.x, *self.omega, *self.omega_hat, *self.omega_rate, *self.phi, *self.eta, *self.u,
            self.min_neighbour_distance, *self.neighbour_ids,
        )
        return b"".join((
            _DIAG_HEAD.pack(MAGIC, VERSION, self.TYPE, self.robot_id, self.seq, self.t_s, n, k),
            body,
            _DIAG_TAIL.pack(self.missed_deadlines, self.link_dropped, self.link_delayed, self.rx_rejected,
                            self.t_compute_s),
        ))

    @staticmethod
    def wire_size(n: int, neighbours: int) -> int:
        """Encoded size [bytes] for dimension n and a neighbour count."""
        return _DIAG_HEAD.size + 8 * (3 * n + 9) + 4 * neighbours + _DIAG_TAIL.size

    @classmethod
    def from_bytes(cls, buf: bytes | bytearray | memoryview, key: object | None = None) -> Diagnostics:
        """Decode and validate (see :meth:`RobotState.from_bytes`); also checks n and the counts."""
        buf = bytes(buf)
        _header(buf, cls.TYPE, "Diagnostics")
        if len(buf) < _DIAG_HEAD.size:
            raise MessageError("short", f"Diagnostics: {len(buf)} bytes, head needs {_DIAG_HEAD.size}")
        _, _, _, robot_id, seq, t_s, n, k = _DIAG_HEAD.unpack_from(buf)
        if robot_id > MAX_ROBOT_ID:
            raise MessageError("range", f"Diagnostics.robot_id: {robot_id} > {MAX_ROBOT_ID}")
        if not 1 <= n <= MAX_DIMENSION:
            raise MessageError("range", f"Diagnostics.n: {n} not in [1, {MAX_DIMENSION}]")
        if k > MAX_NEIGHBOURS:
            raise MessageError("range", f"Diagnostics.neighbour count: {k} > {MAX_NEIGHBOURS}")
        expected = cls.wire_size(n, k)
        if len(buf) != expected:
            raise MessageError("length",
                               f"Diagnostics: {len(buf)} bytes, expected {expected} for n={n}, k={k}")
        floats = struct.unpack_from(f"<{3 * n + 9}d", buf, _DIAG_HEAD.size)
        ids = struct.unpack_from(f"<{k}i", buf, _DIAG_HEAD.size + 8 * (3 * n + 9))
        tail = _DIAG_TAIL.unpack_from(buf, expected - _DIAG_TAIL.size)
        _check_finite("Diagnostics", "t_s", (t_s,))
        sizes = (n, 2, 2, 2, n, 2, n)
        parts: dict[str, tuple[float, ...]] = {}
        i = 0
        for field_name, size in zip(_DIAG_VECTORS, sizes, strict=True):
            parts[field_name] = floats[i : i + size]
            _check_finite("Diagnostics", field_name, parts[field_name])
            i += size
        min_distance = floats[i]
        if math.isnan(min_distance) or min_distance < 0.0:
            raise MessageError("non_finite" if math.isnan(min_distance) else "range",
                               f"Diagnostics.min_neighbour_distance: {min_distance!r}")
        if any(j < 0 for j in ids):
            raise MessageError("range", f"Diagnostics.neighbour_ids: negative id in {ids}")
        t_compute_s = tail[4]
        _check_finite("Diagnostics", "t_compute_s", (t_compute_s,))
        if t_compute_s < 0.0:
            raise MessageError("range", f"Diagnostics.t_compute_s: {t_compute_s!r} < 0")
        msg = cls(robot_id=robot_id, seq=seq, t_s=t_s, min_neighbour_distance=min_distance, neighbour_ids=ids,
                  missed_deadlines=tail[0], link_dropped=tail[1], link_delayed=tail[2], rx_rejected=tail[3],
                  t_compute_s=t_compute_s, **parts)  # type: ignore[arg-type]
        _check_key(msg, key)  # type: ignore[arg-type]
        return msg

    def key(self, swarm: str) -> str:
        """The key this message is published on."""
        return keys.diag(swarm, self.robot_id)


@dataclass(frozen=True, slots=True)
class ProcessStats(_Message):
    """Per-process counters for the launcher's progress line, on ``.../stats/<role>/<id>`` (about 1 Hz).

    Attributes
    ----------
    robot_id : int
        The process id within its role (the agent's robot id; 0 for the target); no unit.
    seq : int
        Counts this process's ProcessStats from 1 (uint32, wraps); no unit.
    t_s : float
        Swarm time when the counters were read [s].
    messages_rx : int
        Messages from other processes accepted on receive (decoded, not rejected), before the
        link model drops or delays any [messages].
    messages_tx : int
        Messages published; a state sent on its cell key and the slow key counts once [messages].
    missed_deadlines, link_dropped, link_delayed, rx_rejected : int
        As in :class:`Diagnostics` [ticks, messages, messages, payloads].
    cpu_s : float
        CPU time of the process so far, user + system (``getrusage``) [s].
    rss_bytes : float
        Peak resident set size of the process so far (``ru_maxrss``) [bytes].
    clock_warnings : int
        See the attribute below [warnings].

    Counters are cumulative since the process started (uint32).
    """

    TYPE: ClassVar[int] = 7
    KIND: ClassVar[str] = "stats"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_s", "d", 0),
        ("messages_rx", "I", 0),
        ("messages_tx", "I", 0),
        ("missed_deadlines", "I", 0),
        ("link_dropped", "I", 0),
        ("link_delayed", "I", 0),
        ("rx_rejected", "I", 0),
        ("cpu_s", "d", 0),
        ("rss_bytes", "d", 0),
        ("clock_warnings", "I", 0),
    )

    robot_id: int
    seq: int
    t_s: float
    messages_rx: int = 0
    messages_tx: int = 0
    missed_deadlines: int = 0
    link_dropped: int = 0
    link_delayed: int = 0
    rx_rejected: int = 0
    cpu_s: float = 0.0
    rss_bytes: float = 0.0
    clock_warnings: int = 0
    """Warnings logged about peers' clocks beyond ``swarm.max_clock_offset_s`` (agents, swarm.clock_sync)."""

    def key(self, swarm: str, role: str = "agent") -> str:  # type: ignore[override]
        """The key this message is published on (``role``: agent, target, bridge, ...)."""
        return keys.stats(swarm, role, self.robot_id)


@dataclass(frozen=True, slots=True)
class EpochAnnouncement(_Message):
    """The run's epoch, fixed by the start barrier, on ``cgvf/<swarm>/epoch``.

    ``epoch_s`` is the ``time.time()`` of swarm time 0; ``announced_s`` the ``time.time()`` at
    which the announcer fixed it (every awaited process was ready then). The announcer also
    answers queries on the same key, so a process that subscribes late still learns it.
    """

    TYPE: ClassVar[int] = 8
    KIND: ClassVar[str] = "epoch"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("seq", "I", 0),
        ("epoch_s", "d", 0),
        ("announced_s", "d", 0),
    )

    seq: int
    epoch_s: float
    announced_s: float


@dataclass(frozen=True, slots=True)
class ClockReading(_Message):
    """An agent's answer to a clock query on ``cgvf/<swarm>/clock/<id>`` (``swarm.clock_sync``).

    ``seq`` counts the answers; ``t_query_s`` echoes the querier's swarm time sent with the query;
    ``t_reply_s`` is the answering agent's swarm time when it answered [s].
    """

    TYPE: ClassVar[int] = 9
    KIND: ClassVar[str] = "clock"
    _LAYOUT: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("robot_id", "I", 0),
        ("seq", "I", 0),
        ("t_query_s", "d", 0),
        ("t_reply_s", "d", 0),
    )

    robot_id: int
    seq: int
    t_query_s: float
    t_reply_s: float


Message = (
    RobotState | TargetState | EstimateState | VelocityCommand | VehiclePose | Diagnostics | ProcessStats
    | EpochAnnouncement | ClockReading
)
MESSAGE_TYPES: dict[int, type[Any]] = {
    cls.TYPE: cls
    for cls in (RobotState, TargetState, EstimateState, VelocityCommand, VehiclePose, Diagnostics,
                ProcessStats, EpochAnnouncement, ClockReading)
}


def decode(buf: bytes | bytearray | memoryview, key: object | None = None) -> Message:
    """Decode any message by its type byte (for tools such as the recorder that listen broadly).

    Raises
    ------
    MessageError
        As the message's own ``from_bytes``; reason ``type`` for an unknown type code.
    """
    buf = bytes(buf)
    if len(buf) < _HEADER.size:
        raise MessageError("short", f"{len(buf)} bytes, shorter than the {_HEADER.size}-byte header")
    cls = MESSAGE_TYPES.get(buf[3])
    if cls is None:
        _header(buf, -1, "message")  # reports magic/version problems first, else "type"
        raise AssertionError("unreachable: _header rejects every unknown type code")
    return cls.from_bytes(buf, key)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- receive bookkeeping


class RejectCounter:
    """Counts rejected payloads by reason (thread-safe: Zenoh callbacks run on Zenoh's threads)."""

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def count(self, reason: str) -> None:
        """Add one reject under ``reason`` (one of :data:`REASONS`)."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1

    def __getitem__(self, reason: str) -> int:
        with self._lock:
            return self._counts.get(reason, 0)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        """A snapshot ``{reason: count}`` of the non-zero counts."""
        with self._lock:
            return dict(self._counts)


SEQ_WINDOW = 4096
"""How far ahead of the last accepted number a sequence number may jump and still be taken at
once (lost messages): 80 s of a 50 Hz stream."""
REORDER_WINDOW = 64
"""How far behind the last accepted number a sequence number is a duplicate or a reordered
message (rejected); further behind, it is a sender that restarted."""
RESYNC_RUN = 3
"""Consecutive numbers, outside the windows, that resynchronise a sender (it restarted)."""
FUTURE_TOLERANCE_S = 1.0
"""How far ahead of the receiver's swarm clock a message's send time may be: the clock
tolerance between processes. Beyond it the message is rejected as ``from_future``."""



def future_limit(now: float) -> float:
    """The latest send time a receiver at swarm time ``now`` accepts [s]: ``max(now, 0)`` (before
    the epoch, states stamped t = 0 in advance) plus :data:`FUTURE_TOLERANCE_S`; later is
    ``from_future`` (:func:`decode_or_count`)."""
    return max(now, 0.0) + FUTURE_TOLERANCE_S


_SEQ_MOD = 2**32


class SequenceGuard:
    """Judges each sender's sequence numbers against a window, never a high-water mark.

    A number 1..``window`` ahead of the last accepted one (modulo 2^32: a uint32 wraps) is
    accepted; one at or up to ``reorder_window`` behind it is a duplicate or reordered message
    and rejected (``seq_backwards``). A number outside both is not believed at once, since a
    single forged message with seq 2^32-1 would otherwise lock the real sender out for good:
    it starts a candidate run, and ``resync_run`` consecutive numbers from it resynchronise the
    sender (a restarted process), counted in :attr:`resyncs`. The real sender's next in-window
    message drops a forged candidate. :meth:`reset` forgets a sender at once (its liveliness
    token came back).
    """

    def __init__(
        self, window: int = SEQ_WINDOW, reorder_window: int = REORDER_WINDOW, resync_run: int = RESYNC_RUN
    ) -> None:
        self.window = int(window)
        self.reorder_window = int(reorder_window)
        self.resync_run = int(resync_run)
        self._last: dict[Hashable, int] = {}
        self._candidate: dict[Hashable, tuple[int, int]] = {}
        self._lock = threading.Lock()
        self.rejected = 0
        self.resyncs = 0

    def _judge(self, sender: Hashable, seq: int) -> str | None:
        if self._accept_plain(sender, seq):
            return None
        ahead = (seq - self._last[sender]) % _SEQ_MOD  # not plain: a last number is known
        if ahead == 0 or _SEQ_MOD - ahead <= self.reorder_window:
            return "seq_backwards"
        start, run = self._candidate.get(sender, (seq - 1, 0))
        run = run + 1 if (seq - start) % _SEQ_MOD == 1 else 1
        if run >= self.resync_run:
            self._last[sender] = seq
            self._candidate.pop(sender, None)
            self.resyncs += 1
            return None
        self._candidate[sender] = (seq, run)
        return "seq_jump"

    def _accept_plain(self, sender: Hashable, seq: int) -> bool:
        """:meth:`_judge`'s two plain accepts, the caller holding the lock: a sender's first
        number, or one 1..``window`` ahead of its last (remembered: True); anything else False,
        with nothing changed (then :meth:`check` judges it). ``swarm/_wire.c`` does the same."""
        last = self._last.get(sender)
        if last is None:
            self._last[sender] = seq
            return True
        if 0 < (seq - last) % _SEQ_MOD <= self.window:
            self._last[sender] = seq
            if self._candidate:
                self._candidate.pop(sender, None)
            return True
        return False

    def accept(self, sender: Hashable, seq: int) -> bool:
        """True (and remember ``seq``) if ``seq`` is a new message from ``sender``."""
        return self.check(sender, seq) is None

    def check(self, sender: Hashable, seq: int) -> str | None:
        """None if accepted, else the reason (``seq_backwards`` or ``seq_jump``)."""
        with self._lock:
            reason = self._judge(sender, seq)
            if reason is not None:
                self.rejected += 1
            return reason

    def require(self, sender: Hashable, seq: int) -> None:
        """As :meth:`accept`, raising ``MessageError(reason)`` on rejection."""
        reason = self.check(sender, seq)
        if reason is not None:
            raise MessageError(reason, f"sender {sender!r}: seq {seq} against last {self.last(sender)}")

    def last(self, sender: Hashable) -> int | None:
        """The last accepted seq of ``sender`` or None."""
        with self._lock:
            return self._last.get(sender)

    def reset(self, sender: Hashable | None = None) -> None:
        """Forget one sender (it restarted) or, with None, every sender."""
        with self._lock:
            if sender is None:
                self._last.clear()
                self._candidate.clear()
            else:
                self._last.pop(sender, None)
                self._candidate.pop(sender, None)


def decode_or_count(
    cls: type[_M] | type[Diagnostics],
    buf: bytes | bytearray | memoryview,
    key: object | None,
    rejects: RejectCounter,
    guard: SequenceGuard | None = None,
    now: float | None = None,
) -> Any:
    """Decode ``buf`` as ``cls`` and check its sequence; on any rejection count it and return None.

    The sequence guard is keyed by ``robot_id`` (or ``"target"`` for TargetState). With ``now``
    (the receiver's swarm time [s]) a message sent more than :data:`FUTURE_TOLERANCE_S` later
    than ``max(now, 0)`` is rejected as ``from_future`` before its sequence number is looked at,
    so it cannot move the guard. Before the epoch (``now < 0``) the robots announce their initial
    state and the target its Omega*(0), stamped t = 0 in advance: valid at the epoch, not sent
    from the future, so every receiver (agent, bridge, recorder) judges them against t = 0.
    This is the call a Zenoh callback makes: it never raises on bad input.
    """
    try:
        msg = cls.from_bytes(buf, key)
        if now is not None:
            sent = getattr(msg, "t_send", None)
            if sent is None:
                sent = getattr(msg, "t_s", None)
            if sent is not None and sent > future_limit(now):
                raise MessageError("from_future", f"sent at {sent:.3f} s, now {now:.3f} s")
        if guard is not None:
            guard.require(getattr(msg, "robot_id", "target"), msg.seq)
    except MessageError as error:
        rejects.count(error.reason)
        return None
    return msg


_WIRE = compiled.load("swarm._wire")


def take_name() -> str:
    """Which form :func:`take_robot_states` runs: "c" (``swarm/_wire.c``) or "python"."""
    return "python" if _WIRE is None else "c"


def take_robot_states(
    samples: Sequence[tuple[bytes, str]], start: int, guard: SequenceGuard, own: int, future: float,
    t_receive: float, arrived_after: float | None, heard: list[tuple[int, float, float]],
    items: list[tuple[int, float, tuple[float, float], float]],
) -> int:
    """Take ``samples[start:]`` while each is plain: a well-formed RobotState on a key already
    checked (:func:`robot_state_fields`), not sent after ``future``, whose sequence number the
    guard takes at once (a sender's first, or 1..window ahead). For each, ``(robot_id,
    t_arrived, t_send)`` is appended to ``heard`` and ``(robot_id, t_send, omega_rad,
    speed_bound_rad_s)`` to ``items``, ``t_arrived`` being ``min(max(t_send, arrived_after),
    t_receive)`` (``t_receive`` without ``arrived_after``); the receiver's own (``own``) is
    judged by the guard and skipped. Returns the index of the first sample not plain, for which
    nothing changed (``len(samples)`` when all were taken): the caller judges it through the
    checked path and calls again from the next.

    Compiled (``swarm/_wire.c``) where built; :func:`_take_robot_states_py` is the reference."""
    with guard._lock:
        if _WIRE is not None:
            return int(_WIRE.take(
                samples, start, _KEYS_SEEN, RobotState.KIND, guard._last, guard._candidate, guard.window, own,
                future, t_receive, arrived_after, heard, items, VERSION, RobotState.TYPE, MAX_ROBOT_ID,
            ))  # fmt: skip
        return _take_robot_states_py(samples, start, guard, own, future, t_receive, arrived_after, heard, items)


def _take_robot_states_py(
    samples: Sequence[tuple[bytes, str]], start: int, guard: SequenceGuard, own: int, future: float,
    t_receive: float, arrived_after: float | None, heard: list[tuple[int, float, float]],
    items: list[tuple[int, float, tuple[float, float], float]],
) -> int:
    """:func:`take_robot_states` in Python, the guard's lock held by the caller."""
    for i in range(max(start, 0), len(samples)):
        sample = samples[i]
        if type(sample) is not tuple or len(sample) != 2 or type(sample[0]) not in (bytes, bytearray):
            return i
        state = robot_state_fields(*sample)
        if state is None or state[2] > future:
            return i
        robot_id, seq, t_send, omega, bound = state
        if not guard._accept_plain(robot_id, seq):
            return i
        if robot_id == own:
            continue
        t_arrived = t_receive if arrived_after is None else min(max(t_send, arrived_after), t_receive)
        heard.append((robot_id, t_arrived, t_send))
        items.append((robot_id, t_send, omega, bound))
    return len(samples)


def field_names(cls: type[Any]) -> Sequence[str]:
    """Names of a message's fields in wire order (for recorders and docs)."""
    return tuple(f.name for f in fields(cls))
