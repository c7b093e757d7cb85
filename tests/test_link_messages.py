"""Keys and the codec: round trips, validation, version and malformed-payload rejection."""

from __future__ import annotations

import contextlib
import math

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.link import KeyNameError, MessageError, VersionError, keys
from drivers.link.messages import (
    MAJOR,
    MINOR,
    JointCommand,
    JointState,
    ScaleState,
    TrialRequest,
    TrialResult,
    TurntableState,
    WeightReading,
    decode,
    decode_json,
    encode,
    encode_json,
)

JOINTS = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


def test_keys_spell_the_design_key_space() -> None:
    assert keys.arm_command("lab1", "left") == "pour/lab1/arm/left/command"
    assert keys.arm_state("lab1", "right") == "pour/lab1/arm/right/state"
    assert keys.scale_weight("lab1") == "pour/lab1/scale/weight"
    assert keys.scale_tare("lab1") == "pour/lab1/scale/tare"
    assert keys.turntable_state("lab1") == "pour/lab1/turntable/state"
    assert keys.trial("lab1") == "pour/lab1/trial"
    assert keys.alive("lab1", "scale-0") == "pour/lab1/alive/scale-0"
    assert keys.node_of_alive("pour/lab1/alive/scale-0") == "scale-0"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a*", "x$", "-lead", "a b", "é", "a" * 65])
def test_bad_names_are_rejected_with_the_name(bad: str) -> None:
    with pytest.raises(KeyNameError, match="cell"):
        keys.arm_command(bad, "left")
    with pytest.raises(KeyNameError, match="node"):
        keys.alive("lab", bad)


def test_bad_limb_is_rejected() -> None:
    with pytest.raises(KeyNameError, match="'middle'"):
        keys.arm_state("lab", "middle")


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    seq=st.integers(0, 2**63 - 1),
    stamp=st.integers(-(2**63), 2**63 - 1),
    n=st.integers(1, 7),
    data=st.data(),
)
def test_joint_command_round_trip(seq: int, stamp: int, n: int, data: st.DataObject) -> None:
    positions = data.draw(st.lists(finite, min_size=n, max_size=n))
    velocities = data.draw(st.one_of(st.just([]), st.lists(finite, min_size=n, max_size=n)))
    cmd = JointCommand(seq, stamp, JOINTS[:n], positions, velocities)
    assert decode(encode(cmd), JointCommand) == cmd


@given(grams=finite, state=st.sampled_from(list(ScaleState)), src=st.integers(-1, 255),
       flags=st.lists(st.booleans(), min_size=6, max_size=6))
def test_weight_reading_round_trip(grams: float, state: ScaleState, src: int,
                                   flags: list[bool]) -> None:
    r = WeightReading(3, 4, grams, state.value, *flags, source_seq=src)
    assert decode(encode(r), WeightReading) == r


def test_state_and_turntable_round_trip() -> None:
    s = JointState(1, 2, JOINTS, [0.1] * 7, [0.0] * 7, [1.0] * 7, "tracking", "", 9)
    assert decode(encode(s), JointState) == s
    t = TurntableState(1, 2, math.pi / 2, 0.5)
    assert decode(encode(t), TurntableState) == t


def test_trial_service_is_json() -> None:
    req = TrialRequest("t-1", [1.0, 0.5, 2.0, 1.0, 0.5], 150.0, {"dry_run": True})
    wire = encode_json(req)
    assert msgspec.json.decode(wire)["body"]["target_g"] == 150.0
    assert decode_json(wire, TrialRequest) == req
    res = TrialResult("t-1", "ok", 148.2, timings_s={"pour": 6.5})
    assert decode_json(encode_json(res), TrialResult) == res
    # a plain JSON client can write a request by hand
    hand = (
        b'{"v":[1,0],"kind":"trial_request",'
        b'"body":{"trial_id":"x","tilt":[1,2,3,4,5],"target_g":9}}'
    )
    assert decode_json(hand, TrialRequest).tilt == [1, 2, 3, 4, 5]


def _raw(major: int, kind: str, body: list[object], minor: int = 0) -> bytes:
    return msgspec.msgpack.encode([major, minor, kind,
                                   msgspec.Raw(msgspec.msgpack.encode(body))])


def _json(v: tuple[int, int], kind: str, body: dict[str, object]) -> bytes:
    return msgspec.json.encode({"v": list(v), "kind": kind, "body": body})


def test_unknown_major_version_is_a_version_error() -> None:
    with pytest.raises(VersionError, match=r"version 2\.0"):
        decode(_raw(MAJOR + 1, "joint_command", [0, 0, ["a"], [0.0]]), JointCommand)
    with pytest.raises(VersionError):
        decode_json(b'{"v":[9,0],"kind":"trial_request","body":{}}', TrialRequest)


def test_newer_minor_with_trailing_fields_decodes() -> None:
    cmd = decode(_raw(MAJOR, "joint_command", [1, 2, ["a"], [0.5], [], "", "future"],
                      minor=MINOR + 1), JointCommand)
    assert cmd == JointCommand(1, 2, ["a"], [0.5])
    assert type(cmd) is JointCommand


