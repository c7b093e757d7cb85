"""The command line's option groups, each defined once and shared by every command that
takes it (``baxter-pour trial``, ``plan``, ``sim render``, ``learn``, ``campaign``,
``cell``, ``status``, ``scale`` and the ``bench`` commands).

- tilt: :func:`add_tilt_arguments` / :func:`tilt_from_args` (``--t-f --rate-f --t-s
  --t-r --rate-r``, units and ranges from :data:`~trajectories.tilt.TILT_PARAM_BOUNDS`,
  checked while parsing: a NaN, negative or out-of-range value is a usage error naming
  the option, exit 2, before anything moves);
- session: :func:`add_session_arguments` (``--listen``, ``--connect``, each checked to be
  a Zenoh endpoint ``PROTO/HOST:PORT`` while parsing, see :func:`endpoint`, and
  ``--zenoh-config FILE``, :func:`add_zenoh_config_argument`) with
  :func:`client_session_config` (a client: a free loopback port of its own, connecting to
  a local cell on :data:`DEFAULT_CELL_PORT` unless told otherwise) and
  :func:`server_session_config` (a node others connect to, listening on its port), and
  ``--router ENDPOINT`` (repeatable): client mode, connecting to those Zenoh routers
  only and listening on nothing (docs/topologies.md). Every command that opens a
  session has them; ``baxter-pour router`` has its own (:func:`router_session_config`).
  A ``--zenoh-config`` file is the session's base
  (TLS, usrpwd credentials, access control); its endpoints stand in for the defaults; the
  session stays on loopback unless the file gives this node usrpwd credentials (then it
  is the lab network's profile, see :func:`~drivers.link.session.lab_profile`);
- the cell: :func:`add_cell_argument` (``--cell NAME``: always a cell *name*; files are
  ``--geometry FILE`` (:func:`add_geometry_argument`), ``--config FILE`` and, for the
  commands that build a simulated cell (``learn``, ``campaign``, ``cell --sim``),
  ``--sim-config FILE`` (:func:`add_sim_config_argument`: its noise, off for exact runs).
- help: :class:`HelpFormatter`, the one formatter of every parser and subparser
  (:class:`Parser`): defaults shown, descriptions as written.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import logging
import math
import re
import socket
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from baxter_pour.errors import CommandError
from drivers.link.errors import SessionError
from drivers.link.session import (
    SessionConfig,
    file_authenticates,
    file_endpoints,
    file_has_credentials,
    file_mode,
    free_port,
    load_zenoh_config,
    loopback_endpoint,
)
from trajectories.cell import CellGeometry
from trajectories.tilt import TILT_PARAM_BOUNDS, TILT_PARAM_NAMES

if TYPE_CHECKING:  # sim is imported when a simulated cell is built
    from sim.config import SimConfig

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_CELL_PORT",
    "DEFAULT_ROUTER_PORT",
    "DEFAULT_SCALE_PORT",
    "DEFAULT_TURNTABLE_PORT",
    "ENDPOINT_EXAMPLE",
    "TILT_OPTIONS",
    "HelpFormatter",
    "Parser",
    "Tilt5",
    "add_cell_argument",
    "add_client_session_arguments",
    "add_geometry_argument",
    "add_session_arguments",
    "add_sim_config_argument",
    "add_tilt_arguments",
    "add_zenoh_config_argument",
    "check_listen_free",
    "client_session_config",
    "endpoint",
    "format_default",
    "geometry_from_args",
    "route",
    "router_session_config",
    "server_session_config",
    "sim_config_from_args",
    "tilt_from_args",
    "tilt_value",
]

#: The loopback port a cell's controller listens on by default (``baxter-pour cell``), and
#: where the clients (``trial``, ``learn --cell``, ``campaign --cell``, ``status``) look
#: for it unless given ``--connect``.
DEFAULT_CELL_PORT = 7460
#: The loopback port ``baxter-pour scale`` listens on by default.
DEFAULT_SCALE_PORT = 7448
#: The loopback port ``baxter-pour turntable`` listens on by default.
DEFAULT_TURNTABLE_PORT = 7449
#: The loopback port ``baxter-pour router`` listens on by default (Zenoh's own default
#: router port, as ``zenohd`` listens on).
DEFAULT_ROUTER_PORT = 7447

#: The five tilt parameters' options: (option, args attribute, what it is, unit), in
#: :data:`TILT_PARAM_NAMES` order.
TILT_OPTIONS: tuple[tuple[str, str, str, str], ...] = (
    ("--t-f", "t_f", "forward tilt time", "s"),
    ("--rate-f", "rate_f", "forward tilt rate", "rad/s"),
    ("--t-s", "t_s", "steady pouring time", "s"),
    ("--t-r", "t_r", "reverse tilt time", "s"),
    ("--rate-r", "rate_r", "reverse tilt rate", "rad/s"),
)
assert len(TILT_OPTIONS) == len(TILT_PARAM_NAMES)

#: Five tilt parameters in :data:`TILT_PARAM_NAMES` order (s, rad/s, s, s, rad/s).
Tilt5 = tuple[float, float, float, float, float]


def tilt_value(k: int) -> Callable[[str], float]:
    """The ``type=`` of the ``k``-th tilt option: a finite number in its range of
    :data:`TILT_PARAM_BOUNDS` (else :class:`argparse.ArgumentTypeError`, which argparse
    reports as a usage error naming the option, exit 2)."""
    _flag, _dest, what, unit = TILT_OPTIONS[k]
    lo, hi = (float(v) for v in TILT_PARAM_BOUNDS[k])

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a number ({what}, {unit})") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not finite ({what}, {unit})")
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(
                f"{text} is outside [{lo:g}, {hi:g}] {unit} ({what})")
        return value

    parse.__name__ = f"tilt {what}"
    return parse


def add_tilt_arguments(parser: argparse.ArgumentParser, *,
                       defaults: Tilt5 | None = None) -> None:
    """``--t-f --rate-f --t-s --t-r --rate-r``: required without ``defaults``; each value
    checked while parsing (:func:`tilt_value`)."""
    group = parser.add_argument_group("tilt parameters (the learner's five numbers)")
    for k, (flag, dest, what, unit) in enumerate(TILT_OPTIONS):
        lo, hi = (float(v) for v in TILT_PARAM_BOUNDS[k])
        text = f"{what}, {unit} [{lo:g}, {hi:g}]"
        metavar = unit.upper().replace("/", "_")
        if defaults is None:
            group.add_argument(flag, dest=dest, type=tilt_value(k), required=True,
                               metavar=metavar, help=text)
        else:
            group.add_argument(flag, dest=dest, type=tilt_value(k), default=defaults[k],
                               metavar=metavar, help=text)


def tilt_from_args(args: argparse.Namespace) -> Tilt5:
    """The five numbers of :func:`add_tilt_arguments` (checked while parsing)."""
    t_f, rate_f, t_s, t_r, rate_r = (float(getattr(args, dest)) for _, dest, _, _ in
                                     TILT_OPTIONS)
    return t_f, rate_f, t_s, t_r, rate_r


def add_cell_argument(parser: argparse.ArgumentParser, *, required: bool = True,
                      default: str | None = None, help: str | None = None) -> None:
    """``--cell NAME``: the cell's name, as in its keys ``pour/<cell>/...``."""
    parser.add_argument("--cell", metavar="NAME", required=required, default=default,
                        help=help or "cell name (pour/<cell>/...)")


