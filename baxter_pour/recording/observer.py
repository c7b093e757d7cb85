"""What watches a trial: :class:`TrialObserver`, and :class:`Observers`, a fan-out.

The executor (:meth:`baxter_pour.trial.TrialExecutor.run`) and its cell call an observer
from the control path, so every method must be cheap and must not block: a recorder only
puts a small tuple on a queue (:class:`~baxter_pour.recording.writer.TrialRecorder`), a
live view hands the value to its server. Times are ns on the cell's time line (the clock's
``stamp_ns``; a state's or reading's own ``stamp_ns``).

What an observer is told during one trial, in order: ``event("trial_start")`` →
``event("tare")`` → ``plan(plan, t_ns)`` and ``event("stream_start")`` → per streamed set
point ``command`` and ``joint_state`` (and a retreat's after an abort) → ``event(
"stream_end")`` → ``event("settled")`` → ``event("weighed")`` → ``event("result")`` →
``finish(outcome)``; an abort is ``event("abort", level="warning")`` with the reason
(``"failed"`` when nothing moved), then the retreat. ``scale`` and ``turntable`` come from
the cell throughout the trial.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from drivers.link.messages import JointState, TurntableState, WeightReading

if TYPE_CHECKING:
    from baxter_pour.trial import TrialOutcome
    from trajectories.plan import PourPlan

log = logging.getLogger(__name__)

__all__ = ["Observers", "TrialObserver"]


@runtime_checkable
class TrialObserver(Protocol):
    """Watches one trial (see the module doc); every method cheap and non-blocking."""

    def plan(self, plan: PourPlan, t_ns: int) -> None:
        """The plan about to be streamed; ``t_ns``: its first sample's time."""
        ...

    def command(self, t_ns: int, names: Sequence[str], q_rad: Sequence[float],
                qd_rad_s: Sequence[float]) -> None:
        """A set point sent to the arm (positions rad, velocities rad/s, ``names`` order)."""
        ...

    def joint_state(self, state: JointState) -> None:
        """An arm state the stream loop read (its ``stamp_ns`` on the cell's time line)."""
        ...

    def scale(self, reading: WeightReading) -> None:
        """A scale reading."""
        ...

    def turntable(self, state: TurntableState) -> None:
        """A turntable state."""
        ...

    def event(self, t_ns: int, name: str, message: str, level: str = "info") -> None:
        """A trial event; ``level``: "debug", "info", "warning", "error" or "fatal"."""
        ...

    def finish(self, outcome: TrialOutcome) -> None:
        """The trial's outcome (the last call of a trial)."""
        ...


class Observers:
    """Several observers as one: each call goes to every sink in turn; a sink that raises
    is logged once (with its exception) and dropped for the rest of its life here, so a
    broken viewer never disturbs control. ``Observers.of(a, None, b)`` → the fan-out of
    the given ones, the single one itself, or None."""

    def __init__(self, *sinks: TrialObserver) -> None:
        self.sinks: list[TrialObserver] = list(sinks)

    @staticmethod
    def of(*sinks: TrialObserver | None) -> TrialObserver | None:
        given = [s for s in sinks if s is not None]
        if not given:
            return None
        return given[0] if len(given) == 1 else Observers(*given)

    def _drop(self, sink: TrialObserver, what: str, exc: BaseException) -> None:
        log.warning("trial observer %s dropped: its %s raised %s: %s", type(sink).__name__,
                    what, type(exc).__name__, exc)
        self.sinks = [s for s in self.sinks if s is not sink]

    def plan(self, plan: PourPlan, t_ns: int) -> None:
        for s in self.sinks:
            try:
                s.plan(plan, t_ns)
            except Exception as exc:
                self._drop(s, "plan", exc)

    def command(self, t_ns: int, names: Sequence[str], q_rad: Sequence[float],
                qd_rad_s: Sequence[float]) -> None:
        for s in self.sinks:
            try:
                s.command(t_ns, names, q_rad, qd_rad_s)
            except Exception as exc:
                self._drop(s, "command", exc)

    def joint_state(self, state: JointState) -> None:
        for s in self.sinks:
            try:
                s.joint_state(state)
            except Exception as exc:
                self._drop(s, "joint_state", exc)

    def scale(self, reading: WeightReading) -> None:
        for s in self.sinks:
            try:
                s.scale(reading)
            except Exception as exc:
                self._drop(s, "scale", exc)

    def turntable(self, state: TurntableState) -> None:
        for s in self.sinks:
            try:
                s.turntable(state)
            except Exception as exc:
                self._drop(s, "turntable", exc)

    def event(self, t_ns: int, name: str, message: str, level: str = "info") -> None:
        for s in self.sinks:
            try:
                s.event(t_ns, name, message, level)
            except Exception as exc:
                self._drop(s, "event", exc)

    def finish(self, outcome: TrialOutcome) -> None:
        for s in self.sinks:
            try:
                s.finish(outcome)
            except Exception as exc:
                self._drop(s, "finish", exc)
