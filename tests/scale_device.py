"""A bare CANopen load-cell transmitter for the driver's contract tests.

Nothing but ``canopen``'s local node serving the EDS (its SDO server answers the driver's
configuration and read-back from the object dictionary itself; its NMT slave follows the
NMT commands) plus what the EDS's objects mean, taken from the device's documentation as
the project records it (DESIGN.md "The CAN scale", the Flintec PC6D's manual: TPDO1 =
weight, status, source, zero byte; RPDO1 command ``[channel, command]`` with 0x02 zero,
0x08 tare, 0x04 clear; a tare refused while unstable; TPDO3 on every tare change; boot-up
then pre-operational, CiA 301). It is not the project's emulator
(:mod:`drivers.scale.emulator`): frames go out only when a test says so
(:meth:`BareTransmitter.send_weight`), and received frames are served only by
:meth:`serve` (or from a thread inside :meth:`background`), so every test is
deterministic without sleeps.
"""

from __future__ import annotations

import contextlib
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from canopen.sdo import SdoAbortedError

from drivers.cia301 import Cia301Network, PdoCodec, encode_emcy
from drivers.cia301.cob import EMCY_BASE, HEARTBEAT_BASE, NMT_COB_ID, RPDO_BASES
from drivers.cia301.sdo import SDO_ABORT_DEVICE_STATE
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.profile import DEFAULT_PROFILE, ScaleCommand, ScaleProfile
from drivers.worker import Worker