def add_geometry_argument(parser: argparse.ArgumentParser) -> None:
    """``--geometry FILE``: a cell geometry TOML (:class:`~trajectories.cell.CellGeometry`)."""
    parser.add_argument("--geometry", type=Path, default=None, metavar="FILE",
                        help="cell geometry TOML (trajectories.cell.CellGeometry; default: "
                             "the default cell)")


def geometry_from_args(args: argparse.Namespace) -> CellGeometry:
    """The geometry of ``--geometry FILE``, or the default cell."""
    path: Path | None = args.geometry
    return CellGeometry.from_toml(path) if path is not None else CellGeometry()


def add_sim_config_argument(parser: argparse.ArgumentParser, *, what: str = "") -> None:
    """``--sim-config FILE``: a sim cell TOML (``baxter_pour/examples/sim-cell.toml``;
    read by :func:`~baxter_pour.cell.simulated.load_sim_config`); ``what`` prefixes the
    help (e.g. which cell it configures)."""
    parser.add_argument("--sim-config", type=Path, default=None, metavar="FILE",
                        help=f"{what}the simulated cell's TOML (e.g. "
                             "baxter_pour/examples/sim-cell.toml): its [noise], "
                             "enabled = false for exact repeats; default: the calibrated "
                             "cell noise (sim.config.CELL_NOISE)")


def sim_config_from_args(args: argparse.Namespace) -> SimConfig | None:
    """The simulated cell's config of ``--sim-config FILE`` (None when not given: the
    cell's default, with :data:`~sim.config.CELL_NOISE`)."""
    path: Path | None = getattr(args, "sim_config", None)
    if path is None:
        return None
    from baxter_pour.cell.simulated import load_sim_config

    return load_sim_config(path)


