"""A ``canopen.Network`` on a python-can bus its owner opened, fed by the owner or a thread.

``canopen.Network.connect()`` starts a ``can.Notifier`` thread and ``disconnect()`` shuts
the bus down; neither suits a driver that owns its receive loop (a polled driver on a
simulated clock, or a driver whose hot path is one dict look-up per frame). So this
network never starts a Notifier: every frame reaches it through :meth:`dispatch` —
frames of a routed COB-ID (:meth:`route`: the fast path, e.g. a weight PDO) go straight to
their handler, every other one to ``canopen`` (``Network.notify``: SDO answers, heartbeat
and EMCY consumers of its nodes). :meth:`poll` dispatches what waits on the bus now;
:meth:`background` runs a receive thread for a while — around a blocking SDO exchange of
a polled owner, since ``canopen``'s ``SdoClient`` (and an emulated device's
``SdoServer``) answer only when someone feeds the frames; :meth:`start_thread` runs one
until :meth:`close`.

Only one reader may receive from the bus at a time: the owner does not poll while a
thread of this network runs.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterator

import can
import canopen
from canopen.objectdictionary import ObjectDictionary

from drivers.errors import Cia301Error

__all__ = ["Cia301Network", "Handler"]

logger = logging.getLogger(__name__)

Handler = Callable[[can.Message], None]
#: How long a receive thread blocks in one ``recv`` (s): the latency of its stop.
RECV_TIMEOUT_S = 0.01
#: The most frames one :meth:`Cia301Network.poll` handles (a flood cannot hold it).
POLL_MAX_FRAMES = 10_000


class Cia301Network:
    """``canopen`` on ``bus`` without a Notifier (see the module doc). The bus stays the
    owner's: :meth:`close` stops this network's thread and detaches its nodes, never
    shuts the bus down."""

    def __init__(self, bus: can.BusABC, name: str = "cia301") -> None:
        self.bus = bus
        self.name = name
        self.network = canopen.Network(bus)
        self._routes: dict[int, Handler] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.dispatched = 0
        """Frames dispatched (routed or to canopen)."""

    # -- nodes ---------------------------------------------------------------------------
    def add_remote(self, node_id: int, od: ObjectDictionary | str) -> canopen.RemoteNode:
        """A remote node (the device as a master sees it: SDO client, NMT master)."""
        return self.network.add_node(node_id, od)

    def add_local(self, node_id: int, od: ObjectDictionary | str) -> canopen.LocalNode:
        """A local node (a device emulated here: SDO server, NMT slave, EMCY producer)."""
        return self.network.create_node(node_id, od)

    # -- routing -------------------------------------------------------------------------
    def route(self, cob_id: int, handler: Handler) -> None:
        """Frames of ``cob_id`` go to ``handler`` (the whole ``can.Message``), not to
        canopen. One handler per COB-ID."""
        if not 0 <= cob_id <= 0x7FF:
            raise Cia301Error(f"COB-ID 0x{cob_id:X} is not an 11-bit CAN id")
        if cob_id in self._routes and self._routes[cob_id] != handler:
            raise Cia301Error(f"COB-ID 0x{cob_id:X} is already routed to "
                              f"{self._routes[cob_id]!r}")
        self._routes[cob_id] = handler

    def unroute(self, cob_id: int) -> None:
        self._routes.pop(cob_id, None)

    def dispatch(self, msg: can.Message) -> bool:
        """One received frame to its route, or to canopen; False when nobody wanted it
        (no route, no canopen subscriber: a foreign frame)."""
        self.dispatched += 1
        arb = msg.arbitration_id
        handler = self._routes.get(arb)
        if handler is not None:
            handler(msg)
            return True
        if msg.is_error_frame or msg.is_extended_id or arb not in self.network.subscribers:
            return False
        self.network.notify(arb, msg.data, msg.timestamp)
        return True

    def to_canopen(self, msg: can.Message) -> None:
        """Hand a routed frame on to canopen after all (a route that only wanted some)."""
        self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def send(self, cob_id: int, data: bytes) -> None:
        """Send a standard data frame (raises ``can.CanError`` as python-can does)."""
        self.network.send_message(cob_id, data)

    # -- receiving -----------------------------------------------------------------------
    def poll(self, max_frames: int = POLL_MAX_FRAMES) -> int:
        """Dispatch the frames waiting on the bus now (no blocking), at most
        ``max_frames``; the number dispatched. Not while a thread of this network runs."""
        if self._thread is not None:
            raise Cia301Error(f"{self.name}: poll() while its receive thread runs")
        n = 0
        recv = self.bus.recv
        while n < max_frames:
            msg = recv(timeout=0.0)
            if msg is None:
                break
            self.dispatch(msg)
            n += 1
        return n

    def start_thread(self) -> None:
        """Receive and dispatch in a thread until :meth:`stop_thread` / :meth:`close`."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-rx", daemon=True)
        self._thread.start()

    def stop_thread(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout=5.0)
            if thread.is_alive():
                logger.error("%s: receive thread did not stop within 5 s", self.name)

    @contextlib.contextmanager
    def background(self) -> Iterator[None]:
        """A receive thread while the block runs (a no-op if one already runs)."""
        running = self._thread is not None
        if not running:
            self.start_thread()
        try:
            yield
        finally:
            if not running:
                self.stop_thread()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=RECV_TIMEOUT_S)
            except can.CanError as exc:
                logger.warning("%s: receive failed, retrying: %s", self.name, exc)
                self._stop.wait(RECV_TIMEOUT_S)
                continue
            if msg is None:
                continue
            try:
                self.dispatch(msg)
            except Exception:  # a handler's bug must not end the receive thread
                logger.exception("%s: handler of frame 0x%X failed", self.name,
                                 msg.arbitration_id)

    def close(self) -> None:
        """Stop the thread, stop the nodes' PDO tasks, detach the nodes; the bus stays."""
        self.stop_thread()
        for node_id in list(self.network.nodes):
            node = self.network.nodes[node_id]
            with contextlib.suppress(Exception):
                node.pdo.stop()
            del self.network[node_id]
        self._routes.clear()
