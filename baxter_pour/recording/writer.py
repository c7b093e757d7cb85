"""One trial's MCAP file: :class:`TrialRecorder`, a :class:`TrialObserver` that writes.

Off the control path: the producers (the executor, the cell's scale and turntable feeds)
only append a small tuple to a deque (atomic under the GIL, no lock, no JSON, no I/O on
their thread); a writer thread owns the ``mcap`` :class:`~mcap.writer.Writer`, wakes every
``flush_s`` of wall time, drains the deque in one batch, builds the message dicts
(:mod:`~baxter_pour.recording.channels`), encodes them (msgspec JSON) and writes them.
It handles the batch 32 items at a time and lets go of the GIL between slices, so a trial
thread that wants it back waits for a slice, not for a whole batch. Its cost is CPU all
the same: replaying the 2 423 items of a recorded bench-trial pour into the writer took
44 ms of writer CPU against 644-819 ms of the trial thread's own CPU for that pour (load 8
on 2 cores): ~5-7 % of a simulated trial, which runs ~10x faster than real time; a real
cell is paced by the wall clock and has that time to spare.

Durability (mcap 1.6's writer, read in its source: ``Writer.flush()`` finalizes the open
chunk — compresses it, writes it and its message indexes — and flushes the stream; the
stream reader, at a cut, yields every record before the cut and raises ``EndOfFile``): the
file is chunked, one zstd-compressed chunk per flush, and each flush reaches the OS, so a
SIGKILL leaves every chunk flushed before it, i.e. all but at most the last ``flush_s`` of
wall time. Chunked rather than unchunked records + flush, by measurement (one 8 s-plan
SimCell pour, ~3 000 messages, 6 repeats each, the machine's load 6.7-8.2 on 2 cores):
chunked zstd 516 kB and 38 ms of writer CPU per trial, unchunked 1 810 kB and 30 ms; the
same durability (both flush on the same timer), the trial's wall time alike within the
noise (x1.14 and x1.15 recorded/unrecorded there), and only chunks carry message indexes,
so a finished file is indexed for Foxglove and the seeking reader.

Cap: the data written (file size plus the open chunk's uncompressed bytes; near the cap
the chunk is written out early to know its compressed size) stops at ``max_bytes``: past
it the recorder writes no more messages, logs a warning, and the file ends with a
``/events`` message saying it was capped (then the summary, a few kB, past the cap).
``close()`` joins the thread and finishes the file (summary, footer); a context manager
closes it. With ``RecordingConfig.enabled=False`` a recorder writes no file at all
(every method does nothing).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal, Self

import msgspec
from mcap.writer import CompressionType, Writer

from baxter_pour.errors import RecordingError
from baxter_pour.recording import channels as ch
from drivers import resources
from drivers.link.messages import JointState, TurntableState, WeightReading

if TYPE_CHECKING:
    from baxter_pour.recording.process import WriterProcess
    from baxter_pour.trial import TrialOutcome
    from trajectories.plan import PourPlan

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_MAX_BYTES", "RecordingConfig", "TrialRecorder"]

#: Default cap of one recording, bytes (256 MiB: a 10 s pour is ~100-200 kB).
DEFAULT_MAX_BYTES = 256 * 1024 * 1024
#: Smallest cap accepted, bytes (the plan alone is tens of kB).
_MIN_MAX_BYTES = 4096
#: The mcap writer's chunk size, bytes (uncompressed): large, so that chunks close on the
#: flush timer, not on size, except in a burst.
_CHUNK_BYTES = 4 * 1024 * 1024
#: Items the writer thread handles between two releases of the GIL.
_SLICE = 32
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}

Compression = Literal["zstd", "lz4", "none"]
#: Who writes a cell controller's recordings: a child process (:mod:`~baxter_pour.
#: recording.process`) or a thread of the trial's own process.
Writers = Literal["process", "thread"]


@dataclass(frozen=True)
class RecordingConfig:
    """How a cell records its trials. ``enabled``: False = no file at all. ``max_bytes``:
    the cap of one file (see the module doc). ``flush_s``: wall seconds between flushes
    (a kill loses at most about this much). ``compression``: of the chunks, "zstd", "lz4"
    or "none". ``directory``: where a cell controller writes ``<trial_id>.mcap`` (None:
    the controller's default). ``writer``: who encodes and writes a cell controller's
    files: "process" (a :class:`~baxter_pour.recording.process.WriterProcess` the
    controller starts with itself: the trial's process only pickles its batches) or
    "thread" (a writer thread per recorder, in the trial's process)."""

    enabled: bool = True
    max_bytes: int = DEFAULT_MAX_BYTES
    flush_s: float = 0.25
    compression: Compression = "zstd"
    directory: str | os.PathLike[str] | None = None
    writer: Writers = "process"

    def __post_init__(self) -> None:
        if self.writer not in ("process", "thread"):
            raise RecordingError(f"recording writer = {self.writer!r} must be 'process' or "
                                 "'thread'")
        if not isinstance(self.enabled, bool):
            raise RecordingError(f"recording enabled = {self.enabled!r} must be true or false")
        if isinstance(self.max_bytes, bool) or not isinstance(self.max_bytes, int) \
                or self.max_bytes < _MIN_MAX_BYTES:
            raise RecordingError(f"recording max_bytes = {self.max_bytes!r} must be an "
                                 f"integer >= {_MIN_MAX_BYTES}")
        if isinstance(self.flush_s, bool) or not isinstance(self.flush_s, int | float) \
                or not 0.001 <= self.flush_s <= 60.0:
            raise RecordingError(f"recording flush_s = {self.flush_s!r} must be a number of "
                                 "seconds in [0.001, 60]")
        if self.compression not in _COMPRESSIONS:
            raise RecordingError(f"recording compression = {self.compression!r} must be one "
                                 f"of {sorted(_COMPRESSIONS)}")

    def path_for(self, trial_id: str) -> Path | None:
        """``<directory>/<trial_id>.mcap`` (None when disabled or no directory)."""
        if not self.enabled or self.directory is None:
            return None
        return Path(self.directory) / f"{trial_id}.mcap"


# What producers append: (kind, ...) tuples; kinds below.
_PLAN, _CMD, _STATE, _SCALE, _TABLE, _EVENT, _FINISH, _PLAN_MSG, _TRIAL_MSG = range(9)



class McapFile:
    """One open recording file: the ``mcap`` :class:`~mcap.writer.Writer` and what is
    written to it (counts per topic, the cap, an error that stopped it). Used by the
    writer thread of a :class:`TrialRecorder` or by the writer process
    (:mod:`~baxter_pour.recording.process`); never by a producer.

    Items (:meth:`write`) are the recorder's tuples with the plan and the outcome already
    turned into their message dicts (:func:`wire_item`), so the file needs neither
    :class:`~trajectories.plan.PourPlan` nor :class:`~baxter_pour.trial.TrialOutcome`."""

    def __init__(self, path: str | os.PathLike[str], config: RecordingConfig, trial_id: str,
                 *, chunked: bool = True) -> None:
        self.path = Path(path)
        self.config = config
        self.trial_id = trial_id
        self.counts: dict[str, int] = {t: 0 for t in ch.CHANNELS}
        self.capped = False
        self.failed = ""
        self.flushes = 0
        self._last_ns = 0
        self._last_status: tuple[str, str] | None = None
        self._pending_bytes = 0
        self._ids: dict[str, int] = {}
        self._enc = msgspec.json.Encoder()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the recording: "
                                 f"{exc.strerror}") from None
        w = Writer(self._file, chunk_size=_CHUNK_BYTES,
                   compression=_COMPRESSIONS[config.compression], use_chunking=chunked)
        self._writer = w
        # The mcap spec's profile: "" (no ROS profile; JSON messages, jsonschema schemas).
        w.start(profile="", library="baxter-pour")
        for c in ch.CHANNELS.values():
            sid = w.register_schema(c.schema_name, c.schema_encoding, c.schema_bytes())
            self._ids[c.topic] = w.register_channel(c.topic, c.message_encoding, sid)
        w.add_metadata("baxter_pour.trial", {"trial_id": trial_id})
        self._file.flush()
        self._flushed_bytes = self._file.tell()

    def write(self, batch: Sequence[tuple[Any, ...]], *, slice_items: int = 0) -> None:
        """Write ``batch`` (wire items) and flush: one chunk, to the OS. ``slice_items``:
        let go of the GIL after every so many items (a writer thread beside the trial's);
        0: never (the writer process). An error stops the file (:attr:`failed`, logged)."""
        if self.failed:
            return
        try:
            if slice_items:
                # A trial thread that wants the GIL back (after a physics step, a CAN
                # poll) waits for a slice, not a whole batch (a thread holding it gives it
                # up only every sys.getswitchinterval(), 5 ms).
                for i in range(0, len(batch), slice_items):
                    self._write_items(batch[i:i + slice_items])
                    time.sleep(0)
            else:
                self._write_items(batch)
            self._writer.flush()
            self._pending_bytes = 0
            self._flushed_bytes = self._file.tell()
        except Exception as exc:  # a full disk, a closed file: log, stop writing
            self.failed = f"{type(exc).__name__}: {exc}"
            log.error("recording %s: writing stopped: %s", self.path, self.failed)
        finally:
            self.flushes += 1

    def _write_items(self, batch: Sequence[tuple[Any, ...]]) -> None:
        add, add_json, js_json = self._add, self._add_json, ch.joint_states_json
        command, joint_states = ch.COMMAND.topic, ch.JOINT_STATES.topic
        for item in batch:
            kind = item[0]
            if kind == _CMD:
                _, t_ns, names, q, qd = item
                add_json(command, t_ns, js_json(t_ns, names, q, qd))
            elif kind == _STATE:
                st: JointState = item[1]
                t_ns = st.stamp_ns
                add_json(joint_states, t_ns, js_json(
                    t_ns, st.names, st.positions_rad, st.velocities_rad_s, st.efforts_nm))
                status = (st.status, st.reason)
                if status != self._last_status:  # on change (and the first)
                    self._last_status = status
                    add(ch.ARM_STATUS.topic, t_ns, ch.arm_status_message(st, t_ns))
            elif kind == _SCALE:
                r: WeightReading = item[1]
                add(ch.SCALE.topic, r.stamp_ns, ch.weight_message(r))
            elif kind == _TABLE:
                s: TurntableState = item[1]
                add(ch.TURNTABLE.topic, s.stamp_ns, ch.turntable_message(s))
            elif kind == _EVENT:
                _, t_ns, name, message, level = item
                add(ch.EVENTS.topic, t_ns, ch.event_message(t_ns, name, message, level))
            elif kind == _PLAN_MSG:
                _, t_ns, msg = item
                add(ch.PLAN.topic, t_ns, msg)
            elif kind == _TRIAL_MSG:
                # The summary comes last on the time line: after the last message.
                msg = item[1]
                t_ns = self._last_ns or time.time_ns()
                msg["timestamp"] = ch.timestamp(t_ns)
                add(ch.TRIAL.topic, t_ns, msg)

    def _add(self, topic: str, t_ns: int, msg: dict[str, Any], *, force: bool = False
             ) -> None:
        self._add_json(topic, t_ns, self._enc.encode(msg), force=force)

    def _add_json(self, topic: str, t_ns: int, data: bytes, *, force: bool = False) -> None:
        if self.capped and not force:
            return
        w = self._writer
        if not force and (self._flushed_bytes + self._pending_bytes + len(data)
                          > self.config.max_bytes):
            # The open chunk is counted uncompressed: write it out (compressed) to know
            # the file's size, and cap only if that is still too much.
            if self._pending_bytes:
                w.flush()
                self._flushed_bytes, self._pending_bytes = self._file.tell(), 0
            if self._flushed_bytes + len(data) + 64 > self.config.max_bytes:
                self._cap()
                return
        t_ns = int(t_ns)
        if t_ns > self._last_ns:
            self._last_ns = t_ns
        n = self.counts[topic]
        self.counts[topic] = n + 1
        w.add_message(self._ids[topic], log_time=t_ns, data=data, publish_time=t_ns,
                      sequence=n)
        self._pending_bytes += len(data) + 31  # + the message record's header (mcap spec)

    def _cap(self) -> None:
        self.capped = True
        msg = (f"recording capped at max_bytes = {self.config.max_bytes} bytes: no more "
               "messages after this one")
        log.warning("recording %s: %s", self.path, msg)
        self._add(ch.EVENTS.topic, self._last_ns,
                  ch.event_message(self._last_ns, "recording_capped", msg, "warning"),
                  force=True)

    def finish(self) -> None:
        """Write the summary and footer and close the file (a finished recording)."""
        try:
            if not self.failed:
                self._writer.finish()
        except Exception as exc:
            self.failed = f"{type(exc).__name__}: {exc}"
            log.error("recording %s: cannot finish the file: %s", self.path, self.failed)
        finally:
            self._file.close()

    def abandon(self) -> None:
        """Close the file as it is, flushed chunks and no footer: the recording of a trial
        whose process is gone reads as cut (``truncated``), as after a kill."""
        with contextlib.suppress(Exception):
            self._file.flush()
        self._file.close()

    def stats(self) -> dict[str, Any]:
        """What was written (sent back by the writer process at a flush or close)."""
        return {"counts": dict(self.counts), "capped": self.capped, "failed": self.failed,
                "flushes": self.flushes}


def wire_item(item: tuple[Any, ...], trial_id: str) -> tuple[Any, ...]:
    """A producer's item as :class:`McapFile` takes it: the plan and the outcome as their
    message dicts (built here, on the recorder's thread, never the producer's); the other
    items unchanged."""
    kind = item[0]
    if kind == _PLAN:
        _, plan, t_ns = item
        return (_PLAN_MSG, t_ns, ch.plan_message(plan, t_ns, trial_id))
    if kind == _FINISH:
        return (_TRIAL_MSG, ch.trial_message(item[1], 0, trial_id))
    return item


class TrialRecorder:
    """Records one trial into ``path`` (see the module doc); a :class:`~baxter_pour.
    recording.observer.TrialObserver`. The file is created (parents too) and its header,
    schemas and channels written at construction; :class:`RecordingError` naming the path
    if it cannot be. ``trial_id`` goes into the ``/plan`` and ``/trial`` messages and the
    file's metadata.

    ``process``: a started :class:`~baxter_pour.recording.process.WriterProcess` that
    encodes and writes the file (this process only hands it the items, in one pickled batch
    per ``flush_s``); None: a writer thread in this process does."""

    def __init__(self, path: str | os.PathLike[str], config: RecordingConfig | None = None,
                 *, trial_id: str = "", process: WriterProcess | None = None,
                 _chunked: bool = True) -> None:
        self.config = config or RecordingConfig()
        self.path = Path(path)
        self.trial_id = trial_id
        self._q: collections.deque[tuple[Any, ...]] = collections.deque()
        self.enabled = self.config.enabled
        self.closed = False
        self.finished = False
        """The trial's outcome was given (:meth:`finish`): its ``/trial`` summary is queued."""
        self._stats: dict[str, Any] = {"counts": {t: 0 for t in ch.CHANNELS},
                                       "capped": False, "failed": "", "flushes": 0}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._flushed = threading.Condition()
        self.cpu_s = 0.0
        """CPU time of the writing so far, s (``time.thread_time`` of the writer thread,
        or of the writer process's work on this file)."""
        self._requested = 0  # flush() requests made / served (under _flushed)
        self._served = 0
        self._thread: threading.Thread | None = None
        self._file: McapFile | None = None
        self._process = process
        self._rid = -1
        if not self.enabled:
            return
        if process is None:
            self._file = McapFile(self.path, self.config, trial_id, chunked=_chunked)
        else:
            self._rid = process.open_file(self.path, self.config, trial_id)
        resources.track(self, "trial-recorder", str(self.path))
        self._thread = threading.Thread(target=self._run, name=f"recorder-{trial_id or 'trial'}",
                                        daemon=True)
        self._thread.start()

    # -- what was written ------------------------------------------------------------------
    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return self._file.counts if self._file is not None else self._stats["counts"]

    @property
    def capped(self) -> bool:
        """The file reached ``max_bytes`` and stopped (see the module doc)."""
        return self._file.capped if self._file is not None else bool(self._stats["capped"])

    @property
    def failed(self) -> str:
        """Why writing stopped on an error ("" while it writes)."""
        return self._file.failed if self._file is not None else str(self._stats["failed"])

    @property
    def flushes(self) -> int:
        """How many times the file has been flushed."""
        return self._file.flushes if self._file is not None else int(self._stats["flushes"])

    # -- TrialObserver: the producers' side (append only) ----------------------------------
    def plan(self, plan: PourPlan, t_ns: int) -> None:
        self._q.append((_PLAN, plan, t_ns))

    def command(self, t_ns: int, names: Sequence[str], q_rad: Sequence[float],
                qd_rad_s: Sequence[float]) -> None:
        self._q.append((_CMD, t_ns, names, q_rad, qd_rad_s))

    def joint_state(self, state: JointState) -> None:
        self._q.append((_STATE, state))

    def scale(self, reading: WeightReading) -> None:
        self._q.append((_SCALE, reading))

    def turntable(self, state: TurntableState) -> None:
        self._q.append((_TABLE, state))

    def event(self, t_ns: int, name: str, message: str, level: str = "info") -> None:
        self._q.append((_EVENT, t_ns, name, message, level))

    def finish(self, outcome: TrialOutcome) -> None:
        self.finished = True
        self._q.append((_FINISH, outcome))

    # -- the writer thread -----------------------------------------------------------------
    def _run(self) -> None:
        flush_s = float(self.config.flush_s)
        while not self._stop.is_set():
            self._wake.wait(flush_s)
            self._wake.clear()
            self._drain_and_flush()
        self._drain_and_flush()
        with self._flushed:
            self._served = self._requested
            self._flushed.notify_all()

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Have the writer write and flush what is queued now, and wait for it (at most
        ``timeout_s`` wall seconds): True once flushed (at once when disabled or
        closed)."""
        if not self.enabled or self.closed or self._thread is None:
            return True
        with self._flushed:
            self._requested += 1
            req = self._requested
            self._wake.set()
            return self._flushed.wait_for(lambda: self._served >= req, timeout_s)

    def _drain_and_flush(self) -> None:
        # Every flush() request made before this point had its messages queued before
        # it: this pass writes them (a later request waits for the next pass).
        with self._flushed:
            requested = self._requested
        c0 = time.thread_time()
        q = self._q
        batch: list[tuple[Any, ...]] = []
        pop, append, trial_id = q.popleft, batch.append, self.trial_id
        try:
            while True:
                item = pop()
                append(item if item[0] not in (_PLAN, _FINISH) else wire_item(item, trial_id))
        except IndexError:
            pass
        try:
            if self._file is not None:
                self._file.write(batch, slice_items=_SLICE)
            elif self._process is not None and not self._stats["failed"]:
                try:
                    self._stats = self._process.write(self._rid, batch)
                except RecordingError as exc:
                    self._stats["failed"] = str(exc)
                    log.error("recording %s: writing stopped: %s", self.path, exc)
        finally:
            self.cpu_s += time.thread_time() - c0
            with self._flushed:
                self._served = requested
                self._flushed.notify_all()

    # -- life ----------------------------------------------------------------------------
    def close(self) -> None:
        """Write what is queued, finish the file (summary, footer) and close it;
        idempotent."""
        if self.closed:
            return
        self.closed = True
        if not self.enabled:
            return
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join()
        try:
            if self._file is not None:
                self._file.finish()
            elif self._process is not None:
                try:
                    self._stats = self._process.close_file(self._rid)
                except RecordingError as exc:
                    self._stats["failed"] = str(exc)
                    log.error("recording %s: cannot finish the file: %s", self.path, exc)
                self.cpu_s += float(self._stats.get("cpu_s", 0.0))
        finally:
            resources.untrack(self)
        log.debug("recording %s closed: %s", self.path,
                  {t: n for t, n in self.counts.items() if n})

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
