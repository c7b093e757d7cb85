"""Every channel a trial recording holds (and the live view serves): THE one table.

A :class:`Channel` is a topic, a schema name, a JSON Schema (``schema_encoding``
"jsonschema") and the message encoding "json" (messages are msgspec-encoded JSON). Where
Foxglove has a well-known schema we use its name and field layout exactly, so Foxglove
(and any viewer of its schemas) shows them without configuration — the layouts are
Foxglove's JSON schemas (https://docs.foxglove.dev/docs/visualization/message-schemas/,
``foxglove.JointStates``, ``foxglove.JointState``, ``foxglove.Log``, ``Timestamp`` = ``{sec,
nsec}``; the same fields as the SDK's ``foxglove.messages`` in foxglove-sdk 0.30.3):

=========================  ===========================  ==========================================
topic                      schema                       what
=========================  ===========================  ==========================================
``/plan``                  ``baxter_pour.PourPlan``     the plan streamed (once, at the stream's
                                                        start): digest, parameters, samples
``/arm/left/command``      ``foxglove.JointStates``     every streamed set point (rad, rad/s)
``/arm/left/joint_states`` ``foxglove.JointStates``     every arm state the stream loop read
``/arm/left/status``       ``baxter_pour.ArmStatus``    the arm's status: the first, then changes
``/scale/weight``          ``baxter_pour.WeightReading`` every scale reading (g, state flags)
``/turntable/state``       ``baxter_pour.TurntableState`` turntable angle (rad), speed (rad/s)
``/events``                ``foxglove.Log``             trial events (start, tare, abort, ...)
``/trial``                 ``baxter_pour.Trial``        the trial's summary, at its end
=========================  ===========================  ==========================================

The functions ``*_message`` turn each observed thing into its message dict (called on the
recorder's writer thread, never on the control path). Log times are ns on the cell's time
line (the messages' ``stamp_ns``; a simulated cell's stamps are sim time placed on the wall
clock).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import msgspec

from drivers.link.messages import JointState, TurntableState, WeightReading
from trajectories.tilt import TILT_PARAM_NAMES

if TYPE_CHECKING:
    from baxter_pour.trial import TrialOutcome
    from trajectories.plan import PourPlan

log = logging.getLogger(__name__)

_ENC = msgspec.json.Encoder()

__all__ = [
    "ARM_STATUS",
    "CHANNELS",
    "COMMAND",
    "EVENTS",
    "JOINT_STATES",
    "LOG_LEVELS",
    "PLAN",
    "SCALE",
    "TRIAL",
    "TURNTABLE",
    "Channel",
    "arm_status_message",
    "event_message",
    "joint_states_json",
    "joint_states_message",
    "plan_message",
    "timestamp",
    "trial_message",
    "turntable_message",
    "weight_message",
]

#: ``foxglove.Log`` levels (Foxglove's LogLevel enum: 0 UNKNOWN, 1 DEBUG, 2 INFO,
#: 3 WARNING, 4 ERROR, 5 FATAL; foxglove-sdk's ``foxglove.messages.LogLevel``).
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


@dataclass(frozen=True)
class Channel:
    """One recorded channel: ``topic``, ``schema_name``, ``schema`` (a JSON Schema dict),
    ``message_encoding`` ("json"; the schema's encoding is "jsonschema", the mcap spec's
    well-known names: https://mcap.dev/spec/registry)."""

    topic: str
    schema_name: str
    schema: Mapping[str, Any] = field(repr=False)
    message_encoding: str = "json"
    schema_encoding: str = "jsonschema"

    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, sort_keys=True).encode()


def _obj(props: dict[str, Any], required: Sequence[str] | None = None,
         title: str = "") -> dict[str, Any]:
    d: dict[str, Any] = {"type": "object", "properties": props,
                         "required": list(props if required is None else required)}
    if title:
        d["title"] = title
    return d


