"""What a zenoh-bridge-ros1 says about itself: its discovery beacons.

Facts from eclipse-zenoh/zenoh-plugin-ros1 (``ros_to_zenoh_bridge/discovery.rs``,
``aloha_declaration.rs``, ``aloha_subscription.rs``, ``ros1_to_zenoh_bridge_impl.rs``; the
same in 0.11.0, 1.0.0-rc.1 and main):

- key ``ros1_discovery_info/<discovery ns>/<class>/<hex type>/<md5>/<bridge ns>/<topic>``
  (``discovery_format``), the discovery namespace always ``*``; class ``pub`` (a ROS
  publisher the bridge forwards into Zenoh: ``robot/state``, ``robot/joint_states``) or
  ``sub`` (a ROS subscriber it feeds from Zenoh: ``robot/limb/left/joint_command``, ...),
  ``srv``/``cl`` for services; the md5 is the one the ROS node itself declared, so it tells
  the robot's message version;
- the bridge namespace is ``*`` on released bridges, whose data keys have no namespace
  (:class:`~drivers.baxter.ros1.BridgeFormat` LEGACY), and the ``--bridge_namespace`` of a
  main-branch bridge (NAMESPACED; ``*`` by default there too);
- empty payload, one beacon per resource every second, best effort, background priority.

A beacon namespace other than ``*`` can only come from a NAMESPACED bridge. Behind ``*`` both
formats are possible: :func:`discover_bridge` then looks at the key of one data sample the
bridge publishes (``<hex>/<md5>/<topic>`` or ``<hex>/<md5>/*/<topic>``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from drivers.baxter.ros1 import ASSEMBLY_STATE, BridgeFormat, resolve
from drivers.errors import ArmError
from drivers.link.session import LinkSession

__all__ = [
    "BEACON_PERIOD_S",
    "DISCOVERY_KEY_EXPR",
    "BridgeFormat",
    "BridgeInfo",
    "BridgeNotFound",
    "discover_bridge",
]

logger = logging.getLogger(__name__)

DISCOVERY_PREFIX = "ros1_discovery_info"
DISCOVERY_KEY_EXPR = f"{DISCOVERY_PREFIX}/**"
BEACON_PERIOD_S = 1.0
"""The bridge's beacon period (``AlohaDeclaration::new(..., Duration::from_secs(1))``)."""
PUBLISHER_CLASS = "pub"
SUBSCRIBER_CLASS = "sub"
WILDCARD_NAMESPACE = "*"
ROBOT_STATE_TOPIC = "robot/state"
PROBE_MIN_S = 0.5
"""Behind ``*``, wait at least this long for a data sample that tells the key format."""


class BridgeNotFound(ArmError):
    """No zenoh-bridge-ros1 discovery beacon arrived in time."""


@dataclass(frozen=True)
class BridgeInfo:
    """One bridge as its beacons (and, behind ``*``, one data key) describe it.

    ``namespace``: the bridge namespace of a NAMESPACED bridge (may be ``*``), None for a
    LEGACY one. ``topics``: topic (no leading ``/``) → (ROS type name, md5) of everything
    the bridge publishes (``publishers``) or subscribes (``subscribers``)."""

    format: BridgeFormat
    namespace: str | None
    topics: Mapping[str, tuple[str, str]]
    publishers: frozenset[str] = field(default_factory=frozenset)
    subscribers: frozenset[str] = field(default_factory=frozenset)

    def md5(self, topic: str) -> str | None:
        entry = self.topics.get(topic.strip("/"))
        return None if entry is None else entry[1]

    def rsdk(self) -> str | None:
        """The robot's software release as its ``robot/state`` md5 tells (``"RSDK 1.2"``,
        ``"RSDK 1.0/1.1"``); None if the bridge does not bridge it;
        :class:`~drivers.baxter.ros1.UnknownMd5` (both sums) if no vendored one matches."""
        md5 = self.md5(ROBOT_STATE_TOPIC)
        return None if md5 is None else resolve(ASSEMBLY_STATE, md5, ROBOT_STATE_TOPIC).release

    def describe(self) -> str:
        where = "" if self.namespace is None else f" namespace {self.namespace!r}"
        return (f"{self.format.value} bridge{where} ({self.format.layout}), "
                f"{len(self.publishers)} published and {len(self.subscribers)} subscribed "
                f"topic(s)")


@dataclass(frozen=True)
class _Beacon:
    kind: str
    type_name: str
    md5: str
    namespace: str
    topic: str


def _parse(key: str) -> _Beacon | None:
    parts = key.split("/", 6)
    if len(parts) != 7 or parts[0] != DISCOVERY_PREFIX:
        return None
    _, _, kind, hex_type, md5, namespace, topic = parts
    if kind not in (PUBLISHER_CLASS, SUBSCRIBER_CLASS):
        return None  # services and clients: not used here
    try:
        type_name = bytes.fromhex(hex_type).decode()
    except ValueError:
        return None
    return _Beacon(kind, type_name, md5, namespace, topic)


