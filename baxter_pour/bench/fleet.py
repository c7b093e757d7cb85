"""A fleet of cells on this host, as separate processes: ``baxter-pour router`` and one
``baxter-pour cell --sim`` per cell, on free loopback ports (for the end-to-end tests and
``bench campaign --cells``).

::

    with LocalFleet(2, workdir=tmp) as fleet:       # router + cells sim1, sim2
        fleet.router_endpoint                       # tcp/127.0.0.1:<port>
        fleet.client_arguments()                    # ["--router", endpoint]
        fleet.kill("sim2")                          # SIGKILL, as a cell that dies
        fleet.start_cell("sim3")                    # one that joins

Each process's stdout is read by a thread of its own (into the process's log file,
``<workdir>/<name>.out``, and a queue the fleet waits on for the ready line: ``router
listening on ...``, ``cell NAME (simulated) serving ...``); stderr goes to
``<workdir>/<name>.err``. A process that exits before its ready line, or does not print
it within ``start_timeout_s``, is a :class:`FleetError` with the last lines of its
stderr. Closing the fleet (or leaving the ``with``) stops every process still running:
SIGTERM (cells and the router stop cleanly on it), SIGKILL after ``stop_timeout_s``;
every pipe is closed and every reader thread joined.

Without a router (``router=False``) each cell listens on its own loopback port as a peer
and a client connects to all of them (``client_arguments()``: ``--connect`` each); a
cell restarted there (same port) is reached by the sessions opened after it, while through
a router every client sees it join.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Self

from baxter_pour.errors import BaxterPourError
from drivers import resources
from drivers.link.session import SessionConfig, free_port, loopback_endpoint

log = logging.getLogger(__name__)

__all__ = ["FleetError", "FleetProcess", "LocalFleet", "cell_names", "cpu_seconds"]

#: The router's ready line starts so (``baxter-pour router``).
ROUTER_READY = "router listening on"
#: How long a process may take to print its ready line, seconds (a cell imports MuJoCo
#: and builds its sim first: a few seconds, more on a loaded 2-core machine).
START_TIMEOUT_S = 90.0
#: How long a process may take to stop after SIGTERM before it is killed, seconds.
STOP_TIMEOUT_S = 20.0
#: How long a process whose stdout closed may take to exit, seconds.
_EXIT_AFTER_EOF_S = 10.0
#: Lines of a failed process's stderr its FleetError quotes.
_TAIL_LINES = 15
#: The repository root: children import this checkout's packages.
_ROOT = Path(__file__).resolve().parents[2]


class FleetError(BaxterPourError):
    """A fleet process would not start, or the fleet was used wrongly."""


def cell_names(cells: int | Sequence[str]) -> list[str]:
    """``sim1 .. simN`` for a count, else the names given (at least one, no repeats)."""
    names = [f"sim{k}" for k in range(1, cells + 1)] if isinstance(cells, int) \
        else list(cells)
    if not names:
        raise FleetError(f"a fleet needs at least one cell, got {cells!r}")
    if len(set(names)) != len(names):
        raise FleetError(f"cell names repeat: {names}")
    return names


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class FleetProcess:
    """One process of the fleet: its name (``router`` or the cell's), argv, log files and,
    once started, the Popen and the thread reading its stdout."""

    name: str
    argv: list[str]
    out_path: Path
    err_path: Path
    ready: str
    proc: subprocess.Popen[str] | None = None
    reader: threading.Thread | None = None
    lines: queue.Queue[str | None] = field(default_factory=queue.Queue)
    seen: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, env: dict[str, str], cwd: Path) -> None:
        err: IO[str]
        with self.err_path.open("a", encoding="utf-8") as err:
            self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=err,
                                         stdin=subprocess.DEVNULL, text=True, env=env,
                                         cwd=cwd, bufsize=1)
        self.lines = queue.Queue()
        self.seen = []
        self.reader = threading.Thread(target=self._read, name=f"fleet-{self.name}-stdout",
                                       daemon=True)
        self.reader.start()
        log.info("fleet: started %s (pid %d): %s", self.name, self.proc.pid,
                 " ".join(self.argv[1:]))

    def _read(self) -> None:
        proc = self.proc
        assert proc is not None
        assert proc.stdout is not None
        with self.out_path.open("a", encoding="utf-8") as out:
            for line in proc.stdout:
                out.write(line)
                out.flush()
                self.lines.put(line.rstrip("\n"))
        self.lines.put(None)  # the pipe closed: the process exited

    def wait_ready(self, timeout_s: float) -> str:
        """The ready line, once printed; FleetError if the process exits first or the
        timeout passes."""
        deadline = time.monotonic() + timeout_s
        eof = False
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                eof = True
                break
            self.seen.append(line)
            if line.startswith(self.ready):
                log.info("fleet: %s ready: %s", self.name, line)
                return line
        rc = None
        if self.proc is not None and eof:  # its stdout closed: it is exiting
            with contextlib.suppress(subprocess.TimeoutExpired):
                rc = self.proc.wait(timeout=_EXIT_AFTER_EOF_S)
        what = (f"exited with code {rc}" if rc is not None
                else f"did not print {self.ready!r} within {timeout_s:g} s")
        raise FleetError(f"fleet process {self.name} (pid {self.pid}) {what}; "
                         f"last stderr lines ({self.err_path}):\n{self.stderr_tail()}")

    def stderr_tail(self, n: int = _TAIL_LINES) -> str:
        try:
            with self.err_path.open(encoding="utf-8", errors="replace") as f:
                return "".join(deque(f, maxlen=n)).rstrip() or "(empty)"
        except OSError as exc:
            return f"(unreadable: {exc})"

    def signal(self, sig: signal.Signals) -> None:
        if self.running:
            assert self.proc is not None
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def reap(self, timeout_s: float) -> int | None:
        """Wait for the process (SIGKILL after ``timeout_s``), join its reader, close its
        pipe; the exit code (None if it never started)."""
        proc = self.proc
        if proc is None:
            return None
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("fleet: %s (pid %d) did not stop within %g s: killing it",
                        self.name, proc.pid, timeout_s)
            proc.kill()
            proc.wait()
        if self.reader is not None:
            self.reader.join()
            self.reader = None
        if proc.stdout is not None:
            proc.stdout.close()
        return proc.returncode


class LocalFleet:
    """A router and simulated cells as processes on this host (see the module doc).

    ``cells``: a count (``sim1 .. simN``) or the names. ``record``: whether the cells
    record MCAP files (default not: ``--no-record``). ``cell_arguments``: more arguments
    for every ``cell --sim`` (e.g. ``["--stream-rate-hz", "10"]``). ``start=False``: start
    only the router (cells by :meth:`start_cell`).
    """

    def __init__(self, cells: int | Sequence[str], *, router: bool = True, workdir: Path,
                 record: bool = False, seed: int = 0, cell_arguments: Sequence[str] = (),
                 start: bool = True, start_timeout_s: float = START_TIMEOUT_S,
                 stop_timeout_s: float = STOP_TIMEOUT_S) -> None:
        self.names = cell_names(cells)
        self.router = router
        self.workdir = Path(workdir)
        self.record = record
        self.seed = seed
        self.cell_arguments = list(cell_arguments)
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._start_cells = start
        self._env = _child_env()
        self._lock = threading.Lock()
        self._router: FleetProcess | None = None
        self._cells: dict[str, FleetProcess] = {}
        self._cell_endpoints: dict[str, str] = {}
        self.router_endpoint: str | None = None

    # -- lifecycle -----------------------------------------------------------------------
    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> Self:
        """Start the router (if any), then every cell, each waited for."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        resources.track(self, "local-fleet", f"{len(self.names)} cell(s) in {self.workdir}")
        try:
            if self.router:
                self.router_endpoint = loopback_endpoint(free_port())
                self._router = self._process(
                    "router", ["router", "--listen", self.router_endpoint], ROUTER_READY)
                self._router.start(self._env, self.workdir)
                self._router.wait_ready(self.start_timeout_s)
            if self._start_cells:
                for name in self.names:
                    self._launch_cell(name)
                for name in self.names:
                    self._cells[name].wait_ready(self.start_timeout_s)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Stop every process still running: SIGTERM, SIGKILL after ``stop_timeout_s``;
        cells first, the router last."""
        with self._lock:
            cells, self._cells = list(self._cells.values()), {}
            router, self._router = self._router, None
        for group in (cells, [router] if router is not None else []):
            for p in group:
                p.signal(signal.SIGTERM)
            for p in group:
                rc = p.reap(self.stop_timeout_s)
                log.info("fleet: %s stopped (exit code %s)", p.name, rc)
        resources.untrack(self)

    # -- cells ---------------------------------------------------------------------------
    def _process(self, name: str, words: list[str], ready: str) -> FleetProcess:
        return FleetProcess(name, [sys.executable, "-m", "baxter_pour", *words],
                            self.workdir / f"{name}.out", self.workdir / f"{name}.err",
                            ready)

    def _cell_words(self, name: str) -> list[str]:
        words = ["cell", "--sim", "--cell", name, "--seed", str(self.seed)]
        if self.router_endpoint is not None:
            words += ["--router", self.router_endpoint]
        else:
            endpoint = self._cell_endpoints.setdefault(name, loopback_endpoint(free_port()))
            words += ["--listen", endpoint]
        if not self.record:
            words.append("--no-record")
        return words + self.cell_arguments

    def _launch_cell(self, name: str) -> FleetProcess:
        with self._lock:
            old = self._cells.get(name)
            if old is not None and old.running:
                raise FleetError(f"cell {name} is already running (pid {old.pid})")
        if old is not None:
            old.reap(0.0)
        p = self._process(name, self._cell_words(name), f"cell {name} (simulated) serving")
        with self._lock:
            self._cells[name] = p
        p.start(self._env, self.workdir)
        return p

    def start_cell(self, name: str) -> str:
        """Start cell ``name`` (new, or one killed before) and wait for it to serve; its
        ready line."""
        p = self._launch_cell(name)
        if name not in self.names:
            self.names.append(name)
        return p.wait_ready(self.start_timeout_s)

    def kill(self, name: str) -> int | None:
        """SIGKILL cell ``name`` (or ``"router"``), as a process that dies, and reap it;
        its exit code."""
        p = self.process(name)
        p.signal(signal.SIGKILL)
        rc = p.reap(self.stop_timeout_s)
        log.info("fleet: killed %s (exit code %s)", name, rc)
        return rc

    def process(self, name: str) -> FleetProcess:
        """The fleet process of cell ``name`` (or ``"router"``)."""
        with self._lock:
            p = self._router if name == "router" else self._cells.get(name)
        if p is None:
            raise FleetError(f"no fleet process {name!r} (cells: {', '.join(self.names)})")
        return p

    def cpu_s(self, name: str) -> float | None:
        """CPU seconds process ``name`` (a cell or ``"router"``) used so far
        (:func:`cpu_seconds`)."""
        return cpu_seconds(self.process(name).pid)

    def running(self) -> list[str]:
        """The cells whose process runs now, in start order."""
        with self._lock:
            return [n for n, p in self._cells.items() if p.running]

    # -- how a client reaches the fleet --------------------------------------------------
    @property
    def endpoints(self) -> tuple[str, ...]:
        """What a client connects to: the router, else every cell's listen endpoint."""
        if self.router_endpoint is not None:
            return (self.router_endpoint,)
        return tuple(self._cell_endpoints[n] for n in self.names if n in self._cell_endpoints)

    def client_arguments(self) -> list[str]:
        """A command's session options to reach the fleet: ``--router E`` or
        ``--connect E`` for each endpoint."""
        flag = "--router" if self.router_endpoint is not None else "--connect"
        return [w for ep in self.endpoints for w in (flag, ep)]

    def client_config(self) -> SessionConfig:
        """An in-process client session's config: client mode to the router (listening on
        nothing), else a peer on a free loopback port connecting to every cell."""
        if self.router_endpoint is not None:
            return SessionConfig(mode="client", listen=(), connect=self.endpoints)
        return SessionConfig(listen=(loopback_endpoint(free_port()),),
                             connect=self.endpoints)


def cpu_seconds(pid: int | None) -> float | None:
    """User + system CPU time of process ``pid`` so far, seconds (Linux's
    ``/proc/<pid>/stat``); None where it cannot be read (no such process, not Linux)."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
