"""A :class:`can.Message` that deep-copies cheaply, for the frames a CANopen node sends
on every period."""

from __future__ import annotations

import copy
import logging

import can

__all__ = ["CanFrame"]

logger = logging.getLogger(__name__)


class CanFrame(can.Message):
    """A :class:`can.Message` whose deep copy is direct.

    python-can's ``virtual`` bus deep-copies every frame once per receiver, and
    ``can.Message.__deepcopy__`` copies the data ``bytearray`` through
    :func:`copy.deepcopy`'s generic reduce machinery. In a simulated trial (a weight
    frame per period of sim time, read by the driver) that copy cost about 5% of the
    whole trial; this one makes the same copy (every field, a new ``bytearray`` of the
    same bytes) directly.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> CanFrame:
        return CanFrame(
            timestamp=self.timestamp,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended_id,
            is_remote_frame=self.is_remote_frame,
            is_error_frame=self.is_error_frame,
            channel=copy.deepcopy(self.channel, memo),
            dlc=self.dlc,
            data=bytearray(self.data),
            is_fd=self.is_fd,
            is_rx=self.is_rx,
            bitrate_switch=self.bitrate_switch,
            error_state_indicator=self.error_state_indicator,
        )
