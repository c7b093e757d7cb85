"""The link's message types and their codec (msgspec).

Streams (commands, states, readings) are msgpack: an envelope ``[major, minor, kind,
body]`` whose body is the message as a msgpack array (field order = declaration order).
The trial service is JSON, ``{"v": [major, minor], "kind": ..., "body": {...}}``, so that
any Zenoh client can drive it.

Versioning, for every message: a reader rejects an envelope whose major version differs
from :data:`MAJOR` with a :class:`~.errors.VersionError`. Minor versions only add optional
fields (trailing array elements in msgpack, extra keys in JSON), so a payload of a newer
minor decodes: the fields this reader does not know are dropped. A payload of this or an
older minor must not carry fields unknown to this reader (a typo in a hand-written JSON
request, a bug in a sender): :class:`~.errors.MessageError`. Every message validates
itself (on decode and on construction) whatever its minor: types, names non-empty and
unique, array lengths consistent, every number finite.

The trial service bounds what a request may carry (O(1) checks, on decode and on
construction): ``trial_id`` is 1–:data:`TRIAL_ID_MAX_CHARS` characters of
``[A-Za-z0-9_-]``; ``options`` has at most :data:`OPTIONS_MAX_KEYS` keys of at most
:data:`OPTION_KEY_MAX_CHARS` characters and string values of at most
:data:`OPTION_VALUE_MAX_CHARS`. A JSON envelope has exactly the keys ``v``, ``kind``,
``body`` and non-negative version numbers.

Units are in the field names: ``_rad``, ``_rad_s``, ``_nm``, ``_g``, ``_ns`` (stamps are
``time.time_ns()`` of the sender unless a field says otherwise).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from enum import StrEnum
from typing import Any, ClassVar, TypeVar

import msgspec

from drivers.link.errors import MessageError, VersionError

__all__ = [
    "CELL_STATES",
    "CONTROLLER_ID_MAX_CHARS",
    "DEVIATIONS_MAX",
    "DEVIATION_MAX_CHARS",
    "HARDWARE_STATES",
    "MAJOR",
    "MINOR",
    "OPERATOR_STATES",
    "OPERATOR_TEXT_MAX_CHARS",
    "OPTIONS_MAX_KEYS",
    "OPTION_KEY_MAX_CHARS",
    "OPTION_VALUE_MAX_CHARS",
    "TRIAL_ID_MAX_CHARS",
    "TRIAL_STATUSES",
    "ArmStatus",
    "CellInfo",
    "HomeReply",
    "JointCommand",
    "JointState",
    "OperatorConfirm",
    "OperatorStatus",
    "ScaleState",
    "TareReply",
    "TareRequest",
    "TrialRequest",
    "TrialResult",
    "TurntableState",
    "WeightReading",
    "decode",
    "decode_json",
    "encode",
    "encode_json",
]

logger = logging.getLogger(__name__)

MAJOR = 1
MINOR = 7
"""1.2: ``TrialRequest.deadline_ns``, the ``expired`` trial status,
``WeightReading.tare_seq``. 1.3: ``JointCommand.controller_id``. 1.4: the scale states
``not_operational`` and ``device_fault`` (CANopen NMT and EMCY). 1.5:
``TrialResult.deviations``, ``bottle_left_g`` and ``bottle_left_se_g``. 1.6:
``TrialResult.recording`` (the trial's MCAP file on the cell's host). 1.7:
``CellInfo.state`` (idle, busy, preparing, closing: what a dispatcher picks cells by) and
``TrialResult.started_wall_ns`` (the cell's wall clock when the trial started: a
dispatcher's request-to-start overhead)."""

#: Longest ``TrialResult.recording`` path, characters (Linux's PATH_MAX is 4096 bytes).
RECORDING_PATH_MAX_CHARS = 4096
#: Field limits of a :class:`TrialRequest` (the service's payload limit is the cell's).
TRIAL_ID_MAX_CHARS = 64
OPTIONS_MAX_KEYS = 16
OPTION_KEY_MAX_CHARS = 64
OPTION_VALUE_MAX_CHARS = 256
_TRIAL_ID = re.compile(r"[A-Za-z0-9_-]+")
#: Longest ``JointCommand.controller_id`` (a Zenoh session id is 32 hex digits at most).
CONTROLLER_ID_MAX_CHARS = 64
#: Field limits of a :class:`TrialResult`'s ``deviations`` (the plan's departures from the
#: learner's parameters: a handful of sentences).
DEVIATIONS_MAX = 16
DEVIATION_MAX_CHARS = 500
#: A :class:`TrialResult`'s status: ``expired`` = never started, its deadline had passed.
TRIAL_STATUSES = ("ok", "failed", "aborted", "expired")
#: What a cell is doing when it answers ``pour/<cell>/info`` (:attr:`CellInfo.state`):
#: ``idle`` (a trial request starts at once), ``busy`` (a trial or a move home runs or
#: waits), ``preparing`` (between pours: moving home, waiting for the operator),
#: ``closing`` (shutting down: it takes no more trials).
CELL_STATES = ("idle", "busy", "preparing", "closing")


def _clip(text: str, limit: int = 40) -> str:
    """``text`` for an error message: its repr, cut to about ``limit`` characters."""
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}… ({len(text)} chars)"