class BareTransmitter:
    """``with BareTransmitter(channel) as dev: ...`` on python-can's virtual bus."""

    def __init__(self, channel: str, *, eds: Path | str = TRANSMITTER_EDS,
                 profile: ScaleProfile = DEFAULT_PROFILE) -> None:
        self.profile = profile
        self.node_id = profile.node_id
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.net = Cia301Network(self.bus, "bare-transmitter")
        self.node = self.net.add_local(self.node_id, str(eds))
        # Heartbeats only when a test sends one (canopen's own timer thread would not be
        # deterministic); the SDO tare command is handled here.
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_write)
        self.net.route(RPDO_BASES[0] + self.node_id, self._on_command)
        self.net.route(NMT_COB_ID, self._on_nmt)
        self.started = threading.Event()
        """Set by every NMT start (the test clears it)."""
        self.load_g = 0.0
        self.stable = True
        self.tare_g = 0.0
        self.tare_active = False
        self.tare_counter = 0
        self.frame_counter = 0
        self.drop_commands = False
        """Ignore tare/zero/clear commands (frame or SDO) without a word."""
        self.refuse_commands = False
        """Refuse every tare/zero/clear (an SDO abort for an SDO command)."""
        self.commands: list[int] = []

    def __enter__(self) -> BareTransmitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.net.close()
        self.bus.shutdown()

    # -- serving ---------------------------------------------------------------------
    def serve(self) -> int:
        """Serve every frame waiting (SDO requests, NMT, commands)."""
        return self.net.poll()

    def background(self) -> contextlib.AbstractContextManager[None]:
        """Serve from a thread while the block runs (around the driver's connect)."""
        return self.net.background()

    @contextlib.contextmanager
    def streaming(self, period_s: float) -> Iterator[None]:
        """Serve and send a weight frame every ``period_s`` (the device's own rate, on
        the wall clock) from a thread while the block runs."""
        def run() -> None:
            while not worker.stop_event.wait(period_s):
                self.serve()
                self.send_weight()

        worker = Worker("bare-transmitter", run)
        worker.start()
        try:
            yield
        finally:
            worker.stop()

    # -- the object dictionary as the device holds it --------------------------------
    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def decimals(self) -> int:
        return int(self.node.sdo[self.profile.objects.decimals].raw)

    def _codec(self, tpdo: int) -> tuple[int, PdoCodec]:
        mapping = 0x1A00 + tpdo
        n = self.node.sdo[mapping][0].raw
        values = [self.node.sdo[mapping][s].raw for s in range(1, n + 1)]
        cob = self.node.sdo[0x1800 + tpdo][1].raw & 0x7FF
        return cob, PdoCodec.from_mapping(self.node.object_dictionary, values)

    def _status(self) -> int:
        net = self.load_g - self.tare_g
        return self.profile.status_bits.word(stable=self.stable, tare_active=self.tare_active,
                                             at_zero=abs(net) < 0.005)

    def _values(self, codec: PdoCodec, fields: dict[int, Any]) -> list[Any]:
        return [fields[e.index] for e in codec.entries]

    # -- frames ----------------------------------------------------------------------
    def send_weight(self) -> bytes:
        """One TPDO1 frame of the present load, laid out as the device's mapping is now
        (only while operational, as CiA 301 says; the data sent, or b"")."""
        if self.nmt_state != "OPERATIONAL":
            return b""
        cob, codec = self._codec(0)
        o = self.profile.objects
        net = self.load_g - self.tare_g
        fields = {o.net_counts: round(net * 10 ** self.decimals), o.net_real32: net,
                  o.status: self._status(), o.channel: 1, o.zero_byte: 0,
                  o.frame_counter: self.frame_counter}
        self.frame_counter = (self.frame_counter + 1) % 256
        data = codec.encode(*self._values(codec, fields))
        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        return data

    def _acknowledge(self) -> None:
        self.tare_counter = (self.tare_counter + 1) % 256
        if 0x1802 not in self.node.object_dictionary:
            return  # a device without a tare acknowledge
        cob, codec = self._codec(2)
        o = self.profile.objects
        fields = {o.tare_counts: round(self.tare_g * 10 ** self.decimals),
                  o.status: self._status(), o.channel: 1, o.tare_counter: self.tare_counter}
        self.bus.send(can.Message(arbitration_id=cob, data=codec.encode(
            *self._values(codec, fields)), is_extended_id=False))

    def heartbeat(self) -> None:
        self.bus.send(can.Message(arbitration_id=HEARTBEAT_BASE + self.node_id,
                                  data=bytes([self.node.nmt._state]), is_extended_id=False))

    def emcy(self, code: int, register: int = 0x01) -> None:
        self.bus.send(can.Message(arbitration_id=EMCY_BASE + self.node_id,
                                  data=encode_emcy(code, register), is_extended_id=False))

    def boot(self) -> None:
        """A power cycle: the volatile settings and the tare are lost, boot-up frame,
        pre-operational."""
        self.node.data_store.clear()
        self.tare_g, self.tare_active, self.tare_counter = 0.0, False, 0
        self.frame_counter = 0
        self.node.nmt._state = 0
        self.node.nmt.send_command(0x80)  # → pre-operational
        self.bus.send(can.Message(arbitration_id=HEARTBEAT_BASE + self.node_id, data=b"\x00",
                                  is_extended_id=False))

    # -- commands --------------------------------------------------------------------
    def _carry_out(self, command: int) -> bool:
        """Tare/zero/clear; False when refused (unstable) or dropped."""
        self.commands.append(command)
        if self.refuse_commands:
            return False
        if self.drop_commands:
            return True  # silently lost: no refusal, no acknowledge
        if command in (ScaleCommand.SET_TARE, ScaleCommand.SET_ZERO) and not self.stable:
            return False
        if command == ScaleCommand.SET_TARE:
            self.tare_g, self.tare_active = self.load_g, True
        elif command == ScaleCommand.CLEAR_TARE:
            self.tare_g, self.tare_active = 0.0, False
        elif command == ScaleCommand.SET_ZERO:
            self.load_g, self.tare_g, self.tare_active = 0.0, 0.0, False
        self._acknowledge()
        return True

    def _on_nmt(self, msg: can.Message) -> None:
        self.node.nmt.on_command(msg.arbitration_id, msg.data, msg.timestamp)
        if self.nmt_state == "OPERATIONAL":
            self.started.set()

    def _on_command(self, msg: can.Message) -> None:
        if len(msg.data) == 2 and msg.data[1] in tuple(ScaleCommand):
            self._carry_out(msg.data[1])

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == self.profile.objects.tare_command and not self._carry_out(
                struct.unpack("B", data)[0]):
            raise SdoAbortedError(SDO_ABORT_DEVICE_STATE)
