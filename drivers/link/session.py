"""Zenoh session setup from configuration, QoS classes, liveliness.

Default (embedded) profile: peer mode, listen on loopback only, multicast scouting off,
peers found through explicit ``connect`` endpoints. Lab-network profile
(:func:`lab_profile`): the same plus username/password authentication
(``transport/auth/usrpwd``, a dictionary file of ``user:password`` lines) and access
control (``access_control``) so that only the controller's identity may publish on the arm
command keys; non-loopback endpoints are allowed there.

:class:`LinkSession` is the one way the project opens a Zenoh session: a context manager
that declares the node's liveliness token, tracks itself in :mod:`drivers.resources`
and undeclares everything it declared on close.

A Zenoh configuration file (JSON5, read with ``zenoh.Config.from_file`` as Zenoh's own
tools read ``-c FILE``: :func:`load_zenoh_config`) can be the base of any session
(``SessionConfig.zenoh_config``): TLS, credentials, access control, timeouts — whatever
this module does not name. The project's own settings are applied on top of it, and a
file setting that contradicts one of them is refused (:func:`file_conflicts`) rather
than silently overridden: a file that turns multicast scouting on where this node keeps
it off, that names another mode, other credentials, or its own access control beside
``SessionConfig.access_control``. Endpoints are the exception: ``listen``/``connect``,
where given, replace the file's (the command line's and the TOML's endpoints win), and
the loopback-only check then runs on the effective config.

Modes (``SessionConfig.mode``): ``peer`` (the default: one host, nodes connect to a cell
that listens), ``client`` (connect to one or more Zenoh routers, listen on nothing:
everything goes through the router) and ``router``. A router is no node of any cell: it
is opened with :func:`open_router` (no liveliness token), tracked like a
:class:`LinkSession`. See docs/topologies.md.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import zenoh

from drivers import resources
from drivers.link import keys
from drivers.link.errors import SessionError

__all__ = [
    "AUDITED_SETTINGS",
    "COMMAND_QOS",
    "MULTICAST_SCOUTING",
    "SERVICE_QOS",
    "STATE_QOS",
    "AccessControl",
    "Credentials",
    "LinkSession",
    "Qos",
    "SessionConfig",
    "effective_settings",
    "file_authenticates",
    "file_conflicts",
    "file_endpoints",
    "file_has_credentials",
    "file_mode",
    "free_port",
    "lab_profile",
    "load_zenoh_config",
    "loopback_endpoint",
    "open_router",
    "wait_matching",
]

logger = logging.getLogger(__name__)

_LOOPBACK_HOSTS = ("127.0.0.1", "[::1]", "localhost")
#: The Zenoh settings a session is audited by (:func:`drivers.resources.record_opened`):
#: what decides whether anything it sends can leave the host.
AUDITED_SETTINGS = ("mode", "listen/endpoints", "connect/endpoints",
                    "scouting/multicast/enabled")
MULTICAST_SCOUTING = "scouting/multicast/enabled"
#: Where the usrpwd settings live in a Zenoh config.
USRPWD = "transport/auth/usrpwd"
#: Zenoh's own source location at the end of its error messages (`` at /root/...rs:12.``).
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?\s*$")
_CONFIG_DUMP = re.compile(r"Invalid configuration: \{.*\}", flags=re.S)


def load_zenoh_config(path: str | Path) -> zenoh.Config:
    """A Zenoh configuration file (JSON5), as ``zenoh.Config.from_file`` reads it; a
    missing or invalid file is a :class:`SessionError` naming it and Zenoh's reason."""
    p = Path(path)
    if not p.is_file():
        raise SessionError(f"Zenoh config {p}: no such file")
    try:
        return zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        reason = _RUST_LOCATION.sub("", str(exc)).strip()
        # Zenoh's validation error prints the whole effective config: keep the sentence.
        reason = _CONFIG_DUMP.sub("Invalid configuration (Zenoh's validation refuses a "
                                  "combination, e.g. a usrpwd user without a password)",
                                  reason)
        logger.error("Zenoh config %s refused: %s", p, reason)
        raise SessionError(f"Zenoh config {p} is not a valid Zenoh config (JSON5): "
                           f"{reason}") from None


