"""Red team, issue 12 "measurement integrity": a re-tare during a pour never becomes a
measurement.

- another session's tare request on ``pour/<cell>/scale/tare`` while the simulated cell
  pours is refused, and the pour measures what it poured;
- a tare, zero or clear on the emulated device itself during the pour (bypassing Zenoh
  and the driver, as a button on the transmitter would) aborts the trial with the reason
  "scale re-tared during the trial", and the store records no measurement;
- in the lab profile's ACL an authenticated observer cannot even ask for a tare; the
  controller can (``tests/test_link_session.py``, with the other ACL tests).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from baxter_pour.campaign import LinkRunner
from baxter_pour.cell import CellController, SimCell
from baxter_pour.store import TrialStore
from baxter_pour.trial import RETARED, TrialStatus
from drivers.link import keys
from drivers.link.messages import JointState, TareReply, TareRequest, decode, encode
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from drivers.scale.emulator import EmulatedTransmitter

#: A pour of about 400 g in the default cell.
_TILT = [1.88, 0.97, 0.34, 1.77, 0.98]


def _client(port: int, cell: str, node: str) -> LinkSession:
    return LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                     connect=(loopback_endpoint(port),)), cell=cell, node=node)


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[SimCell, TrialStore, LinkRunner, LinkSession]]:
    """A simulated cell served on the link with a store, a client and an intruder (another
    session on the same loopback link)."""
    port, cell = free_port(), f"redteam-{uuid.uuid4().hex[:6]}"
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell,
                     node="controller") as server, \
            TrialStore(tmp_path / "trials.db") as store, \
            SimCell(cell, session=server) as sim, CellController(sim, server, store), \
            _client(port, cell, "client") as client, _client(port, cell, "intruder") as intruder:
        yield sim, store, LinkRunner(client, cell, timeout_s=120.0), intruder


def _at_step(k_at: int, act: Callable[[], None]) -> Callable[[int, JointState], None]:
    def on_step(k: int, _state: JointState) -> None:
        if k == k_at:
            act()
    return on_step


def test_a_tare_over_the_link_during_a_pour_is_refused_and_the_pour_measured(
        served: tuple[SimCell, TrialStore, LinkRunner, LinkSession]) -> None:
    sim, store, runner, intruder = served
    replies: list[TareReply] = []
    changes_before: list[int] = []

    def retare() -> None:  # mid-pour (the executor's thread waits for the answer)
        changes_before.append(sim.sim.scale.tare_changes)
        replies.append(decode(intruder.query(keys.scale_tare(sim.name),
                                             encode(TareRequest("tare")), timeout_s=5.0),
                              TareReply))

    sim.on_step = _at_step(300, retare)
    trial_id = uuid.uuid4().hex
    out = runner.run(trial_id, _TILT, 0.0, {})
    assert len(replies) == 1
    reply = replies[0]
    assert not reply.ok
    assert "refused" in reply.detail, reply.detail
    assert "trial" in reply.detail, reply.detail
    assert sim.sim.scale.tare_changes == changes_before[0]  # the device never heard of it
    assert out.status is TrialStatus.OK, out.reason
    assert out.measured_g is not None
    assert abs(out.measured_g - sim.sim.state().cup_g) < 1.0  # the pour, not 0 g
    assert out.measured_g > 50.0
    (row,) = store.trials()
    assert row["status"] == "measured"
    assert row["measured_g"] == pytest.approx(out.measured_g)


def test_a_refusal_names_the_running_trial_and_is_counted(
        served: tuple[SimCell, TrialStore, LinkRunner, LinkSession]) -> None:
    """The refusal says which trial holds the scale, and the node counts it."""
    sim, _store, _runner, intruder = served
    node = sim.reader.node
    assert node is not None
    assert node.tares_refused == 0
    with node.trial_running("a test trial"):
        reply = decode(intruder.query(keys.scale_tare(sim.name), encode(TareRequest("clear")),
                                      timeout_s=5.0), TareReply)
    assert not reply.ok
    assert "a test trial is running" in reply.detail
    assert node.tares_refused == 1


_BUTTONS: dict[str, Callable[[EmulatedTransmitter], bool]] = {
    "tare": EmulatedTransmitter.set_tare,
    "zero": EmulatedTransmitter.set_zero,
    "clear": EmulatedTransmitter.clear_tare,
}


@pytest.mark.parametrize(("button", "k_at"), [("tare", 5), ("zero", 5), ("clear", 300)])
def test_a_button_on_the_device_during_a_pour_aborts_the_trial(
        served: tuple[SimCell, TrialStore, LinkRunner, LinkSession], button: str,
        k_at: int) -> None:
    """The tare, zero or clear is the device's own (no CAN command, no Zenoh): only its
    acknowledge tells the driver, and the trial aborts instead of measuring."""
    sim, store, runner, _intruder = served
    pressed: list[bool] = []
    sim.on_step = _at_step(k_at, lambda: pressed.append(_BUTTONS[button](sim.sim.scale)))
    trial_id = uuid.uuid4().hex
    out = runner.run(trial_id, _TILT, 0.0, {})
    assert pressed == [True]  # the device carried it out
    assert out.status is TrialStatus.ABORTED
    assert out.reason.startswith(RETARED), out.reason
    assert out.measured_g is None
    assert sim.sim.state().holding
    (row,) = store.trials()
    assert row["trial_id"] == trial_id
    assert row["status"] != "measured"
    assert row["result_status"] == "aborted"
    assert row["measured_g"] is None
    assert RETARED in row["reason"]
