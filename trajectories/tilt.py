"""The five tilt parameters (paper, section IV-B) and the tilt profile θ(τ) they define.

The bottle's tilt θ (rad, 0 = upright, see :mod:`trajectories.cell`) starts at the cell's
``start_tilt_rad``, rises at ``rate_f_rad_s`` for ``t_f_s``, holds for ``t_s_s``, and falls
at ``rate_r_rad_s`` for ``t_r_s``. The profile's corners (rate steps) are rounded by Ruckig:
each corner becomes a time-optimal, jerk-limited velocity transition within the tilt
acceleration and jerk limits, *centred on the corner's time*. A symmetric transition
covers exactly the angle of the sharp corner it replaces, so after every transition the
tilt is back on the learner's piecewise-linear profile: the timing and the angles the
learner chose are preserved.

Where limits do not allow that, the profile changes and says so in
:attr:`TiltProfile.deviations` (never silently):

* the tilt would pass ``max_tilt_rad`` (or, reversing, ``min_tilt_rad``): that segment stops
  at the limit and the tilt holds there until the next segment's nominal start;
* a segment too short for the transitions at both of its ends: it is lengthened (moving
  every later corner), at a lower rate that keeps its angle change.
"""

from __future__ import annotations

import logging
import math
from dataclasses import astuple, dataclass, fields

import numpy as np
import numpy.typing as npt
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from trajectories.errors import InfeasiblePour, InvalidTiltParams

__all__ = ["TILT_PARAM_BOUNDS", "TILT_PARAM_NAMES", "TiltParams", "TiltProfile", "tilt_profile"]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: Field names, in the order of :meth:`TiltParams.to_array` and :data:`TILT_PARAM_BOUNDS`.
TILT_PARAM_NAMES: tuple[str, ...] = ("t_f_s", "rate_f_rad_s", "t_s_s", "t_r_s", "rate_r_rad_s")

#: (5, 2) [low, high] of every tilt parameter, in :data:`TILT_PARAM_NAMES` order: times in
#: s, rates in rad/s. The learner searches this box. With the default cell (start tilt
#: 1.15 rad, max tilt 2.5 rad) forward tilts with ``t_f · rate_f > 1.35 rad`` (a few
#: percent of the box, all of them pours that empty the bottle) stop at the tilt limit,
#: and reverse tilts that would pass upright stop there (both reported as deviations).
TILT_PARAM_BOUNDS: FloatArray = np.array(
    [
        [0.3, 2.0],  # t_f_s: forward tilt time
        [0.1, 1.0],  # rate_f_rad_s: forward tilt rate
        [0.3, 3.0],  # t_s_s: steady pouring time
        [0.3, 2.0],  # t_r_s: reverse tilt time
        [0.1, 1.0],  # rate_r_rad_s: reverse tilt rate
    ]
)
TILT_PARAM_BOUNDS.setflags(write=False)