#: What a Zenoh endpoint looks like, for help and error messages.
ENDPOINT_EXAMPLE = f"tcp/127.0.0.1:{DEFAULT_CELL_PORT}"
_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<host>\[[0-9a-fA-F:]+\]|[^/:\[\]#]+)"
                       r":(?P<port>[0-9]{1,5})(?:#.*)?")
def endpoint(text: str) -> str:
    """The ``type=`` of ``--listen``/``--connect``: ``PROTO/HOST:PORT`` (Zenoh's locator,
    e.g. :data:`ENDPOINT_EXAMPLE`), else a usage error that shows what one looks like."""
    m = _ENDPOINT.fullmatch(text)
    if m is None or not 0 < int(m["port"]) < 65536:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Zenoh endpoint: expected PROTO/HOST:PORT, e.g. "
            f"{ENDPOINT_EXAMPLE}")
    return text


endpoint.__name__ = "endpoint"


#: What a router's endpoint looks like, for help and error messages.
ROUTER_EXAMPLE = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"
#: Help of ``--router``.
ROUTER_HELP = (f"Zenoh router to connect to, e.g. {ROUTER_EXAMPLE} (repeatable): client "
               "mode, everything through the router(s), listening on nothing; instead of "
               "--listen/--connect (see docs/topologies.md)")


def add_session_arguments(parser: argparse.ArgumentParser, *, listen_help: str,
                          connect_help: str | None = None) -> None:
    """``--listen ENDPOINT``, ``--connect ENDPOINT`` and ``--router ENDPOINT`` (each
    repeatable, checked with :func:`endpoint`) and ``--zenoh-config FILE``
    (:func:`add_zenoh_config_argument`)."""
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        type=endpoint, help=listen_help)
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        type=endpoint,
                        help=connect_help or "Zenoh endpoint of a peer to connect to, e.g. "
                        f"{ENDPOINT_EXAMPLE} (repeatable)")
    parser.add_argument("--router", action="append", default=None, metavar="ENDPOINT",
                        type=endpoint, help=ROUTER_HELP)
    add_zenoh_config_argument(parser)


#: Help of ``--zenoh-config``.
ZENOH_CONFIG_HELP = (
    "a Zenoh configuration file (JSON5, as Zenoh's own tools read -c FILE) the session "
    "starts from: TLS, usrpwd credentials, access control (mode \"client\": a router's "
    "client, as with --router); --listen/--connect and "
    "multicast scouting off are applied on top and a contradicting setting is refused; "
    "endpoints on other hosts need usrpwd credentials in it, or a robot TOML's "
    "loopback_only = false (see docs/lab-robot.md)")


