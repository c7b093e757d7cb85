"""The one streaming loop: a sampled joint trajectory into an arm, paced by a clock.

Used by the trial executor (``baxter_pour.trial``, any arm on a wall or sim clock) and by
the simulator's plan runner (``sim.runner``, the simulated arm on sim time), so a pour is
streamed the same way wherever it runs.

Per sample ``k`` (time ``t_s[k]``, s from the stream's start ``t_start_s`` on the clock's
time line): sleep until it is due → read the arm's state (a state that stopped changing for
``arm_state_timeout_s`` is a lost endpoint) → from the second sample on, a holding arm or
one in a hardware state (disabled, e-stop, stopped, error, not ready) ends the stream →
the tracking error, max over joints of |measured − planned| (rad) at that instant, must
stay within ``tracking_error_max_rad`` → the caller's ``before_send`` check → send the set
point (positions rad, velocities rad/s) → ``after_send``. One period after the last
sample the stream ends (the arm then holds on its own after its command timeout).

Anything that stops the stream raises :class:`StreamAborted` with the reason;
:class:`StreamProgress` (passed in, updated in place) tells how far it got.

While a stream runs, Python's cyclic garbage collector is paused (:func:`gc_paused`): a
full collection of a large heap stops every thread of the process for a long time (in a
long-lived process such as the test suite, stalls past Baxter's 0.2 s command timeout
made the arm endpoint hold mid-pour), and a stream allocates little that only the cyclic
collector frees. Reference counting frees everything else as usual.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import operator
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

from drivers.arm.interface import ArmInterface
from drivers.clock import Clock
from drivers.errors import ArmError, DriverError
from drivers.link.messages import HARDWARE_STATES, ArmStatus, JointState

__all__ = ["StreamAborted", "StreamProgress", "gc_paused", "stream_joint_trajectory"]

logger = logging.getLogger(__name__)

_gc_lock = threading.Lock()
_gc_holders = 0  # streams running now (several cells may stream in one process)
_gc_was_enabled = False


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector paused while the block runs (nested or in
    several threads at once: it resumes when the last block ends, and only if it was on
    when the first began)."""
    global _gc_holders, _gc_was_enabled
    with _gc_lock:
        if _gc_holders == 0:
            _gc_was_enabled = gc.isenabled()
            gc.disable()
        _gc_holders += 1
    try:
        yield
    finally:
        with _gc_lock:
            _gc_holders -= 1
            if _gc_holders == 0 and _gc_was_enabled:
                gc.enable()


class StreamAborted(ArmError):
    """The stream stopped before its end; the message says why (lost endpoint, a holding
    or disabled arm, tracking error, a refused set point)."""


@dataclass
class StreamProgress:
    """How far a stream got: ``samples_sent``; ``tracking_error_rad`` per joint (rad, max
    over the samples so far) and its max ``max_tracking_error_rad`` (NaN before the first
    sample)."""

    samples_sent: int = 0
    max_tracking_error_rad: float = math.nan
    tracking_error_rad: list[float] = field(default_factory=list)


def _aborted(reason: str) -> StreamAborted:
    logger.info("stream aborted: %s", reason)
    return StreamAborted(reason)


def stream_joint_trajectory(
    arm: ArmInterface,
    clock: Clock,
    t_s: Sequence[float],
    q_rad: Sequence[Sequence[float]],
    qd_rad_s: Sequence[Sequence[float]],
    *,
    t_start_s: float,
    period_s: float,
    tracking_error_max_rad: float = math.inf,
    arm_state_timeout_s: float = math.inf,
    before_send: Callable[[int, float], None] | None = None,
    after_send: Callable[[int, JointState], None] | None = None,
    progress: StreamProgress | None = None,
) -> StreamProgress:
    """Stream samples ``(t_s[k], q_rad[k], qd_rad_s[k])`` (s from ``t_start_s``; rad and
    rad/s in ``arm.joint_names`` order) into ``arm``; see the module doc. ``period_s``:
    the sample period (the stream ends one period after the last sample).
    ``before_send(k, now_s)`` may raise to stop the stream (its exception propagates);
    ``after_send(k, state)`` runs after each sent sample and must not block."""
    prog = progress if progress is not None else StreamProgress()
    arm_names = list(arm.joint_names)
    errs = [0.0] * len(arm_names)
    prog.tracking_error_rad = errs
    prog.max_tracking_error_rad = 0.0
    err_max = 0.0
    last_st: JointState | None = None
    last_st_t = clock.now_s()
    sleep_until, now_s, read_state, send = clock.sleep_until, clock.now_s, arm.read_state, arm.send
    sub, holding, hardware = operator.sub, ArmStatus.HOLDING, HARDWARE_STATES
    with gc_paused():
        for k, (q_k, qd_k, t_k) in enumerate(zip(q_rad, qd_rad_s, t_s, strict=True)):
            try:
                sleep_until(t_start_s + t_k)
            except DriverError as exc:  # a simulated cell's clock is its arm
                raise _aborted(f"arm endpoint lost: {exc}") from exc
            now = now_s()
            # The latest state, and the clock time it was last seen to change.
            try:
                st = read_state(timeout_s=0.0)
            except DriverError as exc:
                raise _aborted(f"arm endpoint lost: {exc}") from exc
            if last_st is None or st.seq != last_st.seq or st.stamp_ns != last_st.stamp_ns:
                last_st_t = now
            elif now - last_st_t > arm_state_timeout_s:
                raise _aborted(
                    f"arm endpoint lost: no new joint state for {now - last_st_t:.3f} s "
                    f"(> arm_state_timeout_s = {arm_state_timeout_s} s)"
                )
            last_st = st
            if k > 0:
                if st.status == holding:
                    raise _aborted("arm endpoint holds" + (f": {st.reason}" if st.reason else ""))
                if st.status in hardware:
                    raise _aborted(f"arm {st.status} during the pour"
                                   + (f": {st.reason}" if st.reason else ""))
            if st.names != arm_names:
                raise _aborted(f"arm state joints {st.names} are not in the plan's order "
                               f"{arm_names}")
            diff = list(map(abs, map(sub, st.positions_rad, q_k)))
            err = max(diff)
            if err > err_max:
                err_max = err
                prog.max_tracking_error_rad = err_max
            errs[:] = map(max, errs, diff)
            if not err <= tracking_error_max_rad:  # NaN too
                raise _aborted(
                    f"tracking error {err:.4f} rad at t = {t_k:.2f} s exceeds "
                    f"tracking_error_max_rad = {tracking_error_max_rad}"
                )
            if before_send is not None:
                before_send(k, now)
            try:
                send(q_k, qd_k)
            except DriverError as exc:
                raise _aborted(f"arm refused a set point: {exc}") from exc
            prog.samples_sent = k + 1
            if after_send is not None:
                after_send(k, st)
        if len(t_s):
            sleep_until(t_start_s + t_s[-1] + period_s)
    return prog
