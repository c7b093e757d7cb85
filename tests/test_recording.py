"""Trial recordings, the writer and the reader on their own (issue 17): every channel's
messages fit its JSON schema, the cap, a disabled recorder, a file cut short (a copied
prefix and a real SIGKILL of a writing process) still reads."""

from __future__ import annotations

import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from baxter_pour.errors import RecordingError
from baxter_pour.recording import (
    CHANNELS,
    Channel,
    Observers,
    RecordingConfig,
    TrialObserver,
    TrialRecorder,
    read_recording,
)
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link.messages import JointState, TurntableState, WeightReading
from trajectories.cell import CellGeometry
from trajectories.plan import plan_pour
from trajectories.tilt import TiltParams

_T0 = 1_800_000_000_000_000_000  # ns, a stamp on the cell's time line
_NAMES = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
_ROOT = Path(__file__).resolve().parents[1]

_TYPES: dict[str, Any] = {"object": dict, "array": list, "string": str, "boolean": bool,
                          "null": type(None)}


def _check(schema: dict[str, Any], value: Any, where: str) -> None:
    """A minimal JSON Schema check (type, properties, required, items,
    additionalProperties, minimum/maximum): what our schemas use (jsonschema is not
    installed)."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        ok = False
        for t in types:
            if t == "number":
                ok |= isinstance(value, int | float) and not isinstance(value, bool)
            elif t == "integer":
                ok |= isinstance(value, int) and not isinstance(value, bool)
            else:
                ok |= isinstance(value, _TYPES[t])
        assert ok, f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        props = schema.get("properties", {})
        missing = [k for k in schema.get("required", []) if k not in value]
        assert not missing, f"{where}: missing required {missing}"
        for k, v in value.items():
            if k in props:
                _check(props[k], v, f"{where}.{k}")
            elif "additionalProperties" in schema:
                _check(schema["additionalProperties"], v, f"{where}.{k}")
            else:
                pytest.fail(f"{where}: {k!r} is not in the schema's properties")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            _check(schema["items"], v, f"{where}[{i}]")
    if isinstance(value, int | float) and not isinstance(value, bool):
        assert value >= schema.get("minimum", -math.inf), where
        assert value <= schema.get("maximum", math.inf), where


def _state(i: int) -> JointState:
    return JointState(seq=i, stamp_ns=_T0 + i * 10_000_000, names=list(_NAMES),
                      positions_rad=[0.01 * i + j for j in range(7)],
                      velocities_rad_s=[0.1] * 7, efforts_nm=[1.5] * 7, status="tracking")


def _reading(i: int) -> WeightReading:
    return WeightReading(seq=i, stamp_ns=_T0 + i * 50_000_000, grams=2.5 * i, state="ok",
                         stable=True, tared=True, source_seq=i % 256, tare_seq=3)


def _outcome(digest: str) -> TrialOutcome:
    return TrialOutcome(status=TrialStatus.ABORTED, reason="scale stale: ...", params=(
        1.2, 0.9, 0.3, 1.0, 0.9), measured_g=None, scale_state="stale",
        tracking_error_rad=math.nan, plan_digest=digest, plan_duration_s=8.0,
        started_ns=_T0, finished_ns=_T0 + 9, timings_s={"total": 0.5}, simulated=True,
        samples_streamed=100)


def _fill(rec: TrialObserver, n: int = 100) -> str:
    """Every kind of message through ``rec``; the plan's digest."""
    plan = plan_pour(TiltParams(1.2, 0.9, 0.3, 1.0, 0.9), CellGeometry())
    rec.event(_T0, "trial_start", "trial of tilt ...")
    rec.plan(plan, _T0 + 1)
    for i in range(n):
        rec.command(_T0 + i * 10_000_000, _NAMES, plan.q[i].tolist(), plan.qd[i].tolist())
        rec.joint_state(_state(i))
        if i % 5 == 0:
            rec.scale(_reading(i // 5))
            rec.turntable(TurntableState(seq=i, stamp_ns=_T0 + i * 10_000_000,
                                         angle_rad=0.01 * i, speed_rad_s=0.5))
    rec.event(_T0 + n * 10_000_000, "abort", "scale stale: no new reading", "warning")
    rec.finish(_outcome(plan.digest()))
    return plan.digest()


def test_every_channel_is_written_and_its_messages_fit_its_schema(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with TrialRecorder(path, trial_id="trial-1") as rec:
        digest = _fill(rec)
    got = read_recording(path)
    assert not got.truncated
    assert set(got.channels) == set(CHANNELS)
    assert got.metadata["baxter_pour.trial"] == {"trial_id": "trial-1"}
    for topic, c in CHANNELS.items():
        assert got.channels[topic] == (c.schema_name, dict(c.schema)), topic
        assert got.count(topic) > 0, topic
        for k, (_, msg) in enumerate(got.topic(topic)):
            _check(dict(c.schema), msg, f"{topic}[{k}]")
    assert got.count("/arm/left/command") == got.count("/arm/left/joint_states") == 100
    assert got.count("/arm/left/status") == 1  # on change only: always tracking here
    assert got.count("/scale/weight") == got.count("/turntable/state") == 20
    (t_plan, plan), = got.topic("/plan")
    assert t_plan == _T0 + 1
    assert plan["digest"] == digest
    assert plan["trial_id"] == "trial-1"
    assert plan["params"] == {"t_f_s": 1.2, "rate_f_rad_s": 0.9, "t_s_s": 0.3, "t_r_s": 1.0,
                              "rate_r_rad_s": 0.9}
    # Log times are the stamps; foxglove timestamps say the same.
    t, js = got.topic("/arm/left/joint_states")[7]
    assert t == _T0 + 70_000_000 == js["timestamp"]["sec"] * 10**9 + js["timestamp"]["nsec"]
    assert [j["name"] for j in js["joints"]] == _NAMES
    assert js["joints"][2]["position"] == pytest.approx(0.07 + 2)
    assert js["joints"][0]["effort"] == 1.5
    w = got.topic("/scale/weight")[4][1]
    assert (w["grams"], w["tare_seq"], w["state"]) == (10.0, 3, "ok")
    (_, trial), = got.topic("/trial")
    assert trial["status"] == "aborted"
    assert trial["plan_digest"] == digest
    assert "tracking_error_rad" not in trial  # NaN: unknown, left out
    assert "measured_g" not in trial
    assert trial["plan_duration_s"] == 8.0
    assert [e["name"] for e in got.events()] == ["trial_start", "abort"]
    assert got.events()[1]["level"] == 3  # foxglove.Log WARNING
    # mcap's own (seeking) reader: the summary counts every message.
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    by_topic = {summary.channels[cid].topic: n
                for cid, n in summary.statistics.channel_message_counts.items()}
    assert by_topic == {t: got.count(t) for t in CHANNELS}


def test_past_max_bytes_it_stops_and_says_so_last(tmp_path: Path,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "capped.mcap"
    cap = 20_000
    with TrialRecorder(path, RecordingConfig(max_bytes=cap), trial_id="c") as rec:
        for i in range(2000):
            rec.joint_state(_state(i))
    got = read_recording(path)
    assert not got.truncated
    n = got.count("/arm/left/joint_states")
    assert 0 < n < 2000
    assert got.topic("/arm/left/joint_states")[-1][1]["timestamp"]["nsec"] == \
        (_T0 + (n - 1) * 10_000_000) % 10**9  # the first n, in order
    last_event = got.events()[-1]
    assert last_event["name"] == "recording_capped"
    assert str(cap) in last_event["message"]
    assert rec.capped
    # The data stops at the cap; the summary (schemas, channels, indexes) follows it.
    assert cap - 2_000 < path.stat().st_size < cap + 16_000
    assert any("capped" in r.getMessage() for r in caplog.records)


def test_a_disabled_recorder_writes_no_file(tmp_path: Path) -> None:
    path = tmp_path / "off.mcap"
    with TrialRecorder(path, RecordingConfig(enabled=False)) as rec:
        _fill(rec, 10)
        assert rec.flush()
    assert not path.exists()
    assert RecordingConfig(enabled=False, directory=tmp_path).path_for("x") is None
    assert RecordingConfig(directory=tmp_path).path_for("x") == tmp_path / "x.mcap"


@pytest.mark.parametrize(("field", "value"), [("max_bytes", 10), ("flush_s", 0.0),
                                              ("compression", "gzip"), ("enabled", 1)])
def test_a_bad_config_is_refused_naming_the_value(field: str, value: object) -> None:
    with pytest.raises(RecordingError, match=f"{field} = {value!r}"):
        RecordingConfig(**{field: value})  # type: ignore[arg-type]


def test_a_recording_that_cannot_be_created_says_where(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(RecordingError, match="cannot create the recording"):
        TrialRecorder(tmp_path / "file" / "t.mcap")


def test_a_file_cut_mid_way_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "whole.mcap"
    rec = TrialRecorder(path, trial_id="cut")
    try:
        for i in range(300):  # three chunks: a flush closes each
            rec.joint_state(_state(i))
            if i % 100 == 99:
                assert rec.flush()
    finally:
        rec.close()
    whole = read_recording(path).topic("/arm/left/joint_states")
    data = path.read_bytes()
    sizes = [len(data) // 3, len(data) // 2, (3 * len(data)) // 4, len(data) - 10]
    counts = []
    for n in sizes:
        cut = tmp_path / f"cut{n}.mcap"
        cut.write_bytes(data[:n])
        got = read_recording(cut)
        assert got.truncated
        msgs = got.topic("/arm/left/joint_states")
        assert msgs == whole[:len(msgs)]  # a prefix of what was written
        # mcap's own stream reader reads the same messages, then meets the cut (EndOfFile
        # at a record's start, struct.error within its fixed-size fields).
        seen = 0
        with open(cut, "rb") as f, pytest.raises((EndOfFile, struct.error)):  # noqa: PT012
            for r in StreamReader(f).records:
                seen += isinstance(r, Message)
        assert seen == sum(len(v) for v in got.messages.values())
        counts.append(len(msgs))
    assert counts == sorted(counts)
    assert counts[-1] == 300
    assert counts[0] < 300


def test_a_recording_of_a_sigkilled_writer_reads_what_was_flushed(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    code = textwrap.dedent(f"""
        import sys
        from drivers.link.messages import JointState
        from baxter_pour.recording import RecordingConfig, TrialRecorder
        rec = TrialRecorder({str(path)!r}, RecordingConfig(flush_s=0.05), trial_id="k")
        i = 0
        while True:
            rec.joint_state(JointState(seq=i, stamp_ns={_T0} + i, names=["a"],
                                       positions_rad=[float(i)], velocities_rad_s=[0.0]))
            i += 1
            if i % 500 == 0:
                rec.flush()
                print(i, flush=True)
    """)
    env = {**os.environ, "PYTHONPATH": str(_ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env=env)
    try:
        assert proc.stdout is not None
        flushed = 0
        while flushed < 2000:  # the writer has flushed 2000 messages and goes on writing
            line = proc.stdout.readline()
            assert line, f"the writer exited with {proc.wait()}"
            flushed = int(line)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    got = read_recording(path)
    assert got.truncated
    msgs = got.topic("/arm/left/joint_states")
    assert len(msgs) >= flushed  # everything flushed before the kill
    assert [t - _T0 for t, _ in msgs] == list(range(len(msgs)))  # in order, no gap
    n = 0
    with open(path, "rb") as f, pytest.raises((EndOfFile, struct.error)):  # noqa: PT012
        for r in StreamReader(f).records:
            n += isinstance(r, Message)
    assert n == len(msgs) + 1  # the joint states and the first (only) arm status


def test_the_fast_joint_states_json_is_the_message_dict() -> None:
    import json

    import numpy as np

    from baxter_pour.recording.channels import joint_states_json, joint_states_message

    q, qd, e = [0.1, -2.5e-7, 3.0], [1e20, 0.0, -0.25], [1.5, 2.0, -3.25]
    names = ["a", 'b"quoted"', "c%d"]
    for args in ((q, qd, None), (q, qd, e), (np.array(q), list(np.array(qd)), e)):
        got = json.loads(joint_states_json(_T0 + 5, names, *args))
        assert got == joint_states_message(_T0 + 5, names, [float(v) for v in args[0]],
                                           [float(v) for v in args[1]], args[2])
    nan = json.loads(joint_states_json(_T0, names, [math.nan, 0.0, 0.0], qd))
    assert nan["joints"][0]["position"] is None  # as msgspec writes a NaN: null


class _Broken:
    def __getattr__(self, name: str) -> Any:
        def fail(*_a: object, **_k: object) -> None:
            raise RuntimeError(f"{name} broke")
        return fail


def test_a_sink_that_raises_is_dropped_once_and_the_others_go_on(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "fan.mcap"
    with TrialRecorder(path) as rec:
        fan = Observers(_Broken(), rec)  # type: ignore[arg-type]
        _fill(fan, 20)
    assert read_recording(path).count("/arm/left/command") == 20
    dropped = [r for r in caplog.records if "dropped" in r.getMessage()]
    assert len(dropped) == 1
    assert "event broke" in dropped[0].getMessage()
    assert Observers.of(None, None) is None
    assert Observers.of(None, rec) is rec


def test_a_missing_or_foreign_file_is_a_recording_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        read_recording(tmp_path / "none.mcap")
    other = tmp_path / "other.mcap"
    other.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        read_recording(other)


def test_close_is_idempotent_and_leaves_no_thread(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path / "c.mcap")
    rec.close()
    rec.close()
    assert rec._thread is not None
    assert not rec._thread.is_alive()
    shutil.copy(tmp_path / "c.mcap", tmp_path / "d.mcap")
    assert not read_recording(tmp_path / "d.mcap").truncated


def _viewer_unsupported(schema: Any, where: str) -> list[str]:
    """Where ``schema`` uses what Foxglove Studio 1.48's JSON Schema reader refuses (a
    channel it cannot parse is dropped whole): a type list, ``anyOf``/``oneOf``, an array
    whose items are arrays."""
    bad: list[str] = []
    if isinstance(schema, dict):
        if isinstance(schema.get("type"), list):
            bad.append(f"{where}: type list {schema['type']}")
        bad += [f"{where}: {k}" for k in ("anyOf", "oneOf") if k in schema]
        items = schema.get("items")
        if isinstance(items, dict) and items.get("type") == "array":
            bad.append(f"{where}: array of arrays")
        for k, v in schema.get("properties", {}).items():
            bad += _viewer_unsupported(v, f"{where}.{k}")
        for k in ("items", "additionalProperties"):
            if isinstance(schema.get(k), dict):
                bad += _viewer_unsupported(schema[k], f"{where}[{k}]")
    return bad


def test_every_schema_is_one_a_foxglove_viewer_reads() -> None:
    from baxter_pour.view import channels as view_channels

    schemas = {c.topic: dict(c.schema) for c in CHANNELS.values()}
    schemas.update({c.topic: dict(c.schema) for c in vars(view_channels).values()
                    if isinstance(c, Channel) and c.topic not in schemas})
    assert len(schemas) > len(CHANNELS)  # the view's own schemas are checked too
    bad = [b for topic, s in schemas.items() for b in _viewer_unsupported(s, topic)]
    assert not bad, bad
    # The check itself catches each refused form.
    assert len(_viewer_unsupported({"type": "object", "properties": {
        "a": {"type": ["number", "null"]}, "b": {"type": "array", "items": {
            "type": "array", "items": {"type": "number"}}}, "c": {"anyOf": []}}}, "x")) == 3