class _Collector:
    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.beacons: dict[str, _Beacon] = {}
        self.first_t: float | None = None
        self.bad: set[str] = set()
        self.data_keys: list[str] = []

    def on_beacon(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        beacon = _parse(key)
        with self.cond:
            if beacon is None:
                if key not in self.bad:
                    self.bad.add(key)
                    logger.debug("ignored a discovery key that is no pub/sub beacon: %s", key)
                return
            self.beacons[key] = beacon
            if self.first_t is None:
                self.first_t = time.monotonic()
            self.cond.notify_all()

    def on_data(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.data_keys.append(str(sample.key_expr))
            self.cond.notify_all()


def discover_bridge(session: LinkSession, timeout_s: float, *, namespace: str | None = None,
                    topics: Collection[str] = ()) -> BridgeInfo:
    """The bridge whose beacons arrive on ``session`` (:class:`BridgeNotFound` if none does
    within ``timeout_s``). ``namespace``: pick the bridge of that beacon namespace when
    several answer (``*`` for released bridges); with several and no choice, an
    :class:`ArmError` names them. Beacons are gathered for one and a half beacon periods
    after the first one or, with ``namespace`` given, until every one of ``topics`` is seen.
    Two released (LEGACY) bridges on one network both say ``*`` and cannot be told apart:
    give each robot a namespaced bridge."""
    collector = _Collector()
    entities: list[Any] = [session.subscribe(DISCOVERY_KEY_EXPR, collector.on_beacon)]
    wanted = {t.strip("/") for t in topics}
    start = time.monotonic()
    try:
        with collector.cond:
            if not collector.cond.wait_for(lambda: collector.first_t is not None, timeout_s):
                message = (f"no zenoh-bridge-ros1 discovery beacon ({DISCOVERY_KEY_EXPR}) "
                           f"within {timeout_s} s: is zenoh-bridge-ros1 reachable? (running, "
                           f"reachable from this host, connected to Baxter's ROS master)")
                logger.error(message)
                raise BridgeNotFound(message)
            assert collector.first_t is not None
            end = collector.first_t + 1.5 * BEACON_PERIOD_S

            def complete() -> bool:
                # Without a namespace, another bridge may still answer: wait the window.
                seen = {b.topic for b in _select(collector.beacons.values(), namespace)}
                return namespace is not None and bool(wanted) and wanted <= seen

            collector.cond.wait_for(complete, max(0.0, end - time.monotonic()))
            beacons = list(collector.beacons.values())
        chosen = _select(beacons, namespace)
        namespaces = sorted({b.namespace for b in beacons})
        if (len(namespaces) > 1 and not chosen) or len({b.namespace for b in chosen}) > 1:
            message = (f"no single zenoh-bridge-ros1 of namespace {namespace!r} answers "
                       f"(namespaces seen: {namespaces}): set the cell's [baxter] namespace "
                       f"to the robot's")
            logger.error(message)
            raise ArmError(message)
        other = not chosen
        if other:  # one bridge answers, not in the namespace asked for: say what it is
            chosen = beacons
        fmt, bridge_ns = _format(session, collector, chosen, chosen[0].namespace,
                                 max(PROBE_MIN_S, timeout_s - (time.monotonic() - start)),
                                 entities)
        if other:
            seen = (f"a {fmt.value} bridge ({fmt.layout})" if bridge_ns is None else
                    f"a {fmt.value} bridge of namespace {bridge_ns!r}")
            message = (f"no zenoh-bridge-ros1 of namespace {namespace!r} answers: the one "
                       f"that does is {seen}")
            logger.error(message)
            raise ArmError(message)
    finally:
        for entity in entities:
            if session.is_open:
                session.undeclare(entity)
    table: dict[str, tuple[str, str]] = {}
    for b in sorted(chosen, key=lambda b: (b.topic, b.kind)):
        previous = table.setdefault(b.topic, (b.type_name, b.md5))
        if previous != (b.type_name, b.md5):
            logger.warning("topic %s is bridged as %s and as %s: using the first", b.topic,
                           previous, (b.type_name, b.md5))
    info = BridgeInfo(
        fmt, bridge_ns, table,
        frozenset(b.topic for b in chosen if b.kind == PUBLISHER_CLASS),
        frozenset(b.topic for b in chosen if b.kind == SUBSCRIBER_CLASS),
    )
    missing = sorted(wanted - set(table))
    if missing:
        logger.warning("the bridge announces none of %s (only %s)", missing, sorted(table))
    logger.info("found a %s", info.describe())
    return info


def _select(beacons: Collection[_Beacon], namespace: str | None) -> list[_Beacon]:
    return [b for b in beacons if namespace is None or b.namespace == namespace]


def _format(session: LinkSession, collector: _Collector, chosen: list[_Beacon], ns: str,
            remaining_s: float, entities: list[Any]) -> tuple[BridgeFormat, str | None]:
    """The bridge's key format: NAMESPACED behind any namespace but ``*``; behind ``*``,
    read off one data key of a topic it publishes (LEGACY if none arrives in time)."""
    if ns != WILDCARD_NAMESPACE:
        return BridgeFormat.NAMESPACED, ns
    published = {f"{b.type_name.encode().hex()}/{b.md5}": b.topic
                 for b in chosen if b.kind == PUBLISHER_CLASS}
    for prefix in published:
        entities.append(session.subscribe(f"{prefix}/**", collector.on_data))

    def classified() -> tuple[BridgeFormat, str | None] | None:
        for key in collector.data_keys:
            head, _, rest = key.partition("/")
            md5, _, rest = rest.partition("/")
            topic = published.get(f"{head}/{md5}")
            if topic is None:
                continue
            if rest == topic:
                return BridgeFormat.LEGACY, None
            first, _, after = rest.partition("/")
            if after == topic:
                return BridgeFormat.NAMESPACED, first
        return None

    with collector.cond:
        collector.cond.wait_for(lambda: classified() is not None, max(0.0, remaining_s))
        found = classified()
    if found is None:
        logger.warning("beacons say namespace '*' and no published data arrived in time to "
                       "tell the key format: assuming a released (%s) bridge",
                       BridgeFormat.LEGACY.value)
        return BridgeFormat.LEGACY, None
    return found