def _json(cfg: zenoh.Config, path: str) -> Any:
    raw = cfg.get_json(path)
    return json.loads(raw) if raw else None


def _endpoint_list(value: Any) -> list[str]:
    """Endpoints as a list: Zenoh allows a list or one list per mode."""
    lists = value.values() if isinstance(value, dict) else [value or []]
    return [ep for eps in lists for ep in (eps or [])]


_DEFAULT_ENDPOINTS = {path: _endpoint_list(_json(zenoh.Config(), path))
                      for path in ("listen/endpoints", "connect/endpoints")}


def file_endpoints(cfg: zenoh.Config) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(listen, connect)`` endpoints a loaded Zenoh config names itself (empty where it
    leaves Zenoh's defaults)."""
    out = []
    for path in ("listen/endpoints", "connect/endpoints"):
        eps = _endpoint_list(_json(cfg, path))
        out.append(() if eps == _DEFAULT_ENDPOINTS[path] else tuple(eps))
    return out[0], out[1]


def file_has_credentials(cfg: zenoh.Config) -> bool:
    """Whether a loaded Zenoh config gives this node a usrpwd identity (user + password)."""
    auth = _json(cfg, USRPWD) or {}
    return bool(auth.get("user")) and bool(auth.get("password"))


def file_mode(cfg: zenoh.Config) -> str | None:
    """The mode a loaded Zenoh config sets (``peer``, ``client``, ``router``), None where
    it leaves it unset."""
    mode = _json(cfg, "mode")
    return None if mode is None else str(mode)


def file_authenticates(cfg: zenoh.Config) -> bool:
    """Whether a loaded Zenoh config makes this node authenticate whoever connects to it
    (a usrpwd ``dictionary_file``): a router's share of the lab profile."""
    auth = _json(cfg, USRPWD) or {}
    return bool(auth.get("dictionary_file"))


def _host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port[#metadata]``."""
    return endpoint.split("#", 1)[0].split("/", 1)[-1].rsplit(":", 1)[0]


def _check_loopback(listen: list[str], connect: list[str], multicast: bool,
                    mode: str) -> None:
    """The loopback-only profile's rule: nothing may reach beyond this host."""
    for ep in (*listen, *connect):
        if _host(ep) not in _LOOPBACK_HOSTS:
            raise SessionError(
                f"endpoint {ep!r} is not on loopback; use lab_profile() (or "
                "loopback_only=False) for a lab network"
            )
    if multicast:
        raise SessionError(
            "multicast scouting sends beyond loopback (224.0.0.224 on every interface); "
            "use lab_profile() (or loopback_only=False) for a lab network"
        )
    if mode != "client" and not listen:
        raise SessionError(
            f"mode {mode!r} with no listen endpoint makes Zenoh listen on every interface "
            "(tcp/[::]:0); give a loopback endpoint such as tcp/127.0.0.1:7447"
        )


@dataclass(frozen=True)
class Qos:
    """Quality of service of one publisher."""

    priority: zenoh.Priority
    congestion_control: zenoh.CongestionControl
    express: bool


#: Arm commands: no batching, highest data priority, a late command is worth nothing.
COMMAND_QOS = Qos(zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP, express=True)
#: States and readings: likewise, one notch below commands.
STATE_QOS = Qos(zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.DROP, express=True)
#: Services (trial, tare): must not be dropped.
SERVICE_QOS = Qos(zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, express=False)


@dataclass(frozen=True)
class Credentials:
    """This node's identity for ``transport/auth/usrpwd``."""

    user: str
    password: str

    def __repr__(self) -> str:  # never print the password
        return f"Credentials(user={self.user!r}, password='***')"


_ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]


@dataclass(frozen=True)
class AccessControl:
    """Access-control rules of the lab profile (Zenoh ``access_control``, default deny),
    for the node that receives arm commands (see :func:`lab_profile`).

    ``controller_users`` may do everything on ``pour/**`` (they alone may put arm
    commands, and they alone may ask for a tare: a tare under a pour would be measured as
    the pour). ``node_users`` may subscribe to everything and publish, query and serve
    everything *but* arm commands and tare requests (states, readings, trial, the cell's
    info record, turntable, their own liveliness token ``alive/<node>``, not a
    controller's ``alive/<node>/<id>``); they may serve the tare queryable (a scale node:
    its declaration and replies in, the controllers' queries out) but never query it.
    They may ask what the cell waits for between pours (``operator/status``), not move the
    arm home (``home``: controllers only, like the tare). ``operator_users`` have the node
    users' rights and may also confirm the operator step (``operator/confirm``: cup
    emptied, bottle refilled). A peer that does not authenticate cannot connect at all
    (usrpwd); one that authenticates as anything else is denied everything.

    ``bridge_ids``: the Zenoh ids of the zenoh-bridge-ros1s this node talks to (each
    bridge's fixed ``id`` in its own config). usrpwd authenticates only the side that
    connects, so the link a robot cell's controller opens to its bridge carries no user
    name and would fall to the default (deny): a rule for those ids lets through
    Baxter's bridged topics (both key formats) and the bridge's discovery beacons, and
    nothing of ``pour/**``. A zid is claimed, not proven: any user of this node's
    dictionary could claim a bridge's id, so keep the dictionary to trusted users.
    """

    controller_users: tuple[str, ...] = ("controller",)
    node_users: tuple[str, ...] = ()
    operator_users: tuple[str, ...] = ()
    bridge_ids: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for zid in self.bridge_ids:
            if not re.fullmatch(r"[1-9a-f][0-9a-f]{0,31}", zid):
                raise SessionError(f"bridge id {zid!r} is not a Zenoh id (1 to 32 lower-case "
                                   "hex digits, no leading 0), e.g. the bridge config's id")

    def to_json(self) -> dict[str, Any]:
        # alive/*, not alive/**: only a controller user may declare a controller session's
        # token alive/<node>/<id>, the one an arm binds to (drivers.arm.watchdog).
        cell_keys = ["arm/*/state", "scale/weight", "turntable/**", "trial", "info",
                     "operator/status", "alive/*"]
        tare = [f"{keys.PREFIX}/*/scale/tare"]
        rules: list[dict[str, Any]] = [
            {"id": "controller", "permission": "allow", "messages": _ALL_MESSAGES,
             "flows": ["ingress", "egress"], "key_exprs": [f"{keys.PREFIX}/**"]},
            {"id": "node-publish", "permission": "allow",
             "messages": [m for m in _ALL_MESSAGES if m != "declare_subscriber"],
             "flows": ["ingress", "egress"],
             "key_exprs": [f"{keys.PREFIX}/*/{k}" for k in cell_keys]},
            {"id": "node-subscribe", "permission": "allow", "messages": ["declare_subscriber"],
             "flows": ["ingress", "egress"], "key_exprs": [f"{keys.PREFIX}/**"]},
            # Serving the tare, not asking for one (queries reach a node only outward).
            {"id": "node-serve-tare-in", "permission": "allow",
             "messages": ["declare_queryable", "reply"], "flows": ["ingress"],
             "key_exprs": tare},
            {"id": "node-serve-tare-out", "permission": "allow",
             "messages": ["declare_queryable", "query"], "flows": ["egress"],
             "key_exprs": tare},
            {"id": "operator-confirm", "permission": "allow",
             "messages": ["query", "reply", "declare_queryable"],
             "flows": ["ingress", "egress"],
             "key_exprs": [f"{keys.PREFIX}/*/operator/confirm"]},
            # zenoh-bridge-ros1's keys: <hex type>/<md5>/[<namespace>/]<topic>, Baxter's
            # topics all under robot/ (drivers.baxter.ros1), and its discovery beacons.
            {"id": "bridge", "permission": "allow", "messages": _ALL_MESSAGES,
             "flows": ["ingress", "egress"],
             "key_exprs": ["*/*/robot/**", "*/*/*/robot/**", "ros1_discovery_info/**"]},
        ]
        subjects: list[dict[str, Any]] = [
            {"id": "controllers", "usernames": list(self.controller_users)}
        ]
        policies: list[dict[str, Any]] = [{"rules": ["controller"], "subjects": ["controllers"]}]
        node_rules = ["node-publish", "node-subscribe", "node-serve-tare-in",
                      "node-serve-tare-out"]
        if self.node_users:
            subjects.append({"id": "nodes", "usernames": list(self.node_users)})
            policies.append({"rules": node_rules, "subjects": ["nodes"]})
        if self.bridge_ids:
            subjects.append({"id": "bridges", "zids": list(self.bridge_ids)})
            policies.append({"rules": ["bridge"], "subjects": ["bridges"]})
        if self.operator_users:
            subjects.append({"id": "operators", "usernames": list(self.operator_users)})
            policies.append({"rules": [*node_rules, "operator-confirm"],
                             "subjects": ["operators"]})
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class SessionConfig:
    """How to open a node's Zenoh session.

    ``listen``/``connect``: Zenoh endpoints (``tcp/127.0.0.1:7447``). With
    ``loopback_only`` (the default) every endpoint must be on the loopback interface, a
    peer must name one to listen on, and multicast scouting stays off — also as set
    through ``extra`` (checked on the effective Zenoh config).
    ``credentials`` + ``dictionary_file`` (the ``user:password`` lines this node accepts
    from its peers) turn on usrpwd authentication; ``access_control`` adds ACL rules.
    ``extra`` is merged last: Zenoh config paths (``"transport/unicast/lowlatency"``) to
    JSON values, for what this dataclass does not name.
    ``zenoh_config``: a Zenoh configuration file (JSON5) the session starts from; every
    setting above is applied on top, a contradicting file setting is refused (see the
    module doc and :func:`file_conflicts`).
    """

    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    multicast_scouting: bool = False
    loopback_only: bool = True
    credentials: Credentials | None = None
    dictionary_file: Path | None = None
    access_control: AccessControl | None = None
    realtime_queue_batches: int = 16
    """Depth of the tx queue of the REAL_TIME priority (arm commands); Zenoh's default 2
    drops commands when the sender catches up after a scheduling stall (measured with
    ``baxter-pour bench link`` at 1 kHz). Commands still drop on real congestion."""
    extra: dict[str, Any] = field(default_factory=dict)
    zenoh_config: Path | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise SessionError(f"mode {self.mode!r} is not peer, client or router")
        if self.loopback_only and self.zenoh_config is None:  # else on the effective config
            _check_loopback(list(self.listen), list(self.connect), self.multicast_scouting,
                            self.mode)
        if self.access_control is not None and self.dictionary_file is None:
            raise SessionError(
                "access_control needs a usrpwd dictionary_file to identify connecting peers"
            )
        if self.zenoh_config is not None:
            self.to_zenoh()  # the file's errors and conflicts now, not at open()

    def to_zenoh(self) -> zenoh.Config:
        """The equivalent :class:`zenoh.Config` (on top of ``zenoh_config`` if set)."""
        if self.zenoh_config is None:
            cfg = zenoh.Config()
        else:
            cfg = load_zenoh_config(self.zenoh_config)
            conflicts = file_conflicts(cfg, self)
            if conflicts:
                logger.error("Zenoh config %s refused: %s", self.zenoh_config,
                             "; ".join(conflicts))
                raise SessionError(f"Zenoh config {self.zenoh_config}: "
                                   + "; ".join(conflicts))
        entries: dict[str, Any] = {
            "mode": self.mode,
            "scouting/multicast/enabled": self.multicast_scouting,
            "transport/link/tx/queue/size/real_time": self.realtime_queue_batches,
        }
        # Endpoints given replace the file's; where none are given, the file's stand
        # (but a client listens on nothing, whatever its file says).
        for path, eps in (("listen/endpoints", self.listen), ("connect/endpoints", self.connect)):
            if (eps or self.zenoh_config is None
                    or (path == "listen/endpoints" and self.mode == "client")):
                entries[path] = list(eps)
        # Field by field: a file's other usrpwd fields stay (e.g. its dictionary_file).
        if self.credentials is not None:
            entries[f"{USRPWD}/user"] = self.credentials.user
            entries[f"{USRPWD}/password"] = self.credentials.password
        if self.dictionary_file is not None:
            entries[f"{USRPWD}/dictionary_file"] = str(Path(self.dictionary_file).resolve())
        if self.access_control is not None:
            entries["access_control"] = self.access_control.to_json()
        entries.update(self.extra)
        for path, value in entries.items():
            try:
                cfg.insert_json5(path, json.dumps(value))
            except zenoh.ZError as exc:
                raise SessionError(f"zenoh rejects config {path}={value!r}: {exc}") from None
        if self.loopback_only and (self.extra or self.zenoh_config is not None):
            eff = effective_settings(cfg)
            _check_loopback(eff["listen/endpoints"], eff["connect/endpoints"],
                            bool(eff[MULTICAST_SCOUTING]), str(eff["mode"]))
        return cfg


def effective_settings(cfg: zenoh.Config) -> dict[str, Any]:
    """The :data:`AUDITED_SETTINGS` of a Zenoh config, decoded from its JSON."""
    out: dict[str, Any] = {}
    for path in AUDITED_SETTINGS:
        value = _json(cfg, path)
        if path.endswith("/endpoints"):  # a list, or per mode {"peer": [...], ...}
            value = _endpoint_list(value)
        out[path] = value
    return out


def file_conflicts(cfg: zenoh.Config, config: SessionConfig) -> list[str]:
    """What a loaded Zenoh config file sets against ``config``'s own settings, one
    sentence each saying what to change (empty: none). Settings the file leaves unset
    (``null`` in Zenoh's config) never conflict."""
    out: list[str] = []
    mode = _json(cfg, "mode")
    if mode is not None and mode != config.mode:
        out.append(f"it sets mode {mode!r} but this node runs as {config.mode!r}: remove "
                   "mode from the file")
    multicast = _json(cfg, MULTICAST_SCOUTING)
    if multicast is not None and bool(multicast) != config.multicast_scouting:
        where = ("a loopback-only profile (multicast reaches every interface)"
                 if config.loopback_only else "this node's profile")
        out.append(f"it sets {MULTICAST_SCOUTING} = {json.dumps(multicast)} but "
                   f"{where} keeps it {json.dumps(config.multicast_scouting)}: remove it "
                   "from the file (peers are found through explicit connect endpoints)")
    auth = _json(cfg, USRPWD) or {}
    if config.credentials is not None:
        for name, ours in (("user", config.credentials.user),
                           ("password", config.credentials.password)):
            if auth.get(name) not in (None, ours):
                shown = auth[name] if name == "user" else "***"
                out.append(f"it sets {USRPWD}/{name} = {shown!r} but the session's "
                           f"credentials say {ours if name == 'user' else '***'!r}: give "
                           "the credentials in one place")
    if config.dictionary_file is not None and auth.get("dictionary_file") not in (
            None, str(Path(config.dictionary_file).resolve())):
        out.append(f"it sets {USRPWD}/dictionary_file = {auth['dictionary_file']!r} but "
                   f"the session's is {str(config.dictionary_file)!r}: give it in one place")
    acl = _json(cfg, "access_control") or {}
    if config.access_control is not None and acl.get("enabled"):
        out.append("it enables access_control and the session has its own access-control "
                   "rules: give the rules in one place")
    return out


def lab_profile(
    *,
    listen: tuple[str, ...],
    connect: tuple[str, ...] = (),
    credentials: Credentials,
    dictionary_file: Path | None = None,
    access_control: AccessControl | None = None,
) -> SessionConfig:
    """The lab-network profile: usrpwd authentication, optional ACL, any interface.

    Zenoh's usrpwd authenticates the *connecting* peer to the *listening* one, so access
    control is enforced where commands are received: the arm endpoint listens with
    ``dictionary_file`` and ``access_control``; the controller and the other nodes
    ``connect`` to it with their ``credentials``. A peer without credentials cannot open
    a link to a listener that has a dictionary; links whose remote identity is unknown
    (e.g. opened by the enforcing node itself) fall to the default: deny.
    """
    return SessionConfig(
        listen=listen,
        connect=connect,
        loopback_only=False,
        credentials=credentials,
        dictionary_file=dictionary_file,
        access_control=access_control,
    )


def free_port() -> int:
    """A TCP port free on loopback right now (for tests and benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@contextlib.contextmanager
def open_router(config: SessionConfig, *, name: str = "router") -> Iterator[zenoh.Session]:
    """A Zenoh router in this process: ``with open_router(cfg) as session: ...``.

    ``config.mode`` must be ``"router"``. Unlike :class:`LinkSession` it declares no
    liveliness token (a router belongs to no cell: its token would read as a node of a
    cell named after it), but it is tracked in :mod:`drivers.resources` and its
    settings audited the same way (kind ``zenoh-session``, description ``router/<name>``).
    A listen endpoint already in use, or a refused config, is a :class:`SessionError`.
    """
    if config.mode != "router":
        raise SessionError(f"open_router needs mode 'router', not {config.mode!r}")
    zcfg = config.to_zenoh()
    try:
        session = zenoh.open(zcfg)
    except zenoh.ZError as exc:
        reason = _RUST_LOCATION.sub("", str(exc)).strip()
        logger.error("cannot open Zenoh router %s: %s", name, reason)
        raise SessionError(f"cannot open the Zenoh router {name!r} on "
                           f"{', '.join(config.listen) or 'its file endpoints'}: "
                           f"{reason}") from None
    description = f"router/{name}"
    settings = effective_settings(zcfg)
    token = object()  # what the registry tracks: one per open router
    resources.track(token, "zenoh-session", description)
    resources.record_opened("zenoh-session", description, settings)
    logger.info("zenoh router %s open (zid %s): %s", name, session.info.zid(), settings)
    try:
        yield session
    finally:
        session.close()
        resources.untrack(token)
        logger.info("zenoh router %s closed", name)


class LinkSession:
    """A node's Zenoh session: ``with LinkSession(config, cell=..., node=...) as s: ...``.

    Opening declares the liveliness token ``pour/<cell>/alive/<node>``. Everything
    declared through this object is undeclared on :meth:`close`.
    """

    def __init__(self, config: SessionConfig, *, cell: str, node: str) -> None:
        self.config = config
        self.cell = keys.validate_name(cell, "cell")
        self.node = keys.validate_name(node, "node")
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._lock = threading.Lock()

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> Self:
        if self._session is not None:
            return self
        zcfg = self.config.to_zenoh()
        try:
            self._session = zenoh.open(zcfg)
        except zenoh.ZError as exc:
            reason = _RUST_LOCATION.sub("", str(exc)).strip()
            logger.error("cannot open the Zenoh session of %s/%s: %s", self.cell, self.node,
                         reason)
            if self.config.mode == "client":  # it connects to its routers or fails
                reason = (f"no Zenoh router accepted it at {', '.join(self.config.connect)} "
                          f"(is `baxter-pour router` running there, with these "
                          f"credentials?): {reason}")
            raise SessionError(f"cannot open the Zenoh session of {self.node!r}: "
                               f"{reason}") from None
        description = f"{self.cell}/{self.node}"
        settings = effective_settings(zcfg)
        resources.track(self, "zenoh-session", description)
        resources.record_opened("zenoh-session", description, settings)
        logger.debug("zenoh session %s open: %s", description, settings)
        try:
            token = self._session.liveliness().declare_token(keys.alive(self.cell, self.node))
            self._declare(token)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        with self._lock:
            declared, self._declared = self._declared, []
            session, self._session = self._session, None
        for entity in reversed(declared):
            entity.undeclare()
        if session is not None:
            session.close()
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def raw(self) -> zenoh.Session:
        """The underlying session (opened)."""
        if self._session is None:
            raise SessionError(f"session of {self.node!r} is not open (call open())")
        return self._session

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def _declare(self, entity: Any) -> Any:
        with self._lock:
            self._declared.append(entity)
        return entity

    # -- pub/sub -------------------------------------------------------------------------
    def publisher(self, key: str, qos: Qos = STATE_QOS) -> zenoh.Publisher:
        return self._declare(
            self.raw.declare_publisher(
                key,
                priority=qos.priority,
                congestion_control=qos.congestion_control,
                express=qos.express,
            )
        )

    def subscribe(self, key: str, callback: Callable[[zenoh.Sample], Any]) -> zenoh.Subscriber:
        """``callback(sample)`` runs on a Zenoh thread: keep it short, never block."""
        return self._declare(self.raw.declare_subscriber(key, callback))

    def queryable(self, key: str, callback: Callable[[zenoh.Query], Any]) -> zenoh.Queryable:
        return self._declare(self.raw.declare_queryable(key, callback))

    def undeclare(self, entity: Any) -> None:
        with self._lock:
            if entity in self._declared:
                self._declared.remove(entity)
        entity.undeclare()

    def query(self, key: str, payload: bytes | None = None, *, timeout_s: float = 2.0) -> bytes:
        """One reply's payload to a query on ``key``; SessionError on timeout or error reply."""
        replies = self.raw.get(
            key, payload=payload, timeout=timeout_s,
            priority=SERVICE_QOS.priority, congestion_control=SERVICE_QOS.congestion_control,
        )
        for reply in replies:
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            err = reply.err
            raise SessionError(
                f"query {key!r} failed: {err.payload.to_string() if err is not None else '?'}"
            )
        raise SessionError(f"query {key!r}: no reply within {timeout_s} s")

    # -- liveliness ----------------------------------------------------------------------
    def watch_liveliness(
        self, key_expr: str, callback: Callable[[str, bool], Any], *, history: bool = True
    ) -> zenoh.Subscriber:
        """``callback(key, alive)`` for every token appearing (True) or vanishing (False)."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._declare(
            self.raw.liveliness().declare_subscriber(key_expr, on_sample, history=history)
        )

    def live_nodes(self, cell: str, *, timeout_s: float = 1.0) -> list[str]:
        """The nodes of ``cell`` whose liveliness token is alive, sorted."""
        found: set[str] = set()
        for reply in self.raw.liveliness().get(keys.alive_all(cell), timeout=timeout_s):
            if reply.ok is not None:
                found.add(keys.node_of_alive(str(reply.ok.key_expr)))
        return sorted(found)


def _is_matching(publisher: zenoh.Publisher) -> bool:
    # zenoh 1.10's stub says bool; at runtime it is a MatchingStatus.
    status: Any = publisher.matching_status
    return bool(status.matching)


def wait_matching(publisher: zenoh.Publisher, timeout_s: float) -> bool:
    """Block until ``publisher`` has a matching subscriber (True) or ``timeout_s`` passes."""
    if _is_matching(publisher):
        return True
    events: queue.Queue[bool] = queue.Queue()
    listener = publisher.declare_matching_listener(lambda status: events.put(status.matching))
    try:
        if _is_matching(publisher):
            return True
        deadline = time.monotonic() + timeout_s
        try:
            while not events.get(timeout=max(deadline - time.monotonic(), 0.0)):
                pass
        except queue.Empty:
            return False
        return True
    finally:
        listener.undeclare()


def drain(q: queue.Queue[Any]) -> Iterator[Any]:
    """Everything currently in ``q``, without blocking."""
    while True:
        try:
            yield q.get_nowait()
        except queue.Empty:
            return