@dataclass(frozen=True)
class TiltParams:
    """The learner's five numbers. Validated on construction against
    :data:`TILT_PARAM_BOUNDS`: NaN, infinite, negative or out-of-range values raise
    :class:`InvalidTiltParams` naming the field and the value."""

    t_f_s: float
    rate_f_rad_s: float
    t_s_s: float
    t_r_s: float
    rate_r_rad_s: float

    def __post_init__(self) -> None:
        for f, (low, high) in zip(fields(self), TILT_PARAM_BOUNDS, strict=True):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise InvalidTiltParams(f"{f.name} must be a number, got {value!r}")
            v = float(value)
            if not math.isfinite(v):
                raise InvalidTiltParams(f"{f.name} must be finite, got {v}")
            if v < 0:
                raise InvalidTiltParams(f"{f.name} must not be negative, got {v}")
            if not low <= v <= high:
                raise InvalidTiltParams(f"{f.name} = {v} is outside its range [{low}, {high}]")
            object.__setattr__(self, f.name, v)

    @classmethod
    def from_array(cls, x: npt.ArrayLike) -> TiltParams:
        """From a (5,) array in :data:`TILT_PARAM_NAMES` order."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape != (5,):
            raise InvalidTiltParams(f"tilt parameters must have shape (5,), got {arr.shape}")
        return cls(*(float(v) for v in arr))

    def to_array(self) -> FloatArray:
        """(5,) array in :data:`TILT_PARAM_NAMES` order."""
        return np.array(astuple(self), dtype=np.float64)

    @property
    def tilt_duration_s(self) -> float:
        """Nominal forward + steady + reverse time (s)."""
        return self.t_f_s + self.t_s_s + self.t_r_s


@dataclass(frozen=True)
class TiltProfile:
    """θ(τ) as piecewise-constant jerk; τ (s) from the start of the tracking phase.

    ``knots_s`` (K+1,) are the piece boundaries; piece k has jerk ``jerk[k]`` and starts
    with tilt ``theta0[k]``, rate ``rate0[k]`` and acceleration ``accel0[k]``. Beyond the
    last knot the tilt holds. ``phase_times_s`` are the nominal (sharp-corner) phase
    boundaries: tilt start, forward end, reverse start, reverse end, tracking end.
    """

    knots_s: FloatArray
    jerk: FloatArray
    theta0: FloatArray
    rate0: FloatArray
    accel0: FloatArray
    phase_times_s: dict[str, float]
    peak_tilt_rad: float
    end_tilt_rad: float
    deviations: tuple[str, ...]

    @property
    def duration_s(self) -> float:
        return float(self.knots_s[-1])

    def evaluate(self, tau_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray,
                                                      FloatArray]:
        """Tilt (rad), rate (rad/s), acceleration (rad/s²), jerk (rad/s³) at ``tau_s``."""
        tau = np.asarray(tau_s, dtype=np.float64)
        k = np.clip(np.searchsorted(self.knots_s, tau, side="right") - 1, 0, len(self.jerk) - 1)
        # Before the first knot the tilt holds its start; after the last, its end.
        dt = np.clip(tau, self.knots_s[0], self.knots_s[-1]) - self.knots_s[k]
        j, a0, v0, p0 = self.jerk[k], self.accel0[k], self.rate0[k], self.theta0[k]
        theta = p0 + dt * (v0 + dt * (a0 / 2 + dt * j / 6))
        rate = v0 + dt * (a0 + dt * j / 2)
        accel = a0 + dt * j
        outside = (tau < self.knots_s[0]) | (tau > self.knots_s[-1])
        jerk = np.where(outside, 0.0, j)
        return theta, rate, accel, jerk


def _blend(dv: float, accel: float, jerk: float) -> tuple[list[float], list[float]]:
    """Ruckig: time-optimal rate change by ``dv`` from and to zero acceleration.

    Returns the durations and jerks of its constant-jerk pieces.
    """
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = [0.0]
    inp.current_velocity = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_velocity = [dv]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [abs(dv) + 1.0]
    inp.max_acceleration = [accel]
    inp.max_jerk = [jerk]
    traj = Trajectory(1)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise InfeasiblePour(f"Ruckig could not shape a tilt-rate change of {dv} rad/s: {result}")
    prof = traj.profiles[0][0]
    pieces = [(t, j) for t, j in zip(prof.t, prof.j, strict=True) if t > 0]
    return [t for t, _ in pieces], [j for _, j in pieces]


def tilt_profile(
    params: TiltParams,
    *,
    start_tilt_rad: float,
    max_tilt_rad: float,
    min_tilt_rad: float,
    track_before_s: float,
    track_after_s: float,
    tilt_accel_rad_s2: float,
    tilt_jerk_rad_s3: float,
) -> TiltProfile:
    """The tilt profile of ``params`` (see the module doc for corners and deviations)."""
    deviations: list[str] = []
    th0 = start_tilt_rad
    # Segments: (name, nominal duration, angle change) — rate = change / duration.
    t_fwd, t_rev = params.t_f_s, params.t_r_s
    d_fwd = params.rate_f_rad_s * t_fwd
    if th0 + d_fwd > max_tilt_rad + 1e-12:
        d_fwd = max_tilt_rad - th0
        t_fwd = d_fwd / params.rate_f_rad_s
        deviations.append(
            f"forward tilt reaches max_tilt_rad = {max_tilt_rad:.4g} rad after {t_fwd:.4g} s "
            f"of t_f = {params.t_f_s:.4g} s; held there for the rest"
        )
    peak = th0 + d_fwd
    d_rev = params.rate_r_rad_s * t_rev
    if peak - d_rev < min_tilt_rad - 1e-12:
        d_rev = peak - min_tilt_rad
        t_rev = d_rev / params.rate_r_rad_s
        deviations.append(
            f"reverse tilt reaches min_tilt_rad = {min_tilt_rad:.4g} rad after {t_rev:.4g} s "
            f"of t_r = {params.t_r_s:.4g} s; held there for the rest"
        )
    end = peak - d_rev
    # Constant-rate pieces between corners: [lead, forward, hold-after-clamp+steady,
    # reverse, trail]; durations may be lengthened below, rates follow from the angle.
    names = ["lead-in", "forward tilt", "steady", "reverse tilt", "lead-out"]
    durations = [track_before_s, t_fwd, (params.t_f_s - t_fwd) + params.t_s_s, t_rev,
                 (params.t_r_s - t_rev) + track_after_s]
    angles = [0.0, d_fwd, 0.0, -d_rev, 0.0]
    nominal = list(durations)
    blends: list[tuple[list[float], list[float]]] = []
    for _ in range(6):
        rates = [a / d if d > 0 else 0.0 for a, d in zip(angles, durations, strict=True)]
        blends = [_blend(rates[i + 1] - rates[i], tilt_accel_rad_s2, tilt_jerk_rad_s3)
                  for i in range(4)]
        widths = [sum(b[0]) for b in blends]
        changed = False
        for i in range(5):
            need = (widths[i - 1] / 2 if i > 0 else 0.0) + (widths[i] / 2 if i < 4 else 0.0)
            if durations[i] < need - 1e-12:
                durations[i] = need
                changed = True
        if not changed:
            break
    else:  # pragma: no cover - rates only fall, so the loop settles in a few rounds
        raise InfeasiblePour("tilt profile corners did not settle; tilt limits too low")
    for i, name in enumerate(names):
        if durations[i] > nominal[i] + 1e-12:
            which = "lengthened" if i in (1, 3) else "extended"
            msg = (f"{name} {which} from {nominal[i]:.4g} s to {durations[i]:.4g} s so the "
                   f"tilt-rate changes fit the tilt acceleration/jerk limits "
                   f"({tilt_accel_rad_s2:.4g} rad/s², {tilt_jerk_rad_s3:.4g} rad/s³)")
            if angles[i] != 0.0:
                msg += f"; rate {angles[i] / nominal[i]:.4g} → {angles[i] / durations[i]:.4g} rad/s"
            if i in (1, 2, 3):  # lead-in/out extensions are the cell's, not the learner's
                deviations.append(msg)
    rates = [a / d if d > 0 else 0.0 for a, d in zip(angles, durations, strict=True)]
    corners = np.cumsum(durations)[:4]
    # Assemble pieces: constant-rate stretches and the blends centred on the corners.
    knots: list[float] = [0.0]
    jerks: list[float] = []
    t_now = 0.0
    for i in range(4):
        b_start = corners[i] - sum(blends[i][0]) / 2
        if b_start > t_now + 1e-15:
            jerks.append(0.0)
            knots.append(b_start)
        t_now = b_start
        for dt, j in zip(*blends[i], strict=True):
            t_now += dt
            jerks.append(j)
            knots.append(t_now)
    total = float(np.sum(durations))
    if total > t_now + 1e-15:
        jerks.append(0.0)
        knots.append(total)
    knots_arr = np.array(knots)
    jerk_arr = np.array(jerks)
    n = len(jerk_arr)
    theta0, rate0, accel0 = np.empty(n), np.empty(n), np.empty(n)
    p, v, a = th0, 0.0, 0.0
    for k in range(n):
        theta0[k], rate0[k], accel0[k] = p, v, a
        dt = knots_arr[k + 1] - knots_arr[k]
        j = jerk_arr[k]
        p += dt * (v + dt * (a / 2 + dt * j / 6))
        v += dt * (a + dt * j / 2)
        a += dt * j
    phase_times = {
        "tilt_start": float(corners[0]),
        "forward_end": float(corners[1]),
        "reverse_start": float(corners[2]),
        "reverse_end": float(corners[3]),
        "tracking_end": total,
    }
    return TiltProfile(
        knots_s=knots_arr,
        jerk=jerk_arr,
        theta0=theta0,
        rate0=rate0,
        accel0=accel0,
        phase_times_s=phase_times,
        peak_tilt_rad=float(peak),
        end_tilt_rad=float(end),
        deviations=tuple(deviations),
    )
