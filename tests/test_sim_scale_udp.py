"""The emulated scale on python-can's ``udp_multicast`` bus (the cross-process transport)
is read by the real scale driver's decoder on another bus instance."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import can
import pytest

from drivers.resources import track, untrack
from drivers.scale.profile import ScaleProfile, decode_weight
from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.errors import SimError
from sim.pour import PourSim

# One multicast group per test process, so parallel runs on a shared machine do not hear
# each other's scales.
_GROUP = f"239.74.{(os.getpid() >> 8) & 0xFF}.{os.getpid() & 0xFF}"


@pytest.fixture
def udp_listener() -> Iterator[can.BusABC]:
    bus = can.Bus(interface="udp_multicast", channel=_GROUP, receive_own_messages=False)
    track(bus, "can-bus", "udp_multicast test listener")
    try:
        yield bus
    finally:
        bus.shutdown()
        untrack(bus)


def test_udp_multicast_scale_frames_decode_on_another_bus(udp_listener: can.BusABC) -> None:
    cfg = SimConfig(liquid=LiquidConfig(enabled=False),
                    scale=ScaleConfig(interface="udp_multicast", can_channel=_GROUP,
                                      rate_hz=50.0, tare_on_open=False))
    profile = ScaleProfile(node_id=cfg.scale.node_id)
    with PourSim(cfg) as sim:
        sim.step(0.5)  # 25 device periods; the datagrams are sent synchronously
        state = sim.state()
        assert state.scale is not None
        frames = []
        # Blocking receive with a timeout (no sleeps): the last frame sent is the current
        # reading; the loopback delivers every datagram in order.
        while (msg := udp_listener.recv(timeout=1.0)) is not None:
            if msg.arbitration_id == profile.weight_cob_id:
                frames.append(decode_weight(msg, profile))
            if len(frames) >= 20 and frames[-1].grams == state.scale.net_g:
                break
    assert len(frames) >= 20
    last = frames[-1]
    assert state.scale is not None
    assert last.grams == pytest.approx(state.scale.net_g, abs=1e-9)
    # Gross weight of the empty cup (no tare), within noise and quantisation.
    assert last.grams == pytest.approx(cfg.cell.cup_mass_kg * 1000.0, abs=0.5)
    assert all((b.seq - a.seq) % 256 == 1 for a, b in itertools.pairwise(frames))


def test_a_bad_udp_multicast_channel_is_a_clear_error() -> None:
    cfg = SimConfig(scale=ScaleConfig(interface="udp_multicast", can_channel="not-a-group"))
    sim = PourSim(cfg)
    with pytest.raises(SimError, match=r"udp_multicast.*not-a-group.*multicast group"):
        sim.open()
    assert not sim.is_open
    sim.close()
