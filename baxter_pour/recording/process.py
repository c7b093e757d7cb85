"""The writer process: recordings encoded and written beside the trial, not in its process.

A simulated trial runs as fast as its physics, all in one Python process; a writer thread
beside it would take the GIL for its JSON encoding and ``mcap`` record packing (about
40 ms of a 0.7 s trial, measured: :mod:`~baxter_pour.recording.writer`). A
:class:`WriterProcess` moves that work to a child process (``python -m
baxter_pour.recording.process``), on the other core: a :class:`~baxter_pour.recording.
writer.TrialRecorder` given one only pickles its batch of items once per ``flush_s`` and
writes it down a pipe; the child owns the :class:`~baxter_pour.recording.writer.McapFile`
objects, writes each batch as one chunk and flushes it to the OS.

The pipe's frames: a 4-byte little-endian length, then a pickle (protocol 5) of a tuple
``(op, request_id, file_id, *args)``; the child answers ``open``, ``flush`` and
``close`` (and every ``write``, with the file's counts, unasked) with ``(request_id,
error or "", stats)``. When this process dies (a SIGKILL mid-pour), the child reads the end
of its pipe, closes every open file as it is — every batch it received flushed, no footer,
so the recording reads as cut — and exits. One writer process serves any number of
recorders (one per trial) of one cell controller, which starts it once and closes it
with itself.
"""

from __future__ import annotations

import logging
import os
import pickle
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, Self

from baxter_pour.errors import RecordingError
from drivers import resources

log = logging.getLogger(__name__)

__all__ = ["WriterProcess"]

_HEADER = struct.Struct("<I")
#: How long a request (open, flush, close) waits for the child's answer, s.
_REQUEST_TIMEOUT_S = 30.0
#: How long closing waits for the child to exit after its pipe closed, s.
_EXIT_TIMEOUT_S = 10.0


def _write_frame(stream: IO[bytes], obj: object) -> None:
    data = pickle.dumps(obj, protocol=5)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_frame(stream: IO[bytes]) -> Any:
    """The next frame's object; None at the end of the stream (a cut frame too)."""
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        return None
    (n,) = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        return None
    return pickle.loads(data)


