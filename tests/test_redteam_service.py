"""Red team of the trial service (issue 12: "a bounded service", "bookkeeping belongs to
the side that owns it"), against a real :class:`CellController` on loopback Zenoh with raw
clients: every failing request answered at once and its memory released, payloads refused
before decoding, a bounded queue with deadlines, the request's options never in the cell's
store, the link benchmark kept on loopback and its child never orphaned."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Self

import msgspec
import pytest

from baxter_pour.bench.trial import DEFAULT_TILT
from baxter_pour.cell import CellController, SimCell
from baxter_pour.cell import service as service_module
from baxter_pour.cell.client import TrialExpired, request_trial
from baxter_pour.cell.interface import Cell, Tilt
from baxter_pour.cell.service import SERVED_ROLE, ServiceError
from baxter_pour.cli import main
from baxter_pour.errors import StoreError
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link import MessageError, SessionError, keys
from drivers.link.messages import (
    MAJOR,
    MINOR,
    OPTION_VALUE_MAX_CHARS,
    OPTIONS_MAX_KEYS,
    TRIAL_ID_MAX_CHARS,
    TrialRequest,
    TrialResult,
    decode_json,
    encode_json,
)
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

ROOT = Path(__file__).resolve().parents[1]
_TILT = list(DEFAULT_TILT)  # a pour of about 400 g
#: "Answered at once" (issue 12): every refused or failed request within this.
ANSWER_S = 0.100
MB = 1024 * 1024


class FakeCell(Cell):
    """A cell whose pours take no time, or block until ``release`` is set (``gated``)."""

    simulated = True

    def __init__(self, name: str, *, gated: bool = False) -> None:
        self.name = name
        self.geometry = CellGeometry()
        self.gated = gated
        self.release = threading.Event()
        self.started = threading.Event()
        self.runs: list[int] = []  # wall-clock start of each pour, ns

    def start(self) -> Self:
        return self

    def close(self) -> None:
        self.release.set()

    def run_trial(self, tilt: Tilt) -> TrialOutcome:
        self.runs.append(time.time_ns())
        self.started.set()
        if self.gated:
            assert self.release.wait(30.0), "the test never released the pour"
        now = time.time_ns()
        return TrialOutcome(status=TrialStatus.OK, reason="", params=tuple(tilt),
                            measured_g=123.0, scale_state="ok", tracking_error_rad=0.0,
                            plan_digest="", plan_duration_s=1.0, started_ns=now,
                            finished_ns=now, timings_s={}, simulated=True)


class RefusingStore(TrialStore):
    """A store whose every write fails (as a full disk would)."""

    def begin(self, **kwargs: Any) -> str:
        raise StoreError("database or disk is full")


@contextlib.contextmanager
def serving(cell: Cell, store: TrialStore | None = None,
            **limits: int) -> Iterator[tuple[CellController, LinkSession]]:
    """``cell`` served on a loopback session, and a client session connected to it."""
    port = free_port()
    server = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell.name,
                         node="controller")
    client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(port),)),
                         cell=cell.name, node="redteam")
    with server, cell, CellController(cell, server, store, **limits) as ctl, client:
        # One answered request first: the route exists before anything is timed.
        _ask(client, cell.name, b"warm-up", timeout_s=10.0)
        yield ctl, client


def _ask(client: LinkSession, cell: str, payload: bytes,
         timeout_s: float = 10.0) -> tuple[float, bytes | None, str | None]:
    """(seconds until the query ended, the ok payload or None, the error text or None)."""
    t0 = time.monotonic()
    replies = list(client.raw.get(keys.trial(cell), payload=payload, timeout=timeout_s))
    elapsed = time.monotonic() - t0
    ok = err = None
    for reply in replies:
        if reply.ok is not None:
            ok = bytes(reply.ok.payload.to_bytes())
        elif reply.err is not None:
            err = reply.err.payload.to_string()
    return elapsed, ok, err


def _request(trial_id: str | None = None, **fields: Any) -> dict[str, Any]:
    body: dict[str, Any] = {"trial_id": uuid.uuid4().hex if trial_id is None else trial_id,
                            "tilt": _TILT,
                            "target_g": 200.0}
    body.update(fields)
    return body


def _envelope(body: Any, *, v: Any = (MAJOR, MINOR), **extra: Any) -> bytes:
    return json.dumps({"v": list(v), "kind": "trial_request", "body": body,
                       **extra}).encode()


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


# -- the request's own limits (the message) ----------------------------------------------

@pytest.mark.parametrize(("fields", "match"), [
    ({"trial_id": ""}, "trial_id"),
    ({"trial_id": "x" * (TRIAL_ID_MAX_CHARS + 1)}, "trial_id"),
    ({"trial_id": "1; DROP TABLE trials"}, "trial_id"),
    ({"options": {f"k{i}": 1 for i in range(OPTIONS_MAX_KEYS + 1)}}, "options has"),
    ({"options": {"note": "y" * (OPTION_VALUE_MAX_CHARS + 1)}}, "longer than"),
    ({"options": {"k" * 100: 1}}, "options key"),
    ({"target_g": -5.0}, "negative"),
    ({"deadline_ns": -1}, "deadline_ns"),
])
def test_a_request_beyond_its_field_limits_is_refused_with_the_value_cut_short(
        fields: dict[str, Any], match: str) -> None:
    payload = _envelope(_request(**fields))
    with pytest.raises(MessageError, match=match) as info:
        decode_json(payload, TrialRequest)
    assert len(str(info.value)) < 300  # a 50 MB id would not be echoed either


def test_extra_envelope_keys_and_negative_minors_are_refused() -> None:
    good = _request()
    assert decode_json(_envelope(good), TrialRequest).trial_id == good["trial_id"]
    with pytest.raises(MessageError, match="unknown field"):
        decode_json(_envelope(good, role="library"), TrialRequest)
    with pytest.raises(MessageError, match="negative"):
        decode_json(_envelope(good, v=(MAJOR, -1)), TrialRequest)


def test_deadline_is_optional_for_older_clients_and_expired_is_a_result_status() -> None:
    old = json.dumps({"v": [1, 1], "kind": "trial_request", "body": _request()}).encode()
    assert decode_json(old, TrialRequest).deadline_ns is None
    result = TrialResult(trial_id="t1", status="expired", detail="not started")
    assert decode_json(encode_json(result), TrialResult).status == "expired"


def test_nested_json_is_a_message_error_not_a_recursion_error() -> None:
    nested = (b'{"v": [1, 2], "kind": "trial_request", "body": ' + b"[" * 20000
              + b"]" * 20000 + b"}")
    with pytest.raises(MessageError, match="nested too deeply"):
        decode_json(nested, TrialRequest)


# -- 1. every query finalised: failures answered at once --------------------------------

def test_requests_failing_after_decoding_are_answered_within_100_ms(tmp_path: Path) -> None:
    cell = FakeCell("rt-final")
    with TrialStore(tmp_path / "cell.db") as store, serving(cell, store) as (ctl, client):
        taken = _request()
        elapsed, ok, _ = _ask(client, cell.name, _envelope(taken))
        assert ok is not None
        assert decode_json(ok, TrialResult).status == "ok"
        failures = {
            "duplicate trial_id": _envelope(taken),
            "nested JSON": (b'{"v": [1, 2], "kind": "trial_request", "body": '
                            + b"[" * 20000 + b"]" * 20000 + b"}"),
            "not JSON": b"{not json",
        }
        for what, payload in failures.items():
            elapsed, ok, err = _ask(client, cell.name, payload)
            assert ok is None, what
            assert err, what
            assert elapsed < ANSWER_S, f"{what}: answered after {elapsed * 1e3:.0f} ms"
        assert "already in the store" in (ctl.errors[-3].message)
        assert "nested too deeply" in ctl.errors[-2].message
    assert len(cell.runs) == 1


def test_a_store_error_is_answered_within_100_ms(tmp_path: Path) -> None:
    cell = FakeCell("rt-store")
    with RefusingStore(tmp_path / "cell.db") as store, serving(cell, store) as (ctl, client):
        elapsed, ok, err = _ask(client, cell.name, _envelope(_request()))
        assert ok is None
        assert err is not None
        assert "disk is full" in err
        assert elapsed < ANSWER_S, f"answered after {elapsed * 1e3:.0f} ms"
        assert ctl.errors[-1] == ServiceError("StoreError", "database or disk is full",
                                              ctl.errors[-1].time_ns)
    assert cell.runs == []


# -- 2. errors as short records: memory released ----------------------------------------

@pytest.mark.parametrize("limit_mb", [None, 64], ids=["refused-undecoded", "refused-decoded"])
def test_failed_20_mb_requests_are_answered_at_once_and_their_memory_released(
        tmp_path: Path, limit_mb: int | None) -> None:
    cell = FakeCell(f"rt-rss-{limit_mb or 0}")
    limits = {} if limit_mb is None else {"max_request_bytes": limit_mb * MB}
    # 20 MB requests that decode as JSON but are no trial request (an id of 20 MB).
    payload = _envelope(_request(trial_id="x" * (20 * MB)))
    with TrialStore(tmp_path / "cell.db") as store, \
            serving(cell, store, **limits) as (ctl, client):
        # Zenoh's per-thread receive buffers reach their size, then stay: one more of its
        # threads taking a 20 MB query for the first time is 20 MB of RSS that is no leak
        # (seen after 4 warm-up requests), so warm every thread up first.
        warm_up = 12
        for _ in range(warm_up):
            _ask(client, cell.name, payload)
        rss0 = _rss_bytes()
        for i in range(8):
            elapsed, ok, err = _ask(client, cell.name, payload)
            assert ok is None, i
            assert err is not None, i
            assert ("not decoded" if limit_mb is None else "trial_id") in err, err[:400]
            assert len(err) < 400, err[:400]
            # Never a wait behind anything (a trial is seconds): refused undecoded ("not
            # decoded" above) or decoded (a limit raised to 64 MB: 20 MB of JSON take their
            # time). Not ANSWER_S: on this CI's 2 shared cores moving 20 MB over loopback
            # alone took 43-321 ms on a slow day, on this code and on the code before
            # issue 17 alike; a timed bound that tight measures the machine.
            assert elapsed < 1.0, f"request {i}: answered after {elapsed * 1e3:.0f} ms"
        growth = _rss_bytes() - rss0
        assert growth < 20 * MB, f"RSS grew {growth / MB:.1f} MB over 8 failed requests"
        assert len(ctl.errors) == 1 + warm_up + 8  # serving()'s own warm-up query first
        assert ctl.error_count == 1 + warm_up + 8
        assert all(isinstance(e, ServiceError) and len(e.message) <= 200 for e in ctl.errors)
        assert store.trials() == []


def test_the_error_ring_is_bounded() -> None:
    cell = FakeCell("rt-ring")
    with serving(cell) as (ctl, client):
        for _ in range(service_module.ERROR_RING + 5):
            client.raw.get(keys.trial(cell.name), payload=b"junk", timeout=10.0)
        _ask(client, cell.name, b"junk")  # the replies come in order: all answered now
        assert ctl.error_count == service_module.ERROR_RING + 7
        assert len(ctl.errors) == service_module.ERROR_RING


# -- 3. a payload limit before decoding, validation before the queue --------------------

def test_a_50_mb_payload_is_refused_before_decoding(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    decoded: list[int] = []
    real = service_module.decode_json

    def spy(data: Any, cls: Any) -> Any:
        decoded.append(len(data))
        return real(data, cls)

    monkeypatch.setattr(service_module, "decode_json", spy)
    cell = FakeCell("rt-50mb")
    with TrialStore(tmp_path / "cell.db") as store, serving(cell, store) as (_, client):
        decoded.clear()  # the warm-up was decoded
        for payload in (_envelope(_request(trial_id="a" * (50 * MB))),
                        _envelope(_request(options={"campaign": "c" * (50 * MB)}))):
            _, ok, err = _ask(client, cell.name, payload, timeout_s=30.0)
            assert ok is None
            assert err is not None
            assert "over this cell's limit of 65536 bytes (not decoded)" in err
        assert decoded == []
        # Within the payload limit, the field limits refuse them before the store.
        for body in (_request(trial_id="a" * 5000), _request(options={"x": "c" * 5000})):
            _, ok, err = _ask(client, cell.name, _envelope(body))
            assert ok is None
            assert err is not None
            assert "MessageError" in err
        assert store.trials() == []
    assert cell.runs == []
    assert (tmp_path / "cell.db").stat().st_size < MB


def test_a_malformed_request_is_answered_while_pours_run_and_wait() -> None:
    cell = FakeCell("rt-first", gated=True)
    with serving(cell) as (_ctl, client):
        pending = [client.raw.get(keys.trial(cell.name), payload=_envelope(_request()),
                                  timeout=30.0) for _ in range(2)]
        assert cell.started.wait(10.0)
        elapsed, ok, err = _ask(client, cell.name, b'{"v": [1, 2], "kind": "trial_request"}')
        assert ok is None
        assert err is not None
        assert elapsed < ANSWER_S, f"answered after {elapsed * 1e3:.0f} ms"
        cell.release.set()
        for replies in pending:
            assert [decode_json(r.ok.payload.to_bytes(), TrialResult).status
                    for r in replies if r.ok is not None] == ["ok"]
    assert len(cell.runs) == 2


# -- 4. a bounded queue with deadlines --------------------------------------------------

def test_20_requests_with_a_2_s_deadline_run_at_most_one_pour_after_its_client_left() -> None:
    cell = FakeCell("rt-deadline", gated=True)
    outcomes: list[tuple[str, float]] = []
    lock = threading.Lock()
    with serving(cell) as (ctl, client):

        def one() -> None:
            req = TrialRequest(trial_id=uuid.uuid4().hex, tilt=_TILT, target_g=200.0)
            t0 = time.monotonic()
            try:
                request_trial(client, cell.name, req, timeout_s=2.0)
                what = "ok"
            except SessionError as exc:
                what = "busy" if "busy" in str(exc) else "timeout"
            except TrialExpired:
                what = "expired"
            with lock:
                outcomes.append((what, time.monotonic() - t0))

        threads = [threading.Thread(target=one, name=f"client-{i}") for i in range(20)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30.0)
        left_ns = time.time_ns()  # every client has given up
        cell.release.set()
    # Closing the controller served what waited: the one queued behind the running pour
    # had expired, so it never started.
    kinds = sorted(w for w, _ in outcomes)
    assert kinds.count("busy") == 18, kinds
    assert kinds.count("timeout") == 2, kinds
    assert all(dt < 1.0 for w, dt in outcomes if w == "busy"), outcomes
    assert len(cell.runs) == 1, "a pour started after its client had left"
    assert cell.runs[0] < left_ns
    assert ctl.expired == 1
    assert ctl.served == 1


def test_a_request_already_past_its_deadline_is_never_started() -> None:
    cell = FakeCell("rt-expired")
    with serving(cell) as (ctl, client):
        req = TrialRequest(trial_id="late-1", tilt=_TILT, target_g=200.0,
                           deadline_ns=time.time_ns() - 1_000_000)
        with pytest.raises(TrialExpired, match="late-1 was not started"):
            request_trial(client, cell.name, req, timeout_s=5.0)
        # an older client (no deadline) is still served
        old = {"v": [1, 1], "kind": "trial_request", "body": _request("old-1")}
        _, ok, _ = _ask(client, cell.name, json.dumps(old).encode())
        assert ok is not None
        assert decode_json(ok, TrialResult).status == "ok"
    assert len(cell.runs) == 1
    assert ctl.expired == 1


def test_the_client_sends_its_timeout_as_the_deadline(monkeypatch: pytest.MonkeyPatch) -> None:
    sent: list[bytes] = []

    class Recorder:
        def query(self, key: str, payload: bytes, *, timeout_s: float) -> bytes:
            sent.append(payload)
            return encode_json(TrialResult(trial_id="t1", status="ok", measured_g=1.0))

    t0 = time.time_ns()
    req = TrialRequest(trial_id="t1", tilt=_TILT, target_g=1.0)
    request_trial(Recorder(), "c1", req, timeout_s=7.0)  # type: ignore[arg-type]
    deadline = decode_json(sent[0], TrialRequest).deadline_ns
    assert deadline is not None
    assert t0 + 7e9 <= deadline <= time.time_ns() + 7e9


# -- 5. the cell's bookkeeping is the cell's --------------------------------------------

@pytest.mark.slow
def test_injected_options_are_not_the_cells_bookkeeping(tmp_path: Path) -> None:
    path = tmp_path / "trials.db"
    injected = {"role": "library", "campaign": "forged", "search": "x", "sim_seed": 99}
    with TrialStore(path) as store, \
            serving(SimCell("sim", seed=0, session=None), store) as (_, client):
        body = _request("served-1", options=injected)
        _, ok, err = _ask(client, "sim", _envelope(body), timeout_s=60.0)
        assert err is None
        assert ok is not None
        assert decode_json(ok, TrialResult).status == "ok"
        (row,) = store.trials()
    assert row["role"] == SERVED_ROLE
    assert row["campaign"] is None
    assert row["search"] is None
    assert "forged" not in json.dumps(row.values, default=str)
    # learn on that store (it crashed when the forged role made the row a library pour)
    code = main(["learn", "--store", str(path), "--target", "200", "--library-pours", "7",
                 "--max-pours", "1"])
    assert code in (0, 1)
    with TrialStore(path) as store:
        assert [r["trial_id"] for r in store.trials(role=SERVED_ROLE)] == ["served-1"]
        assert len(store.trials(role="library")) == 7


# -- 6. the link benchmark stays on loopback, its child never orphaned ------------------

@pytest.mark.parametrize("extra", [
    {"listen/endpoints": ["tcp/0.0.0.0:7447"]},
    {"listen": {"endpoints": ["tcp/0.0.0.0:7447"]}},
    {"connect/endpoints": ["tcp/192.0.2.1:7447"]},
    {"scouting/multicast/enabled": True},
    {"plugins/rest/http_port": "0.0.0.0:8000"},
])
def test_bench_link_refuses_a_zenoh_config_reaching_beyond_loopback(
        extra: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "link", "--duration", "0.1", "--zenoh-config", json.dumps(extra)])
    assert code == 2
    err = capsys.readouterr().err
    assert "--zenoh-config refused" in err
    assert "codec:" not in capsys.readouterr().out  # refused before anything ran


_PARENT = """
import sys
from drivers.link.session import free_port
from baxter_pour.bench.link import spawn_child
child = spawn_child(free_port(), {})
assert child.stdout.readline().strip() == "ready"
print(child.pid, flush=True)
sys.stdin.read()
"""


def test_bench_link_child_exits_when_its_parent_is_killed() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", _PARENT], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        pidfd = os.pidfd_open(child_pid)
    except BaseException:
        parent.kill()
        raise
    try:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10.0)
        # the pidfd turns readable when the (re-parented) child ends
        readable, _, _ = select.select([pidfd], [], [], 15.0)
        if not readable:
            os.kill(child_pid, signal.SIGKILL)
        assert readable, f"bench link child {child_pid} outlived its killed parent"
    finally:
        os.close(pidfd)
        assert parent.stdin is not None
        assert parent.stdout is not None
        parent.stdin.close()
        parent.stdout.close()


def test_the_service_limits_are_checked_on_construction() -> None:
    cell = FakeCell("rt-cfg")
    with pytest.raises(Exception, match="max_request_bytes"):
        CellController(cell, LinkSession(SessionConfig(), cell="c", node="n"),
                       max_request_bytes=0)
    assert msgspec.json.decode(_envelope(_request()))["v"] == [MAJOR, MINOR]


def test_cell_command_passes_its_limits_to_the_controller(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import baxter_pour.cell as cell_package

    seen: dict[str, Any] = {}

    def fake_controller(cell: Cell, session: LinkSession, store: TrialStore | None,
                        **limits: int) -> CellController:
        seen.update(limits)
        raise StoreError("stop here")

    assert main(["cell", "--sim", "--max-waiting", "-1"]) == 2
    assert "--max-waiting -1" in capsys.readouterr().err
    monkeypatch.setattr(cell_package, "CellController", fake_controller)
    assert main(["cell", "--sim", "--listen", loopback_endpoint(free_port()),
                 "--max-request-bytes", "1000", "--max-waiting", "3"]) == 2
    recording = seen.pop("recording")
    assert seen == {"max_request_bytes": 1000, "max_waiting": 3}
    # no --store, no config: ./recordings (issue 17); --no-record: none
    assert Path(recording.directory) == Path("recordings")
    assert main(["cell", "--sim", "--listen", loopback_endpoint(free_port()),
                 "--no-record"]) == 2
    assert seen["recording"] is None


def test_an_expired_result_is_no_outcome() -> None:
    from baxter_pour.cell import outcome_from_result

    with pytest.raises(TrialExpired, match="t9 was not started"):
        outcome_from_result(TrialResult(trial_id="t9", status="expired", detail="late"),
                            _TILT)
