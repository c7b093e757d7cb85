"""A simulated trial recorded (issue 17): opened with mcap's reader, every channel is there
with the counts the plan and the trial's durations give; an aborted trial's recording
shows the abort with its reason and the retreat after it."""

from __future__ import annotations

import itertools
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from scale_frames import scale_stopped_at_step

from baxter_pour.cell import SimCell
from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ
from baxter_pour.recording import CHANNELS, TrialRecorder, read_recording
from baxter_pour.trial import TrialOutcome, TrialStatus

SHORT = (0.3, 0.5, 0.3, 0.3, 0.5)  # a short pour (about 5 s of plan)


def _mcap_messages(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Every message by topic, through mcap's own (seeking) reader."""
    out: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            out[channel.topic].append((message.log_time, json.loads(message.data)))
    return dict(out)


def _event_times(msgs: dict[str, list[tuple[int, dict[str, Any]]]]) -> dict[str, int]:
    return {m["name"]: t for t, m in msgs["/events"]}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, TrialOutcome, float]:
    path = tmp_path_factory.mktemp("rec") / "trial.mcap"
    with SimCell("rec-sim", seed=2) as cell:
        with TrialRecorder(path, trial_id="t-ok") as rec:
            out = cell.run_trial(SHORT, observer=rec)
        scale_hz = cell.sim.config.scale.rate_hz
    return path, out, scale_hz


def test_a_recorded_simulated_trial_has_every_channel_at_its_rate(
        recorded: tuple[Path, TrialOutcome, float]) -> None:
    path, out, scale_hz = recorded
    assert out.status is TrialStatus.OK, out.reason
    msgs = _mcap_messages(path)
    assert set(msgs) == set(CHANNELS)
    n = out.samples_streamed
    assert n > 100
    assert len(msgs["/arm/left/command"]) == len(msgs["/arm/left/joint_states"]) == n
    statuses = msgs["/arm/left/status"]  # the first state's, then each change
    assert statuses[0][0] == msgs["/arm/left/joint_states"][0][0]
    pairs = [(m["status"], m["reason"]) for _, m in statuses]
    assert all(a != b for a, b in itertools.pairwise(pairs))
    assert pairs[-1][0] == "tracking"
    (_, plan), = msgs["/plan"]
    assert plan["digest"] == out.plan_digest
    assert len(plan["t_s"]) == n  # every sample of the plan streamed
    assert plan["duration_s"] == pytest.approx(out.plan_duration_s)
    # The commands are the plan's samples, in order, every 1 / rate_hz of the time line.
    cmds = msgs["/arm/left/command"]
    assert [j["position"] for j in cmds[10][1]["joints"]] == pytest.approx(plan["q_rad"][70:77])
    step_ns = [b[0] - a[0] for a, b in itertools.pairwise(cmds)]
    assert min(step_ns) > 0
    assert sum(step_ns) / len(step_ns) == pytest.approx(1e9 / plan["rate_hz"], rel=0.01)
    # Events in order, on the time line.
    events = [m for _, m in msgs["/events"]]
    assert [e["name"] for e in events] == ["trial_start", "tare", "stream_start",
                                          "stream_end", "settled", "weighed", "result"]
    times = [t for t, _ in msgs["/events"]]
    assert times == sorted(times)
    at = _event_times(msgs)
    assert at["stream_start"] == msgs["/plan"][0][0] <= cmds[0][0]
    assert cmds[-1][0] <= at["stream_end"]
    # The scale's readings and the turntable's states over the observed trial (start to
    # result, sim time): at the scale's frame rate and at SIM_STREAM_RATE_HZ.
    span_s = (at["result"] - at["trial_start"]) / 1e9
    assert span_s > plan["duration_s"]
    assert abs(len(msgs["/scale/weight"]) - span_s * scale_hz) <= 2
    assert abs(len(msgs["/turntable/state"]) - span_s * SIM_STREAM_RATE_HZ) <= 2
    grams = [m["grams"] for _, m in msgs["/scale/weight"]]
    assert max(grams) == pytest.approx(out.measured_g, abs=5.0)
    (_, trial), = msgs["/trial"]
    assert trial["status"] == "ok"
    assert trial["measured_g"] == out.measured_g
    assert trial["samples_streamed"] == n


def test_a_recorded_trial_pours_as_an_unrecorded_one(
        recorded: tuple[Path, TrialOutcome, float]) -> None:
    """Recording changes nothing the trial does: same seed, same grams, same plan."""
    _, out, _ = recorded
    with SimCell("rec-sim", seed=2) as cell:
        plain = cell.run_trial(SHORT)
    assert plain.measured_g == out.measured_g
    assert plain.plan_digest == out.plan_digest
    assert plain.tracking_error_rad == out.tracking_error_rad


def test_an_aborted_trial_records_the_abort_and_the_retreat_after_it(tmp_path: Path) -> None:
    path = tmp_path / "aborted.mcap"
    with SimCell("rec-stale") as cell, scale_stopped_at_step(cell, 120), \
            TrialRecorder(path, trial_id="t-abort") as rec:
        out = cell.run_trial(SHORT, observer=rec)
    assert out.status is TrialStatus.ABORTED
    assert "scale stale" in out.reason
    assert "retreat" in out.reason
    got = read_recording(path)
    assert not got.truncated
    names = [e["name"] for e in got.events()]
    assert names == ["trial_start", "tare", "stream_start", "abort", "retreat", "result"]
    abort = got.events()[3]
    assert abort["level"] == 3
    assert "scale stale" in abort["message"]
    t_abort = got.topic("/events")[3][0]
    cmds = got.topic("/arm/left/command")
    before = [t for t, _ in cmds if t <= t_abort]
    after = [m for t, m in cmds if t > t_abort]
    assert len(before) == out.samples_streamed
    assert after, "no retreat commands after the abort"
    assert got.count("/arm/left/joint_states") == len(cmds)
    # The retreat ends at home.
    home = cell.geometry.home_q_rad
    assert [j["position"] for j in after[-1]["joints"]] == pytest.approx(home, abs=1e-6)
    (_, trial), = got.topic("/trial")
    assert trial["status"] == "aborted"
    assert "measured_g" not in trial  # no measurement: left out
    assert trial["reason"] == out.reason
