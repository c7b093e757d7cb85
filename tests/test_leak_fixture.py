"""The leak fixture itself must catch leaks (checked with pytester in a subprocess-free run)."""

from __future__ import annotations

from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")

pytest_plugins = ["pytester"]


def test_fixture_fails_a_test_that_leaks_a_thread(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(
        """
        import threading
        stop = threading.Event()
        def test_leaks():
            threading.Thread(target=stop.wait, name="leaky-worker", daemon=True).start()
        def test_cleanup():
            stop.set()
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider", "-o", "timeout=60")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*leaked threads still running: leaky-worker*"])


def test_fixture_fails_a_test_that_leaks_a_resource(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(
        """
        from drivers.resources import track, untrack
        class Session: pass
        held = Session()
        def test_leaks():
            track(held, "zenoh-session", "test session")
        def test_cleanup():
            untrack(held)
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider", "-o", "timeout=60")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*resources still open: zenoh-session (test session)*"])


@pytest.fixture
def own_audit(monkeypatch: pytest.MonkeyPatch) -> None:
    """pytester runs in this process: give the inner run an audit of its own, so that its
    fake records stay out of this run's (and this run's out of its)."""
    from drivers import resources

    monkeypatch.setattr(resources, "_opened", [])


@pytest.mark.usefixtures("own_audit")
def test_fixture_fails_a_test_that_opened_a_multicast_session(pytester: pytest.Pytester) -> None:
    """The audit LinkSession.open writes is what the fixture reads; a fake record stands in
    for a real session with multicast on (a real one would send multicast)."""
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(
        """
        from drivers.link.session import MULTICAST_SCOUTING
        from drivers.resources import record_opened
        def test_multicast():
            record_opened("zenoh-session", "lab/chatty", {MULTICAST_SCOUTING: True})
        def test_quiet():
            record_opened("zenoh-session", "test/quiet", {MULTICAST_SCOUTING: False})
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider", "-o", "timeout=60")
    # the test that opened it fails, and the end-of-run audit names it once more
    result.assert_outcomes(passed=2, errors=2)
    result.stdout.fnmatch_lines([
        "*test leaked multicast scouting enabled in Zenoh session(s): lab/chatty*",
        "*Zenoh sessions with multicast scouting enabled (it leaves the host): lab/chatty*",
    ])
    assert "test/quiet" not in result.stdout.str()


@pytest.mark.usefixtures("own_audit")
def test_the_end_of_run_audit_sees_sessions_outside_any_test(
        pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(
        """
        import pytest
        from drivers.resources import record_opened
        @pytest.fixture(scope="module")
        def chatty():
            record_opened("zenoh-session", "module/chatty", {})  # no setting: Zenoh's default
        def test_uses_it(chatty):
            pass
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider", "-o", "timeout=60")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(
        ["*multicast scouting enabled (it leaves the host): module/chatty*"])


def test_every_session_of_this_run_so_far_kept_multicast_off() -> None:
    from drivers.link.session import (
        MULTICAST_SCOUTING,
        LinkSession,
        SessionConfig,
        free_port,
        loopback_endpoint,
    )
    from drivers.resources import opened

    with LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),)), cell="audit",
                     node="n"):
        pass
    records = opened("zenoh-session")
    assert records[-1].description == "audit/n"
    assert records[-1].settings[MULTICAST_SCOUTING] is False
    assert all(r.settings[MULTICAST_SCOUTING] is False for r in records)