class WriterProcess:
    """A child process writing recordings (see the module doc): ``start()``, then
    :class:`~baxter_pour.recording.writer.TrialRecorder` ``(..., process=this)``, then
    ``close()`` (a context manager too). Nothing runs until :meth:`start`."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None
        self._reader: threading.Thread | None = None
        self._send_lock = threading.Lock()
        self._cv = threading.Condition()
        self._replies: dict[int, tuple[str, dict[str, Any]]] = {}
        self._stats: dict[int, dict[str, Any]] = {}
        self._next = 0
        self._gone = ""

    def start(self) -> Self:
        """Start the child (``sys.executable -m baxter_pour.recording.process``);
        :class:`RecordingError` if it cannot start."""
        if self._proc is not None:
            return self
        env = dict(os.environ)
        # The child imports this package from where this process does (a checkout run
        # with PYTHONPATH, an installed package alike).
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                    else "")
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "baxter_pour.recording.process"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        except OSError as exc:
            raise RecordingError(f"cannot start the recordings' writer process: {exc}"
                                 ) from None
        resources.track(self, "recording-writer-process", f"pid {self._proc.pid}")
        self._reader = threading.Thread(target=self._read, name="recording-writer-replies",
                                        daemon=True)
        self._reader.start()
        log.debug("recordings' writer process started (pid %d)", self._proc.pid)
        return self

    # -- the requests ------------------------------------------------------------------
    def _send(self, *msg: object) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None or self._gone:
            raise RecordingError("the recordings' writer process is not running"
                                 + (f" ({self._gone})" if self._gone else ""))
        try:
            with self._send_lock:
                _write_frame(proc.stdin, msg)
        except (OSError, ValueError) as exc:
            raise RecordingError(f"the recordings' writer process is gone: {exc}") from None

    def _ask(self, op: str, fid: int, *args: object) -> dict[str, Any]:
        with self._cv:
            self._next += 1
            req = self._next
        self._send(op, req, fid, *args)
        with self._cv:
            if not self._cv.wait_for(lambda: req in self._replies or bool(self._gone),
                                     _REQUEST_TIMEOUT_S):
                raise RecordingError(f"the recordings' writer process did not answer {op} "
                                     f"within {_REQUEST_TIMEOUT_S} s")
            if req not in self._replies:
                raise RecordingError(f"the recordings' writer process is gone ({self._gone})")
            error, stats = self._replies.pop(req)
        if error:
            raise RecordingError(error)
        return stats

    def open_file(self, path: Path, config: Any, trial_id: str) -> int:
        """Open ``path`` in the child (its header, schemas, channels written); the file's
        id. :class:`RecordingError` (the child's message, naming the path) if it cannot."""
        with self._cv:
            self._next += 1
            fid = self._next
        self._ask("open", fid, str(path), config, trial_id)
        return fid

    def write(self, fid: int, batch: Sequence[tuple[Any, ...]]) -> dict[str, Any]:
        """Hand the child one batch of items for file ``fid`` (it writes and flushes them
        as one chunk); does not wait. The file's stats as last reported."""
        self._send("write", 0, fid, list(batch))
        with self._cv:
            return dict(self._stats.get(fid, {"counts": {}, "capped": False, "failed": "",
                                              "flushes": 0}))

    def close_file(self, fid: int) -> dict[str, Any]:
        """Finish file ``fid`` (after every batch sent before) and wait for it: its stats."""
        stats = self._ask("close", fid)
        with self._cv:
            self._stats.pop(fid, None)
        return stats

    def _read(self) -> None:
        proc = self._proc
        assert proc is not None
        assert proc.stdout is not None
        while True:
            try:
                reply = _read_frame(proc.stdout)
            except (OSError, pickle.UnpicklingError, EOFError) as exc:
                reply = None
                log.error("recordings' writer process: unreadable reply: %s", exc)
            with self._cv:
                if reply is None:
                    self._gone = self._gone or "its pipe closed"
                    self._cv.notify_all()
                    return
                req, fid, error, stats = reply
                self._stats[fid] = stats
                if req:
                    self._replies[req] = (error, stats)
                self._cv.notify_all()

    # -- life ----------------------------------------------------------------------------
    def close(self) -> None:
        """Close the child's pipe (it finishes nothing more: a file still open is closed as
        it is) and wait for it to exit; idempotent."""
        proc = self._proc
        if proc is None:
            return
        self._proc = None
        try:
            if proc.stdin is not None:
                with self._send_lock:
                    proc.stdin.close()
            try:
                proc.wait(_EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.error("recordings' writer process (pid %d) did not exit; killed", proc.pid)
                proc.kill()
                proc.wait()
            if self._reader is not None:
                self._reader.join()
            if proc.stdout is not None:
                proc.stdout.close()
        finally:
            resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- the child -------------------------------------------------------------------------------
def _serve(stdin: IO[bytes], stdout: IO[bytes]) -> None:
    """The child's loop: frames in, files written, answers out (see the module doc)."""
    from baxter_pour.recording.writer import McapFile

    files: dict[int, McapFile] = {}
    cpu: dict[int, float] = {}

    def answer(req: int, fid: int, error: str, stats: dict[str, Any]) -> None:
        _write_frame(stdout, (req, fid, error, stats))

    while True:
        msg = _read_frame(stdin)
        if msg is None:  # the parent closed its pipe or died: close every file as it is
            for f in files.values():
                f.abandon()
            if files:
                log.warning("recordings' writer process: its parent went away with %d "
                            "recording(s) open; closed as they are (they read as cut)",
                            len(files))
            return
        op, req, fid, *args = msg
        c0 = time.thread_time()
        if op == "open":
            path, config, trial_id = args
            try:
                files[fid] = McapFile(path, config, trial_id)
                cpu[fid] = 0.0
            except RecordingError as exc:
                answer(req, fid, str(exc), {})
                continue
            answer(req, fid, "", files[fid].stats())
        elif op == "write":
            if fid not in files:  # its open failed (answered then)
                continue
            files[fid].write(args[0])
            answer(0, fid, "", files[fid].stats())
        elif op == "close":
            if fid not in files:
                answer(req, fid, f"no open recording {fid}", {})
                continue
            f = files.pop(fid)
            f.finish()
            cpu[fid] += time.thread_time() - c0
            answer(req, fid, "", {**f.stats(), "cpu_s": cpu.pop(fid)})
            continue
        if fid in cpu:
            cpu[fid] += time.thread_time() - c0


def main() -> int:
    logging.basicConfig(level=logging.WARNING,
                        format="%(levelname)s recording-writer: %(message)s")
    # The frames go out on a copy of stdout; stdout itself becomes stderr, so that nothing
    # printed in this process (a library's warning) can break a frame.
    frames = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    with frames:
        _serve(sys.stdin.buffer, frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