_NEWER = (MAJOR, MINOR + 1)
_RESULT = {"trial_id": "t", "status": "ok", "measured_g": 12.5, "simulated": True}
_REQUEST = {"trial_id": "t", "tilt": [1, 0.5, 1, 1, 0.5], "target_g": 100.0}


@pytest.mark.parametrize(("cls", "kind", "body", "expected"), [
    (TrialResult, "trial_result", _RESULT, TrialResult("t", "ok", 12.5, simulated=True)),
    (TrialRequest, "trial_request", _REQUEST,
     TrialRequest("t", [1.0, 0.5, 1.0, 1.0, 0.5], 100.0)),
])
def test_a_newer_minor_service_message_with_an_extra_field_decodes(
        cls: type[TrialResult | TrialRequest], kind: str, body: dict[str, object],
        expected: object) -> None:
    wire = _json(_NEWER, kind, {**body, "spill_g": 3.0, "future": {"x": [1]}})
    got = decode_json(wire, cls)
    assert got == expected
    assert type(got) is cls
    # ... but an unknown field in a payload of a minor this reader knows is a mistake
    with pytest.raises(MessageError, match=r"unknown field `spill_g`.*speaks up to"):
        decode_json(_json((MAJOR, MINOR), kind, {**body, "spill_g": 3.0}), cls)


@pytest.mark.parametrize(("cls", "kind", "fields"), [
    (JointCommand, "joint_command", [1, 2, ["a"], [0.5], [], ""]),
    (JointState, "joint_state", [1, 2, ["a"], [0.5], [0.0], [], "idle", "", -1]),
    (WeightReading, "weight_reading", [1, 2, 10.0, "ok", True, False, False, False, True,
                                       False, 3, "", 0]),
    (TurntableState, "turntable_state", [1, 2, 0.5, 0.1]),
])
def test_every_stream_message_of_a_newer_minor_decodes_and_an_older_one_is_strict(
        cls: type[JointCommand], kind: str, fields: list[object]) -> None:
    exact = decode(_raw(MAJOR, kind, fields, minor=MINOR), cls)
    newer = decode(_raw(MAJOR, kind, [*fields, 7, "x"], minor=MINOR + 1), cls)
    assert newer == exact
    with pytest.raises(MessageError, match="at most length"):
        decode(_raw(MAJOR, kind, [*fields, 7], minor=MINOR), cls)


@pytest.mark.parametrize(("body", "match"), [
    ({**_RESULT, "measured_g": "12"}, "Expected `float | null`"),
    ({**_RESULT, "timings_s": {"pour": "long"}}, "Expected `float`"),
    ({**_RESULT, "status": "maybe"}, "trial status 'maybe'"),
    ({"status": "ok"}, "missing required field `trial_id`"),
])
def test_a_newer_minor_is_still_validated(body: dict[str, object], match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_json(_json(_NEWER, "trial_result", {**body, "extra": 1}), TrialResult)
    with pytest.raises(MessageError, match=r"not finite|1 values for 2 names"):
        decode(_raw(MAJOR, "joint_command", [0, 0, ["a", "b"], [0.0], [], "x"],
                    minor=MINOR + 1), JointCommand)


def test_a_major_2_service_payload_is_rejected_clearly() -> None:
    wire = _json((MAJOR + 1, 0), "trial_result", {**_RESULT, "extra": 1})
    with pytest.raises(VersionError, match=r"payload version 2\.0 is not readable.*speaks 1\.x"):
        decode_json(wire, TrialResult)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ([0, 0, ["a", "b"], [0.0]], "1 values for 2 names"),
        ([0, 0, ["a"], [float("nan")]], "not finite"),
        ([0, 0, ["a"], [float("inf")]], "not finite"),
        ([0, 0, ["a"], [0.0], [0.0, 1.0]], "velocities_rad_s has 2"),
        ([0, 0, [], []], "names is empty"),
        ([0, 0, ["a", "a"], [0.0, 0.0]], "not unique"),
        ([-1, 0, ["a"], [0.0]], "seq = -1"),
        ([0, 0, ["a"], ["x"]], "Expected `float`"),
        ([0, 0], "at least length 4"),
    ],
)
def test_malformed_commands_are_rejected(body: list[object], match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(_raw(MAJOR, "joint_command", body), JointCommand)


def test_wrong_kind_and_garbage_are_rejected() -> None:
    wire = encode(TurntableState(0, 0, 0.0, 0.0))
    with pytest.raises(MessageError, match="'turntable_state', expected a 'joint_command'"):
        decode(wire, JointCommand)
    with pytest.raises(MessageError, match="not a link envelope"):
        decode(b"\xc1garbage", JointCommand)


@given(st.binary(max_size=200))
def test_no_bytes_crash_the_decoder(data: bytes) -> None:
    for cls in (JointCommand, JointState, WeightReading):
        with contextlib.suppress(MessageError):
            decode(data, cls)