def _finite(field: str, values: Sequence[float]) -> None:
    # Fast path: a NaN or an infinity anywhere makes the sum non-finite (a sum that merely
    # overflows falls through to the exact per-element check, which then passes).
    if math.isfinite(sum(values)):
        return
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise MessageError(f"{field}[{i}] = {v!r} is not finite")


def _names(names: Sequence[str]) -> None:
    if not names:
        raise MessageError("names is empty")
    if len(set(names)) != len(names):
        raise MessageError(f"names {list(names)!r} are not unique")
    for n in names:
        if not n:
            raise MessageError(f"names {list(names)!r} contain an empty name")


def _same_length(names: Sequence[str], **arrays: Sequence[float]) -> None:
    for field, values in arrays.items():
        if len(values) != len(names):
            raise MessageError(
                f"{field} has {len(values)} values for {len(names)} names {list(names)!r}"
            )


def _nonneg(field: str, value: int) -> None:
    if value < 0:
        raise MessageError(f"{field} = {value!r} is negative")


class _Message(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Base of the stream messages: a kind tag for the envelope."""

    KIND: ClassVar[str] = ""


class JointCommand(_Message, frozen=True):
    """A joint-space set point for one arm (controller → arm).

    ``positions_rad``: target joint angles, radians, one per name. ``velocities_rad_s``:
    feed-forward joint velocities, rad/s, either one per name or empty (none).
    ``seq`` increases by one per command of a stream; ``stamp_ns`` is the sender's clock.
    Since 1.3: ``controller_id``, the sending controller's identity (the id in its
    liveliness token ``pour/<cell>/alive/<controller>/<id>``, see
    :mod:`drivers.arm.watchdog`): 0-64 characters of ``[A-Za-z0-9_-]``, empty: none.
    """

    KIND = "joint_command"
    seq: int
    stamp_ns: int
    names: list[str]
    positions_rad: list[float]
    velocities_rad_s: list[float] = []
    controller_id: str = ""

    def __post_init__(self) -> None:
        _nonneg("seq", self.seq)
        cid = self.controller_id
        if cid and (len(cid) > CONTROLLER_ID_MAX_CHARS or _TRIAL_ID.fullmatch(cid) is None):
            raise MessageError(f"controller_id {_clip(cid)} is not 0-"
                               f"{CONTROLLER_ID_MAX_CHARS} characters of [A-Za-z0-9_-]")
        _names(self.names)
        _same_length(self.names, positions_rad=self.positions_rad)
        if self.velocities_rad_s:
            _same_length(self.names, velocities_rad_s=self.velocities_rad_s)
        _finite("positions_rad", self.positions_rad)
        _finite("velocities_rad_s", self.velocities_rad_s)


class ArmStatus(StrEnum):
    """What an arm endpoint is doing, reported with every state."""

    DISABLED = "disabled"
    """Motors off (not enabled yet, or disabled)."""
    IDLE = "idle"
    """Enabled and holding, waiting for a first command."""
    TRACKING = "tracking"
    """Following the command stream."""
    HOLDING = "holding"
    """Stopped tracking and holding position: see ``JointState.reason``."""
    # The robot's own states (Baxter's ``robot/state``, baxter_core_msgs/AssemblyState): a
    # hardware state wins over the watchdog's (a disabled arm is not "tracking").
    ESTOP = "estop"
    """The robot's e-stop is engaged (AssemblyState.estop_button or a stopped robot with an
    e-stop source): motors off until released and reset."""
    STOPPED = "stopped"
    """The robot stopped itself (AssemblyState.stopped, no e-stop): reset, then enable."""
    ERROR = "error"
    """The robot reports an error (AssemblyState.error)."""
    NOT_READY = "not_ready"
    """Enabled but not ready (AssemblyState.ready false on RSDK 1.2: e.g. homing), or the
    robot's state is unknown (its robot/state went stale: the reason says so)."""