def add_zenoh_config_argument(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-config FILE`` (see :data:`ZENOH_CONFIG_HELP`; read by
    :func:`client_session_config` and :func:`server_session_config`)."""
    parser.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                        help=ZENOH_CONFIG_HELP)


#: Help of ``--listen`` for a client (:func:`client_session_config`).
CLIENT_LISTEN_HELP = "this client's Zenoh listen endpoint (default: a free loopback port)"
#: Help of ``--connect`` for a client.
CLIENT_CONNECT_HELP = (f"Zenoh endpoint of the cell (default: a local cell, "
                       f"{ENDPOINT_EXAMPLE}; repeatable)")


def add_client_session_arguments(parser: argparse.ArgumentParser) -> None:
    """The session options of a client of a cell (see :func:`client_session_config`)."""
    add_session_arguments(parser, listen_help=CLIENT_LISTEN_HELP,
                          connect_help=CLIENT_CONNECT_HELP)


def _session_config(listen: tuple[str, ...], connect: tuple[str, ...],
                    zenoh_config: Path | None = None, *, loopback_only: bool = True,
                    labels: tuple[str, str] = ("--listen", "--connect"),
                    mode: str = "peer") -> SessionConfig:
    """A :class:`SessionConfig` (loopback-only unless told otherwise), or a
    :class:`CommandError` naming the option and endpoint that leaves the host, or what is
    wrong with the ``--zenoh-config`` file."""
    try:
        return SessionConfig(listen=listen, connect=connect, zenoh_config=zenoh_config,
                             loopback_only=loopback_only, mode=mode)
    except SessionError as exc:
        for flag, eps in zip(labels, (listen, connect), strict=True):
            for ep in eps:
                try:
                    SessionConfig(listen=(ep,))
                except SessionError:
                    raise CommandError(
                        f"{flag} {ep} is not on this host: this command talks on loopback "
                        f"only (e.g. {ENDPOINT_EXAMPLE}) unless its --zenoh-config gives it "
                        "usrpwd credentials (see docs/lab-robot.md)") from exc
        if zenoh_config is not None:
            raise CommandError(f"--zenoh-config: {exc}") from exc
        raise CommandError(f"no usable Zenoh session: {exc}") from exc


def _routers(args: argparse.Namespace) -> tuple[str, ...]:
    """``--router`` endpoints given (none: not a router's client by the command line),
    refused beside ``--listen``/``--connect`` (:class:`CommandError`)."""
    routers = tuple(getattr(args, "router", None) or ())
    if routers:
        if getattr(args, "listen", None):
            raise CommandError(f"--listen {args.listen[0]} with --router: a router's client "
                               "listens on nothing (drop --listen)")
        if getattr(args, "connect", None):
            raise CommandError(f"--connect {args.connect[0]} with --router: a router's "
                               "client connects to its routers only (give each as --router)")
    return routers


def _with_file(args: argparse.Namespace, listen: tuple[str, ...], connect: tuple[str, ...]
               ) -> SessionConfig:
    """The session of ``--listen``/``--connect`` (else the file's endpoints, else the
    given defaults) on top of ``--zenoh-config`` if given; with ``--router``, or a file
    whose mode is ``client``, a client of the router(s) listening on nothing."""
    path: Path | None = getattr(args, "zenoh_config", None)
    routers = _routers(args)
    if path is None:
        if routers:
            return _session_config((), routers, labels=("--listen", "--router"),
                                   mode="client")
        return _session_config(tuple(args.listen or listen), tuple(args.connect or connect))
    try:
        cfg = load_zenoh_config(path)
    except SessionError as exc:
        raise CommandError(f"--zenoh-config: {exc}") from None
    file_listen, file_connect = file_endpoints(cfg)
    lab = file_has_credentials(cfg)
    mode = file_mode(cfg)
    if routers and mode not in (None, "client"):
        raise CommandError(f"--router {routers[0]} makes this node a client of a router but "
                           f"--zenoh-config {path} sets mode {mode!r}: set mode \"client\" "
                           "in the file (or remove it), or drop --router")
    log.info("session on top of %s (%s)", path,
             "usrpwd credentials: the lab profile" if lab else "loopback only")
    if routers or mode == "client":
        if args.listen:
            raise CommandError(f"--listen {args.listen[0]}: --zenoh-config {path} makes "
                               "this node a client of a router (mode \"client\"), which "
                               "listens on nothing (drop --listen)")
        flag = "--router" if routers else ("--connect" if args.connect else
                                           f"--zenoh-config {path}: connect endpoint")
        return _session_config((), tuple(routers or args.connect or file_connect
                                         or (loopback_endpoint(DEFAULT_ROUTER_PORT),)),
                               path, loopback_only=not lab, labels=("--listen", flag),
                               mode="client")
    return _session_config(tuple(args.listen or file_listen or listen),
                           tuple(args.connect or file_connect or connect), path,
                           loopback_only=not lab, labels=_labels(args, path),
                           mode=mode or "peer")


def _labels(args: argparse.Namespace, path: Path) -> tuple[str, str]:
    """How an error names the listen and connect endpoints: the option that gave them,
    else the ``--zenoh-config`` file's entry."""
    listen, connect = (flag if given else f"--zenoh-config {path}: {name} endpoint"
                       for flag, name, given in (("--listen", "listen", args.listen),
                                                 ("--connect", "connect", args.connect)))
    return listen, connect


def route(config: SessionConfig, args: argparse.Namespace) -> SessionConfig:
    """``config`` (a node's own, e.g. a robot TOML's) made a client of ``--router``'s
    routers when given (listening on nothing), else ``config`` as it is. Access control
    belongs at the router then (a client's own ACL would deny the router's link, whose
    user it never learns): a ``config`` with its own is refused."""
    routers = _routers(args)
    if not routers:
        return config
    own_acl = config.access_control is not None
    if config.zenoh_config is not None and not own_acl:
        try:
            acl = load_zenoh_config(config.zenoh_config).get_json("access_control")
        except SessionError as exc:
            raise CommandError(f"--zenoh-config: {exc}") from None
        own_acl = bool(acl) and bool((json.loads(acl) or {}).get("enabled"))
    if own_acl:
        raise CommandError(f"--router {routers[0]}: this node's config has its own access "
                           "control; behind a router the router enforces it (move the "
                           "rules to the router's --zenoh-config, see docs/topologies.md)")
    try:
        return dataclasses.replace(config, mode="client", listen=(), connect=routers,
                                   dictionary_file=None)
    except SessionError as exc:
        raise CommandError(f"--router: {exc}") from exc


def router_session_config(args: argparse.Namespace) -> SessionConfig:
    """``baxter-pour router``'s session: mode ``router``, ``--listen`` (else the file's,
    else loopback :data:`DEFAULT_ROUTER_PORT`), ``--connect`` other routers (else the
    file's, else none), on top of ``--zenoh-config``. Loopback only unless the file
    authenticates (a usrpwd ``dictionary_file``) or gives this router credentials."""
    default_listen = (loopback_endpoint(DEFAULT_ROUTER_PORT),)
    path: Path | None = getattr(args, "zenoh_config", None)
    if path is None:
        return _session_config(tuple(args.listen or default_listen),
                               tuple(args.connect or ()), mode="router")
    try:
        cfg = load_zenoh_config(path)
    except SessionError as exc:
        raise CommandError(f"--zenoh-config: {exc}") from None
    file_listen, file_connect = file_endpoints(cfg)
    lab = file_has_credentials(cfg) or file_authenticates(cfg)
    return _session_config(tuple(args.listen or file_listen or default_listen),
                           tuple(args.connect or file_connect or ()), path,
                           loopback_only=not lab, labels=_labels(args, path),
                           mode="router")


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``tcp/host:port[#...]`` endpoint, None for other protocols."""
    proto, _, rest = endpoint.split("#", 1)[0].partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_listen_free(config: SessionConfig, *, what: str = "another cell?") -> None:
    """Refuse (:class:`CommandError`, exit 2) a TCP listen endpoint whose port another
    process already listens on, in one line, before Zenoh tries (its error is a Rust
    trace). Probed with SO_REUSEADDR, as Zenoh binds: only a live listener clashes.
    ``what``: the likely other listener, for the message."""
    for ep in config.listen:
        hp = _tcp_host_port(ep)
        if hp is None or hp[1] == 0:
            continue
        host, port = hp
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, port))
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise CommandError(f"cannot listen on {ep}: {exc.strerror}") from None
                log.info("port %d on %s is in use; not listening", port, host)
                raise CommandError(f"port {port} on {host} is in use ({what}): pass "
                                   f"--listen tcp/{host}:PORT") from None


def client_session_config(args: argparse.Namespace) -> SessionConfig:
    """A client's session: ``--listen`` or a free loopback port; ``--connect`` or the
    local cell on :data:`DEFAULT_CELL_PORT` (read when called); on top of
    ``--zenoh-config`` (whose endpoints stand in for those defaults)."""
    return _with_file(args, (loopback_endpoint(free_port()),),
                      (loopback_endpoint(DEFAULT_CELL_PORT),))


def server_session_config(args: argparse.Namespace, listen_port: int) -> SessionConfig:
    """A serving node's session: ``--listen`` or loopback ``listen_port``; ``--connect``
    or no peers (the clients connect to it); on top of ``--zenoh-config``."""
    return _with_file(args, (loopback_endpoint(listen_port),), ())


# -- help --------------------------------------------------------------------------------

class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every parser's formatter: every option's default shown (unless its help already
    says it, or there is none: ``None``, a flag's ``False``); descriptions and epilogs
    keep their paragraphs (blank lines) and indented lines (tables, examples), and only
    the other paragraphs are re-wrapped to the terminal."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text or default is None or default is argparse.SUPPRESS
                or isinstance(default, bool) or not action.option_strings):
            return text
        return f"{text} (default: {format_default(default)})".lstrip()

    def _split_lines(self, text: str, width: int) -> list[str]:
        # Never at a hyphen: method names (``gpr-mean``) and flags stay whole, so a
        # default or a name can be searched for in the help as it is typed.
        import textwrap

        return textwrap.wrap(self._whitespace_matcher.sub(" ", text).strip(), width,
                             break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for para in text.strip("\n").split("\n\n"):
            if any(line.startswith(" ") for line in para.splitlines()):
                out.append("\n".join(indent + line for line in para.splitlines()))
            else:
                out.append(super()._fill_text(para, width, indent))
        return "\n\n".join(out)


def format_default(value: Any) -> str:
    """How ``--help`` shows a default: numbers with ``:g``, lists comma-joined (as typed)."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return ",".join(format_default(v) for v in value)
    return str(value).replace("%", "%%") if value != "" else "''"


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with :class:`HelpFormatter`; its subparsers are of this
    class too (``add_subparsers`` makes subparsers of the parser's own class), so every
    command's ``--help`` looks the same."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