# One type per field, no arrays of arrays, no anyOf: Foxglove Studio 1.48's JSON Schema
# reader (the last open-source Foxglove; Lichtblick shares it) refuses a channel whose schema
# has a type list ("Unsupported type") or an array item that is an array (seen when
# i17-shot opened a recording in it). A value that may be unknown is an optional field,
# left out when unknown; a matrix is a flat row-major array beside its row width.
_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUMS = {"type": "array", "items": _NUM}
_STRS = {"type": "array", "items": _STR}

#: Foxglove's ``Timestamp`` in its JSON schemas: ``{sec, nsec}`` since the epoch.
_TIMESTAMP = _obj({"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
                  title="time")

#: ``foxglove.JointState`` / ``foxglove.JointStates`` (Foxglove's schema docs: name;
#: position, velocity, acceleration, effort optional numbers; ``joints`` of a timestamp).
_JOINT = _obj({"name": _STR, "position": _NUM, "velocity": _NUM, "acceleration": _NUM,
               "effort": _NUM}, required=["name"], title="foxglove.JointState")
JOINT_STATES_SCHEMA = _obj({"timestamp": _TIMESTAMP,
                            "joints": {"type": "array", "items": _JOINT}},
                           title="foxglove.JointStates")

#: ``foxglove.Log`` (Foxglove's schema docs: timestamp, level 1..5, message, name, file,
#: line).
LOG_SCHEMA = _obj({"timestamp": _TIMESTAMP,
                   "level": {"type": "integer", "minimum": 0, "maximum": 5},
                   "message": _STR, "name": _STR, "file": _STR,
                   "line": {"type": "integer", "minimum": 0}}, title="foxglove.Log")

PLAN_SCHEMA = _obj({
    "timestamp": _TIMESTAMP, "trial_id": _STR, "digest": _STR,
    "params": _obj({n: _NUM for n in TILT_PARAM_NAMES}),
    "rate_hz": _NUM, "duration_s": _NUM, "joint_names": _STRS,
    "t_s": _NUMS, "q_rad": _NUMS, "qd_rad_s": _NUMS, "tilt_rad": _NUMS,
    "spout_in_world": _NUMS, "cup_in_world": _NUMS,
    "phases_s": {"type": "object", "additionalProperties": _NUMS},
    "deviations": _STRS, "geometry_digest": _STR,
}, title="baxter_pour.PourPlan")

ARM_STATUS_SCHEMA = _obj({"timestamp": _TIMESTAMP, "status": _STR, "reason": _STR,
                          "command_seq": _INT}, title="baxter_pour.ArmStatus")

WEIGHT_SCHEMA = _obj({
    "timestamp": _TIMESTAMP, "seq": _INT, "stamp_ns": _INT, "grams": _NUM, "state": _STR,
    "stable": _BOOL, "overload": _BOOL, "underload": _BOOL, "invalid": _BOOL,
    "tared": _BOOL, "stale": _BOOL, "source_seq": _INT, "detail": _STR, "tare_seq": _INT,
}, title="baxter_pour.WeightReading")

TURNTABLE_SCHEMA = _obj({"timestamp": _TIMESTAMP, "seq": _INT, "angle_rad": _NUM,
                         "speed_rad_s": _NUM}, title="baxter_pour.TurntableState")

#: ``/trial``'s fields that are left out when unknown (a failed trial's grams, ...).
TRIAL_OPTIONAL = ("measured_g", "tracking_error_rad", "plan_duration_s", "bottle_left_g",
                  "bottle_left_se_g")
_TRIAL_PROPS = {
    "timestamp": _TIMESTAMP, "trial_id": _STR, "status": _STR, "reason": _STR,
    "measured_g": _NUM, "params": _NUMS, "scale_state": _STR,
    "tracking_error_rad": _NUM, "plan_digest": _STR,
    "plan_duration_s": _NUM, "samples_streamed": _INT, "started_ns": _INT,
    "finished_ns": _INT, "timings_s": {"type": "object", "additionalProperties": _NUM},
    "simulated": _BOOL, "deviations": _STRS, "bottle_left_g": _NUM,
    "bottle_left_se_g": _NUM,
}
TRIAL_SCHEMA = _obj(_TRIAL_PROPS, required=[k for k in _TRIAL_PROPS if k not in TRIAL_OPTIONAL],
                    title="baxter_pour.Trial")

PLAN = Channel("/plan", "baxter_pour.PourPlan", PLAN_SCHEMA)
COMMAND = Channel("/arm/left/command", "foxglove.JointStates", JOINT_STATES_SCHEMA)
JOINT_STATES = Channel("/arm/left/joint_states", "foxglove.JointStates", JOINT_STATES_SCHEMA)
ARM_STATUS = Channel("/arm/left/status", "baxter_pour.ArmStatus", ARM_STATUS_SCHEMA)
SCALE = Channel("/scale/weight", "baxter_pour.WeightReading", WEIGHT_SCHEMA)
TURNTABLE = Channel("/turntable/state", "baxter_pour.TurntableState", TURNTABLE_SCHEMA)
EVENTS = Channel("/events", "foxglove.Log", LOG_SCHEMA)
TRIAL = Channel("/trial", "baxter_pour.Trial", TRIAL_SCHEMA)

#: Every channel, by topic, in the order a recording registers them.
CHANNELS: dict[str, Channel] = {c.topic: c for c in (
    PLAN, COMMAND, JOINT_STATES, ARM_STATUS, SCALE, TURNTABLE, EVENTS, TRIAL)}


# -- message dicts (the writer thread's work) ----------------------------------------------
def timestamp(t_ns: int) -> dict[str, int]:
    """Foxglove's ``Timestamp`` of ``t_ns`` (ns since the epoch)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def joint_states_message(t_ns: int, names: Sequence[str], q_rad: Sequence[float],
                         qd_rad_s: Sequence[float],
                         effort_nm: Sequence[float] | None = None) -> dict[str, Any]:
    """``foxglove.JointStates``: positions (rad), velocities (rad/s), efforts (N·m, when
    known) per joint."""
    if effort_nm:
        joints = [{"name": n, "position": q, "velocity": qd, "effort": e}
                  for n, q, qd, e in zip(names, q_rad, qd_rad_s, effort_nm, strict=True)]
    else:
        joints = [{"name": n, "position": q, "velocity": qd}
                  for n, q, qd in zip(names, q_rad, qd_rad_s, strict=True)]
    return {"timestamp": timestamp(t_ns), "joints": joints}


_JS_TEMPLATES: dict[tuple[tuple[str, ...], int], bytes] = {}


def joint_states_json(t_ns: int, names: Sequence[str], q_rad: Sequence[float],
                      qd_rad_s: Sequence[float],
                      effort_nm: Sequence[float] | None = None) -> bytes:
    """:func:`joint_states_message` as JSON bytes, fast (the writer's most frequent
    message): msgspec encodes the numbers in one call (a NaN or an infinity as null, as
    it does in the dict), spliced into a template per joint set (no dicts)."""
    width = 3 if effort_nm else 2
    key = (tuple(names), width)
    template = _JS_TEMPLATES.get(key)
    if template is None:
        joint = ('{"name":%s,"position":%%b,"velocity":%%b,"effort":%%b}' if width == 3
                 else '{"name":%s,"position":%%b,"velocity":%%b}')
        template = ('{"timestamp":{"sec":%d,"nsec":%d},"joints":['
                    + ",".join(joint % json.dumps(n).replace("%", "%%") for n in key[0])
                    + "]}").encode()
        _JS_TEMPLATES[key] = template
    n = len(key[0])
    flat: list[Any] = [None] * (width * n)
    flat[0::width] = q_rad
    flat[1::width] = qd_rad_s
    if width == 3:
        assert effort_nm is not None
        flat[2::3] = effort_nm
    try:
        numbers = _ENC.encode(flat)
    except TypeError:  # numpy scalars: as Python floats
        numbers = _ENC.encode([float(v) for v in flat])
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return template % (sec, nsec, *numbers[1:-1].split(b","))


def arm_status_message(state: JointState, t_ns: int) -> dict[str, Any]:
    return {"timestamp": timestamp(t_ns), "status": state.status, "reason": state.reason,
            "command_seq": state.command_seq}


def weight_message(r: WeightReading) -> dict[str, Any]:
    return {"timestamp": timestamp(r.stamp_ns), "seq": r.seq, "stamp_ns": r.stamp_ns,
            "grams": r.grams, "state": r.state, "stable": r.stable, "overload": r.overload,
            "underload": r.underload, "invalid": r.invalid, "tared": r.tared,
            "stale": r.stale, "source_seq": r.source_seq, "detail": r.detail,
            "tare_seq": r.tare_seq}


def turntable_message(s: TurntableState) -> dict[str, Any]:
    return {"timestamp": timestamp(s.stamp_ns), "seq": s.seq, "angle_rad": s.angle_rad,
            "speed_rad_s": s.speed_rad_s}


def event_message(t_ns: int, name: str, message: str, level: str) -> dict[str, Any]:
    """``foxglove.Log``: ``name`` is the event ("trial_start", "tare", "abort", ...)."""
    return {"timestamp": timestamp(t_ns), "level": LOG_LEVELS.get(level, 2),
            "message": message, "name": name, "file": "", "line": 0}


def plan_message(plan: PourPlan, t_ns: int, trial_id: str) -> dict[str, Any]:
    """The plan as streamed from ``t_ns`` (its first sample's time on the cell's time
    line); ``t_s`` is s from that start. The (N, 7) and (N, 3) arrays are flat, row-major:
    ``q_rad[7 * k + j]`` is joint ``joint_names[j]`` at ``t_s[k]``, ``spout_in_world[3 * k
    + i]`` its coordinate i (x, y, z; m, world frame) (see the schema note above)."""
    t = plan.t - plan.t[0]
    return {
        "timestamp": timestamp(t_ns), "trial_id": trial_id, "digest": plan.digest(),
        "params": dict(zip(TILT_PARAM_NAMES, (float(v) for v in plan.params.to_array()),
                           strict=True)),
        "rate_hz": float(plan.rate_hz), "duration_s": plan.duration_s,
        "joint_names": list(plan.joint_names), "t_s": t.tolist(),
        "q_rad": plan.q.ravel().tolist(), "qd_rad_s": plan.qd.ravel().tolist(),
        "tilt_rad": plan.tilt.tolist(),
        "spout_in_world": plan.spout_in_world.ravel().tolist(),
        "cup_in_world": plan.cup_in_world.ravel().tolist(),
        "phases_s": {k: [float(a), float(b)] for k, (a, b) in plan.phases_s.items()},
        "deviations": list(plan.deviations), "geometry_digest": plan.geometry_digest,
    }


def trial_message(outcome: TrialOutcome, t_ns: int, trial_id: str) -> dict[str, Any]:
    """The trial's summary; the :data:`TRIAL_OPTIONAL` fields that are unknown (None, NaN)
    are left out."""
    msg = {
        "timestamp": timestamp(t_ns), "trial_id": trial_id, "status": outcome.status.value,
        "reason": outcome.reason, "measured_g": _num(outcome.measured_g),
        "params": list(outcome.params), "scale_state": outcome.scale_state,
        "tracking_error_rad": _num(outcome.tracking_error_rad),
        "plan_digest": outcome.plan_digest, "plan_duration_s": _num(outcome.plan_duration_s),
        "samples_streamed": outcome.samples_streamed, "started_ns": outcome.started_ns,
        "finished_ns": outcome.finished_ns,
        "timings_s": {k: float(v) for k, v in outcome.timings_s.items()},
        "simulated": outcome.simulated, "deviations": list(outcome.deviations),
        "bottle_left_g": _num(outcome.bottle_left_g),
        "bottle_left_se_g": _num(outcome.bottle_left_se_g),
    }
    return {k: v for k, v in msg.items() if v is not None or k not in TRIAL_OPTIONAL}