#: The states an arm reports from its hardware; none of them can follow a command stream.
HARDWARE_STATES: frozenset[str] = frozenset(
    s.value for s in (ArmStatus.DISABLED, ArmStatus.ESTOP, ArmStatus.STOPPED,
                      ArmStatus.ERROR, ArmStatus.NOT_READY))


class JointState(_Message, frozen=True):
    """Measured joint state of one arm (arm → anyone).

    ``positions_rad`` (rad), ``velocities_rad_s`` (rad/s), ``efforts_nm`` (N·m, may be
    empty), one per name. ``status`` is an :class:`ArmStatus` value; ``reason`` explains a
    HOLDING status (watchdog timeout, controller gone, rejected command). ``command_seq``
    is the seq of the last accepted command (-1: none).
    """

    KIND = "joint_state"
    seq: int
    stamp_ns: int
    names: list[str]
    positions_rad: list[float]
    velocities_rad_s: list[float]
    efforts_nm: list[float] = []
    status: str = ArmStatus.DISABLED.value
    reason: str = ""
    command_seq: int = -1

    def __post_init__(self) -> None:
        _nonneg("seq", self.seq)
        _names(self.names)
        _same_length(self.names, positions_rad=self.positions_rad,
                     velocities_rad_s=self.velocities_rad_s)
        if self.efforts_nm:
            _same_length(self.names, efforts_nm=self.efforts_nm)
        _finite("positions_rad", self.positions_rad)
        _finite("velocities_rad_s", self.velocities_rad_s)
        _finite("efforts_nm", self.efforts_nm)
        if self.status not in ArmStatus.__members__.values():
            raise MessageError(
                f"status {self.status!r} is not one of {[s.value for s in ArmStatus]}"
            )


class ScaleState(StrEnum):
    """The scale driver's state, one per reading: faults are states, never a silent number."""

    OK = "ok"
    """A valid reading, stable."""
    UNSTABLE = "unstable"
    """A valid reading while the load moves (no-motion bit clear)."""
    STALE = "stale"
    """No weight frame for 3 periods: ``grams`` is the last value seen."""
    OVERLOAD = "overload"
    UNDERLOAD = "underload"
    INVALID = "invalid"
    """The transmitter flags the value invalid (e.g. broken wire)."""
    BUS_ERROR = "bus_error"
    """python-can raised a CanError; ``detail`` has its message."""
    COUNTER_GAP = "counter_gap"
    """One or more frames were lost (the frame counter skipped; only when the device maps
    one, an optional feature); ``detail`` says how many."""
    NOT_OPERATIONAL = "not_operational"
    """Since 1.4: the transmitter is not NMT operational (it booted — power cycle, replug —
    or reports pre-operational/stopped); the driver restarts it and readings resume by
    themselves. ``grams`` is the last value seen, no measurement; ``detail`` says why."""
    DEVICE_FAULT = "device_fault"
    """Since 1.4: the transmitter signalled an EMCY fault (until its error-reset EMCY);
    ``detail`` has the EMCY code and text."""


#: ScaleState's values, for a membership test per reading.
_SCALE_STATE_VALUES: frozenset[str] = frozenset(s.value for s in ScaleState)


