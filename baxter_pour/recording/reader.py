"""Reading a trial recording back: :func:`read_recording` → :class:`Recording`.

It reads the file front to back with mcap's :class:`~mcap.stream_reader.StreamReader`
(records in file order, chunks broken up), so a file cut short — a trial killed mid-pour,
no summary, no footer — still reads: mcap 1.6's stream reader yields every record before
the cut and then raises :class:`~mcap.exceptions.EndOfFile` (or ``struct.error`` when the
cut falls in a record's fixed-size fields; read in its source), which here ends the
reading with ``truncated=True``. A chunk cut in the middle is lost whole (its
bytes are compressed together): at most the last flush period of the recording.
"""

from __future__ import annotations

import json
import logging
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel as McapChannel
from mcap.records import Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from baxter_pour.errors import RecordingError

log = logging.getLogger(__name__)

__all__ = ["Recording", "read_recording"]


@dataclass
class Recording:
    """A recording's messages: ``messages[topic]`` = ``[(log_time_ns, message dict), ...]``
    in file order; ``channels[topic]`` = (schema name, the schema dict); ``truncated``: the
    file ended before its footer (cut by a kill); ``metadata``: the file's metadata
    records by name."""

    path: Path
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    channels: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    undecodable: int = 0
    """Messages whose data was not JSON (skipped, counted)."""

    def topic(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """The messages of ``topic`` (empty if none)."""
        return self.messages.get(topic, [])

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, []))

    def events(self) -> list[dict[str, Any]]:
        """The ``/events`` messages (``foxglove.Log`` dicts)."""
        return [m for _, m in self.topic("/events")]


def _records(path: Path) -> Iterator[Any]:
    with open(path, "rb") as f:
        yield from StreamReader(f, skip_magic=False).records


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Every message of the MCAP file at ``path``, decoded (JSON); see the module doc.
    :class:`RecordingError` naming the path if it is missing or not an MCAP file."""
    p = Path(path)
    rec = Recording(p)
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    footer = False
    try:
        for r in _records(p):
            if isinstance(r, Message):
                topic = topics.get(r.channel_id)
                if topic is None:
                    continue
                try:
                    msg = json.loads(r.data)
                except ValueError:
                    rec.undecodable += 1
                    continue
                rec.messages.setdefault(topic, []).append((r.log_time, msg))
            elif isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, McapChannel):
                topics[r.id] = r.topic
                s = schemas.get(r.schema_id)
                if r.topic not in rec.channels:
                    try:
                        sch = json.loads(s.data) if s is not None and s.data else {}
                    except ValueError:
                        sch = {}
                    rec.channels[r.topic] = (s.name if s is not None else "", sch)
            elif isinstance(r, Footer):
                footer = True
            elif isinstance(r, Metadata):
                rec.metadata[r.name] = dict(r.metadata)
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such recording") from None
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read the recording: {exc.strerror}") from None
    except (EndOfFile, struct.error):
        # A cut file: everything before the cut was read (mcap 1.6 raises EndOfFile at a
        # record's start, struct.error within a record's fixed-size fields).
        pass
    except (McapError, ValueError) as exc:
        # The mcap magic is checked first: anything else is a damaged record at the end
        # of a cut file (e.g. a length read from a partial record).
        if not rec.channels:
            raise RecordingError(f"{p}: not an MCAP recording: {exc}") from None
        log.warning("recording %s: damaged after %d messages (%s): reading stops there", p,
                    sum(len(v) for v in rec.messages.values()), exc)
    rec.truncated = not footer
    if rec.truncated:
        log.info("recording %s ends before its footer (cut short): %d messages read", p,
                 sum(len(v) for v in rec.messages.values()))
    return rec
