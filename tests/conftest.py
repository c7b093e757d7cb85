"""Suite-wide fixtures.

``no_leaks`` runs around every test: a test that leaves a thread running or a
registered resource (Zenoh session, CAN bus, simulator) open fails, naming what leaked.
Threads get a short grace period to finish (joined, not slept on).

Loopback only: a test that opened a Zenoh session with multicast scouting enabled fails
too (``LinkSession.open`` records every session's effective settings in
:func:`drivers.resources.opened`), and ``no_multicast_in_the_suite`` checks the whole
audit once more at the end of the run, for sessions opened outside any test's window
(module- or session-scoped fixtures).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import tqdm

from drivers.link.session import MULTICAST_SCOUTING
from drivers.resources import OpenRecord, open_resources, opened

# tqdm's monitor thread outlives the bars that started it; the suite checks for leaked
# threads, so bars here run without it (it only corrects very slow refresh rates).
tqdm.tqdm.monitor_interval = 0

_GRACE_S = 2.0


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--socketcan",
        action="store_true",
        default=False,
        help="also run tests on a real SocketCAN interface (BAXTER_POUR_CAN_CHANNEL)",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--socketcan"):
        return
    skip = pytest.mark.skip(reason="needs a SocketCAN interface; opt in with --socketcan")
    for item in items:
        if "socketcan" in item.keywords:
            item.add_marker(skip)


def _multicast_sessions(records: list[OpenRecord]) -> list[str]:
    return [r.description for r in records
            if r.kind == "zenoh-session" and r.settings.get(MULTICAST_SCOUTING) is not False]


@pytest.fixture(scope="session", autouse=True)
def no_multicast_in_the_suite() -> Iterator[None]:
    yield
    offenders = _multicast_sessions(opened())
    if offenders:
        pytest.fail("Zenoh sessions with multicast scouting enabled (it leaves the host): "
                    + ", ".join(offenders), pytrace=False)


#: Where the commands write by default (the trial store, reports, bench records): a test
#: runs its commands with scratch paths, so the suite leaves the checkout as it found it.
_REPO_OUT = Path(__file__).resolve().parents[1] / "out"


@pytest.fixture(scope="session", autouse=True)
def nothing_written_into_the_checkout() -> Iterator[None]:
    before = sorted(p.relative_to(_REPO_OUT) for p in _REPO_OUT.rglob("*")) \
        if _REPO_OUT.exists() else []
    yield
    after = sorted(p.relative_to(_REPO_OUT) for p in _REPO_OUT.rglob("*")) \
        if _REPO_OUT.exists() else []
    new = [str(p) for p in after if p not in before]
    if new:
        pytest.fail(f"the suite wrote into the checkout's {_REPO_OUT}: {', '.join(new)} "
                    "(give the command a scratch path)", pytrace=False)


def _leaked_threads(before: set[threading.Thread]) -> list[threading.Thread]:
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    for t in leaked:
        t.join(timeout=_GRACE_S / max(len(leaked), 1))
    return [t for t in leaked if t.is_alive()]


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    before_threads = set(threading.enumerate())
    before_resources = set(open_resources())
    audited = len(opened())
    yield
    multicast = _multicast_sessions(opened()[audited:])
    threads = _leaked_threads(before_threads)
    resources = [r for r in open_resources() if r not in before_resources]
    problems = []
    if multicast:
        problems.append("multicast scouting enabled in Zenoh session(s): "
                        + ", ".join(multicast))
    if threads:
        problems.append("threads still running: " + ", ".join(t.name for t in threads))
    if resources:
        problems.append(
            "resources still open: " + ", ".join(f"{r.kind} ({r.description})" for r in resources)
        )
    if problems:
        pytest.fail("test leaked " + "; ".join(problems), pytrace=False)