class WeightReading(_Message, frozen=True):
    """One scale reading (scale → anyone). ``grams``: net weight when ``tared``, else gross.

    ``source_seq``: the CAN frame's frame counter (0..255; -1 when there is no frame, e.g.
    stale or bus error, or the device maps no frame counter: a real transmitter has
    none). ``state`` is a :class:`ScaleState` value. Since 1.2:
    ``tare_seq``, the tare's identity: how many tare changes (tares, zeros, clears — from
    anyone, the device's own buttons included — and reboots) the driver has seen since it
    connected; a reading whose ``tare_seq`` differs from an earlier one's is net of
    another tare.
    """

    KIND = "weight_reading"
    seq: int
    stamp_ns: int
    grams: float
    state: str
    stable: bool = False
    overload: bool = False
    underload: bool = False
    invalid: bool = False
    tared: bool = False
    stale: bool = False
    source_seq: int = -1
    detail: str = ""
    tare_seq: int = 0

    def __post_init__(self) -> None:
        _nonneg("seq", self.seq)
        _nonneg("tare_seq", self.tare_seq)
        _finite("grams", [self.grams])
        if self.state not in _SCALE_STATE_VALUES:
            raise MessageError(
                f"state {self.state!r} is not one of {[s.value for s in ScaleState]}"
            )
        if not -1 <= self.source_seq <= 255:
            raise MessageError(f"source_seq = {self.source_seq!r} is not -1..255")

    @property
    def usable(self) -> bool:
        """True when ``grams`` is a trustworthy measurement (ok or merely unstable)."""
        return self.state in (ScaleState.OK, ScaleState.UNSTABLE)


class TurntableState(_Message, frozen=True):
    """Turntable angle (rad, about the vertical axis, wrapped to [-π, π]) and speed (rad/s)."""

    KIND = "turntable_state"
    seq: int
    stamp_ns: int
    angle_rad: float
    speed_rad_s: float

    def __post_init__(self) -> None:
        _nonneg("seq", self.seq)
        _finite("angle_rad/speed_rad_s", [self.angle_rad, self.speed_rad_s])


class TareRequest(_Message, frozen=True):
    """A request to the scale's tare queryable: ``action`` is "tare", "zero" or "clear"."""

    KIND = "tare_request"
    action: str
    timeout_s: float = 2.0

    def __post_init__(self) -> None:
        if self.action not in ("tare", "zero", "clear"):
            raise MessageError(f"tare action {self.action!r} is not tare, zero or clear")
        _finite("timeout_s", [self.timeout_s])


class TareReply(_Message, frozen=True):
    """The scale's answer to a :class:`TareRequest`: confirmed or not, and why."""

    KIND = "tare_reply"
    action: str
    ok: bool
    detail: str = ""


