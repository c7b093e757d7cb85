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