class TrialRequest(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    # forbid_unknown_fields: see the module doc (newer minors decode through a lenient twin)
    """A pour to execute (JSON). ``trial_id``: 1-64 characters of ``[A-Za-z0-9_-]``;
    ``tilt``: the 5 tilt parameters in the learner's order (forward tilt time s, forward
    tilt rate rad/s, steady time s, reverse tilt time s, reverse tilt rate rad/s);
    ``target_g``: requested mass, grams (≥ 0; 0: no target); ``options``: a few short
    scalar options of the executor (the cell's store records none of them). Since 1.2:
    ``deadline_ns``, the wall-clock time (``time.time_ns()``) after which the client no
    longer waits: a trial not started by then is never started (status ``expired``);
    None (an older client): no deadline."""

    KIND: ClassVar[str] = "trial_request"
    trial_id: str
    tilt: list[float]
    target_g: float
    options: dict[str, str | float | int | bool] = {}
    deadline_ns: int | None = None

    def __post_init__(self) -> None:
        tid = self.trial_id
        if len(tid) > TRIAL_ID_MAX_CHARS or _TRIAL_ID.fullmatch(tid) is None:
            raise MessageError(f"trial_id {_clip(tid)} is not 1-{TRIAL_ID_MAX_CHARS} "
                               "characters of [A-Za-z0-9_-]")
        if len(self.tilt) != 5:
            raise MessageError(f"tilt has {len(self.tilt)} parameters, expected 5")
        _finite("tilt", self.tilt)
        _finite("target_g", [self.target_g])
        if self.target_g < 0:
            raise MessageError(f"target_g = {self.target_g!r} is negative (0: no target)")
        if len(self.options) > OPTIONS_MAX_KEYS:
            raise MessageError(f"options has {len(self.options)} keys, at most "
                               f"{OPTIONS_MAX_KEYS}")
        for key, value in self.options.items():
            if not key or len(key) > OPTION_KEY_MAX_CHARS:
                raise MessageError(f"options key {_clip(key)} is not 1-"
                                   f"{OPTION_KEY_MAX_CHARS} characters")
            if isinstance(value, str) and len(value) > OPTION_VALUE_MAX_CHARS:
                raise MessageError(f"options[{key!r}] = {_clip(value)} is longer than "
                                   f"{OPTION_VALUE_MAX_CHARS} characters")
            if isinstance(value, float):
                _finite(f"options[{key!r}]", [value])
        if self.deadline_ns is not None:
            _nonneg("deadline_ns", self.deadline_ns)


class TrialResult(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The outcome of a trial (JSON). ``status``: "ok", "failed", "aborted" or (since
    1.2) "expired" (never started: the request's deadline had passed);
    ``measured_g``: poured mass, grams (NaN not allowed: None when unknown). Since 1.1:
    ``scale_state`` (the settled reading's :class:`ScaleState`), ``tracking_error_rad``
    (max |measured − planned| while streaming; None if nothing streamed),
    ``plan_digest`` (sha256 of the planned trajectory), ``plan_duration_s``, ``simulated``
    (the cell was simulated). Since 1.5: ``deviations`` (where the executed plan departed
    from the learner's parameters, at most :data:`DEVIATIONS_MAX` sentences of at most
    :data:`DEVIATION_MAX_CHARS` characters), ``bottle_left_g`` (the liquid left in the
    bottle after the pour, grams, weighed by the arm; None when the cell cannot weigh)
    and its standard error ``bottle_left_se_g`` (g, >= 0). Since 1.6: ``recording``, the
    path of the trial's MCAP recording as the cell wrote it, on the cell's host (None: the
    cell recorded nothing, e.g. recording off or its recorder could not open). Since 1.7:
    ``started_wall_ns``, the cell's wall clock (``time.time_ns`` on its host) when the
    trial started running (0: not started, or an older cell)."""

    KIND: ClassVar[str] = "trial_result"
    trial_id: str
    status: str
    measured_g: float | None = None
    started_ns: int = 0
    finished_ns: int = 0
    timings_s: dict[str, float] = {}
    detail: str = ""
    scale_state: str = ""
    tracking_error_rad: float | None = None
    plan_digest: str = ""
    plan_duration_s: float | None = None
    simulated: bool = False
    deviations: list[str] = []
    bottle_left_g: float | None = None
    bottle_left_se_g: float | None = None
    recording: str | None = None
    started_wall_ns: int = 0

    def __post_init__(self) -> None:
        if self.status not in TRIAL_STATUSES:
            raise MessageError(f"trial status {_clip(self.status)} is not one of "
                               f"{', '.join(TRIAL_STATUSES)}")
        for name in ("measured_g", "tracking_error_rad", "plan_duration_s", "bottle_left_g",
                     "bottle_left_se_g"):
            value = getattr(self, name)
            if value is not None:
                _finite(name, [value])
        if self.bottle_left_se_g is not None and self.bottle_left_se_g < 0:
            raise MessageError(f"bottle_left_se_g = {self.bottle_left_se_g!r} is negative")
        if len(self.deviations) > DEVIATIONS_MAX:
            raise MessageError(f"deviations has {len(self.deviations)} entries, more than "
                               f"{DEVIATIONS_MAX}")
        for i, text in enumerate(self.deviations):
            _text(f"deviations[{i}]", text, DEVIATION_MAX_CHARS)
        if self.recording is not None:
            _text("recording", self.recording, RECORDING_PATH_MAX_CHARS)


class CellInfo(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Who serves a cell (JSON, the reply of ``pour/<cell>/info``): its ``name``, whether
    it is ``simulated`` (False: a real robot), ``geometry_digest``
    (:meth:`~trajectories.cell.CellGeometry.digest`), ``config_digest`` (sha256 of
    everything else that decides how it pours), the serving ``software`` and its
    ``version``, the ``host`` and ``pid`` of the process serving it; ``geometry``: the
    cell geometry's fields, ``details``: cell-specific extras (e.g. a sim's seed; since
    1.6 ``recordings``: the directory, on the cell's host, where it writes each trial's
    MCAP recording as ``<trial_id>.mcap``, absent when it records nothing); since 1.7
    ``state``: what it is doing now (:data:`CELL_STATES`)."""

    KIND: ClassVar[str] = "cell_info"
    name: str
    simulated: bool
    geometry_digest: str
    config_digest: str
    version: str
    host: str
    pid: int
    software: str = "baxter-pour"
    geometry: dict[str, Any] = {}
    details: dict[str, Any] = {}
    state: str = "idle"

    def __post_init__(self) -> None:
        for field in ("name", "geometry_digest", "config_digest", "version", "host"):
            if not getattr(self, field):
                raise MessageError(f"cell info: {field} is empty")
        _nonneg("pid", self.pid)
        if self.state not in CELL_STATES:
            raise MessageError(f"cell info: state {self.state!r} is not one of "
                               f"{', '.join(CELL_STATES)}")

    def summary(self) -> str:
        """One line: who answered (``cell sim1: simulated, geometry 1a2b3c4d…, ...``)."""
        kind = "simulated" if self.simulated else "REAL robot"
        return (f"cell {self.name}: {kind}, geometry {self.geometry_digest[:8]}…, "
                f"config {self.config_digest[:8]}…, {self.software} {self.version}, "
                f"pid {self.pid} on {self.host}")


class _Envelope(msgspec.Struct, array_like=True, frozen=True):
    major: int
    minor: int
    kind: str
    body: msgspec.Raw


class _JsonEnvelope(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    v: tuple[int, int]
    kind: str
    body: msgspec.Raw


T = TypeVar("T", bound=msgspec.Struct)

_mp_encoder = msgspec.msgpack.Encoder()
_mp_envelope = msgspec.msgpack.Decoder(_Envelope)
_mp_decoders: dict[type[Any], msgspec.msgpack.Decoder[Any]] = {}
_json_encoder = msgspec.json.Encoder()
_json_envelope = msgspec.json.Decoder(_JsonEnvelope)
_json_decoders: dict[type[Any], msgspec.json.Decoder[Any]] = {}


def encode(msg: _Message) -> bytes:
    """A stream message → msgpack bytes in the versioned envelope."""
    return _mp_encoder.encode(
        _Envelope(MAJOR, MINOR, msg.KIND, msgspec.Raw(_mp_encoder.encode(msg)))
    )


def _check_envelope(major: int, minor: int, kind: str, expected: str) -> None:
    if minor < 0:
        raise MessageError(f"payload version {major}.{minor}: the minor version is negative")
    if major != MAJOR:
        raise VersionError(
            f"payload version {major}.{minor} is not readable by this reader (speaks "
            f"{MAJOR}.x, up to {MAJOR}.{MINOR}); run the same major version on both ends"
        )
    if kind != expected:
        raise MessageError(f"payload is a {_clip(kind)}, expected a {expected!r}")


_lenient_types: dict[type[Any], type[Any]] = {}


def _lenient(cls: type[T]) -> type[T]:
    """``cls`` accepting unknown fields (a newer minor's), for decoding only."""
    twin = _lenient_types.get(cls)
    if twin is None:
        twin = _lenient_types[cls] = type(cls.__name__, (cls,), {},
                                          forbid_unknown_fields=False)
    return twin


def _from_twin(cls: type[T], msg: Any) -> T:
    """The lenient twin's instance as a plain ``cls`` (validated again: cheap)."""
    if type(msg) is cls:
        return msg
    return cls(**{f: getattr(msg, f) for f in cls.__struct_fields__})


def _decoder(cache: dict[type[Any], Any], factory: Any, cls: type[Any], minor: int) -> Any:
    target = _lenient(cls) if minor > MINOR else cls
    dec = cache.get(target)
    if dec is None:
        dec = cache[target] = factory(target)
    return dec


def _decode_body(dec: Any, cls: type[T], body: msgspec.Raw, kind: str, major: int,
                 minor: int) -> T:
    try:
        msg = dec.decode(body)
    except RecursionError:
        raise MessageError(f"invalid {kind}: nested too deeply") from None
    except msgspec.MsgspecError as exc:
        hint = ("" if minor > MINOR else
                f" (a {major}.{minor} payload; this reader speaks up to {MAJOR}.{MINOR}, "
                "so every field must be known)")
        raise MessageError(f"invalid {kind}: {exc}{hint}") from None
    return _from_twin(cls, msg)


def decode(data: bytes | bytearray | memoryview, cls: type[T]) -> T:
    """msgpack bytes → a validated ``cls``; :class:`MessageError`/:class:`VersionError`."""
    try:
        env = _mp_envelope.decode(data)
    except RecursionError:
        raise MessageError(f"not a link envelope ({len(data)} bytes): nested too deeply") from None
    except msgspec.MsgspecError as exc:
        raise MessageError(f"not a link envelope ({len(data)} bytes): {exc}") from None
    _check_envelope(env.major, env.minor, env.kind, cls.KIND)  # type: ignore[attr-defined]
    dec = _decoder(_mp_decoders, msgspec.msgpack.Decoder, cls, env.minor)
    return _decode_body(dec, cls, env.body, env.kind, env.major, env.minor)


def encode_json(msg: TrialRequest | TrialResult | CellInfo | OperatorStatus | OperatorConfirm
                | HomeReply) -> bytes:
    """A service message → JSON bytes in the versioned envelope."""
    return _json_encoder.encode(
        _JsonEnvelope((MAJOR, MINOR), msg.KIND, msgspec.Raw(_json_encoder.encode(msg)))
    )


def decode_json(data: bytes | bytearray | memoryview | str, cls: type[T]) -> T:
    """JSON bytes → a validated ``cls``; :class:`MessageError`/:class:`VersionError`."""
    try:
        env = _json_envelope.decode(data)
    except RecursionError:
        raise MessageError("not a JSON link envelope: nested too deeply") from None
    except msgspec.MsgspecError as exc:
        raise MessageError(f"not a JSON link envelope: {exc}") from None
    major, minor = env.v
    _check_envelope(major, minor, env.kind, cls.KIND)  # type: ignore[attr-defined]
    dec = _decoder(_json_decoders, msgspec.json.Decoder, cls, minor)
    return _decode_body(dec, cls, env.body, env.kind, major, minor)


# ---------------------------------------------------------------- the cell between pours

#: What a cell is doing between pours (:class:`OperatorStatus.state`): ``ready`` for a
#: trial, ``preparing`` the next pour (moving home), ``waiting`` for the operator.
OPERATOR_STATES = ("ready", "preparing", "waiting")
#: At most this many characters in an operator message's text fields.
OPERATOR_TEXT_MAX_CHARS = 500


def _text(field: str, value: str, limit: int = OPERATOR_TEXT_MAX_CHARS) -> None:
    if len(value) > limit:
        raise MessageError(f"{field} {_clip(value)} is longer than {limit} characters")


class OperatorStatus(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What a cell waits for between pours (JSON, the reply of
    ``pour/<cell>/operator/status`` and ``.../confirm``): ``state`` one of
    :data:`OPERATOR_STATES`; while ``waiting``, the pending step's ``step_id``, what to do
    (``instructions``), why (``reason``: which pour it follows, an abort) and since when
    (``since_ns``, wall clock); ``confirmed_by``: who confirmed the step this reply
    answers (a confirmation's reply)."""

    KIND: ClassVar[str] = "operator_status"
    cell: str
    state: str
    step_id: str = ""
    instructions: str = ""
    reason: str = ""
    since_ns: int = 0
    confirmed_by: str = ""

    def __post_init__(self) -> None:
        if not self.cell:
            raise MessageError("operator status: cell is empty")
        if self.state not in OPERATOR_STATES:
            raise MessageError(f"operator status: state {_clip(self.state)} is not one of "
                               f"{', '.join(OPERATOR_STATES)}")
        for field in ("step_id", "instructions", "reason", "confirmed_by"):
            _text(f"operator status: {field}", getattr(self, field))
        _nonneg("since_ns", self.since_ns)


class OperatorConfirm(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The operator's confirmation (JSON, to ``pour/<cell>/operator/confirm``): the
    ``step_id`` confirmed (empty: whatever step is pending now) and who confirms
    (``operator``, e.g. ``user@host``, for the cell's log)."""

    KIND: ClassVar[str] = "operator_confirm"
    step_id: str = ""
    operator: str = ""

    def __post_init__(self) -> None:
        if self.step_id and (len(self.step_id) > TRIAL_ID_MAX_CHARS
                             or _TRIAL_ID.fullmatch(self.step_id) is None):
            raise MessageError(f"step_id {_clip(self.step_id)} is not 1-{TRIAL_ID_MAX_CHARS} "
                               "characters of [A-Za-z0-9_-]")
        _text("operator", self.operator, TRIAL_ID_MAX_CHARS)


class HomeReply(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The reply of ``pour/<cell>/home`` (JSON): whether the arm reached home, and what
    was done (``detail``)."""

    KIND: ClassVar[str] = "home_reply"
    cell: str
    ok: bool
    detail: str = ""

    def __post_init__(self) -> None:
        if not self.cell:
            raise MessageError("home reply: cell is empty")
        _text("home reply: detail", self.detail)
