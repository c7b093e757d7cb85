"""A trial's recording as time series and as a PNG (``baxter-pour trials show``).

:func:`trial_series` turns a :class:`~baxter_pour.recording.reader.Recording` (the
channels of :mod:`baxter_pour.recording.channels`) into plain numpy arrays on one time
axis, seconds from the stream's start (the plan's t = 0):

- the scale's grams (``/scale/weight``), the plan's phases (``/plan`` ``phases_s``, placed
  at the stream's start) and the settle point (the ``settle`` event, else the last
  reading before the ``/trial`` summary);
- the bottle's tilt (rad, signed towards the pour direction) and the spout-to-cup
  distance (m), planned (``/plan``: ``tilt_rad``, ``spout_in_world - cup_in_world``) and
  measured: forward kinematics of the measured joints (``/arm/left/joint_states``) through
  the same Pinocchio model the planner uses (:func:`trajectories.robot.load_arm`, the
  signed tilt of :func:`trajectories.plan._signed_tilt`), against the cup placed from the
  measured turntable angle (``/turntable/state``) by the cell's geometry
  (:meth:`trajectories.cell.CellGeometry.cup_in_world`: the cup's angle on the table is
  the table's angle);
- the tracking error per joint (rad): measured minus commanded (``/arm/left/command``,
  linearly interpolated to the measured stamps, within the commanded span);
- where the trial stopped and why (an ``abort`` event, or a ``/trial`` summary that is not
  ``ok``).

:func:`plot_series` draws them (matplotlib's Agg canvas, no pyplot state). Tests check the
values of :class:`TrialSeries`, not pixels.
"""

from __future__ import annotations

import logging
import math
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from trajectories.cell import CellGeometry

log = logging.getLogger(__name__)

__all__ = ["TrialSeries", "plot_series", "plot_trial", "trial_series"]

FloatArray = npt.NDArray[np.float64]

#: Topics read (the table of :data:`baxter_pour.recording.channels.CHANNELS`).
PLAN, COMMAND, JOINTS = "/plan", "/arm/left/command", "/arm/left/joint_states"
WEIGHT, TURNTABLE, EVENTS, TRIAL = "/scale/weight", "/turntable/state", "/events", "/trial"

#: The executor's event names (baxter_pour/recording/observer.py's module doc): the stream's
#: start, the scale settled, an abort (``failed`` when nothing moved).
STREAM_START, SETTLED, ABORT = ("stream_start",), ("settled",), ("abort", "failed")
#: The recorder's event when a file reached its cap (baxter_pour/recording/writer.py).
CAPPED = ("recording_capped",)


def _empty(*shape: int) -> FloatArray:
    return np.zeros((0, *shape), dtype=np.float64)


@dataclass
class TrialSeries:
    """What :func:`plot_series` draws; times in s from the stream's start (plan t = 0)."""

    trial_id: str = ""
    status: str = ""
    """The ``/trial`` summary's status ("" when the file has none: cut by a kill)."""
    reason: str = ""
    measured_g: float | None = None
    t0_ns: int = 0
    """The stream's start on the cell's time line (ns): the zero of every time below."""
    weight_t_s: FloatArray = field(default_factory=_empty)
    weight_g: FloatArray = field(default_factory=_empty)
    phases_s: dict[str, tuple[float, float]] = field(default_factory=dict)
    settle_t_s: float | None = None
    settle_g: float | None = None
    plan_t_s: FloatArray = field(default_factory=_empty)
    plan_tilt_rad: FloatArray = field(default_factory=_empty)
    plan_spout_cup_m: FloatArray = field(default_factory=_empty)
    joint_names: tuple[str, ...] = ()
    measured_t_s: FloatArray = field(default_factory=_empty)
    measured_tilt_rad: FloatArray = field(default_factory=_empty)
    measured_spout_cup_m: FloatArray = field(default_factory=_empty)
    error_t_s: FloatArray = field(default_factory=_empty)
    tracking_error_rad: FloatArray = field(default_factory=lambda: _empty(7))
    """(N, joints) measured minus commanded, rad, at ``error_t_s``."""
    stopped_t_s: float | None = None
    """Where an aborted or failed trial stopped (None: it did not, or the file says not)."""
    stop_reason: str = ""
    capped_t_s: float | None = None
    """Where the recording reached its size cap and stopped (None: it did not)."""
    truncated: bool = False
    """The file was cut (no footer: a killed process); the series end where it ends."""
    events: list[tuple[float, str, str, int]] = field(default_factory=list)
    """Every ``/events`` entry: (t_s, name, message, level)."""

    @property
    def stopped(self) -> bool:
        return self.stopped_t_s is not None


# ------------------------------------------------------------------- reading the file


def _topic(rec: Any, topic: str) -> list[tuple[int, dict[str, Any]]]:
    """(log_time_ns, message) of ``topic`` in ``rec`` (a Recording, or a mapping of topic to
    such lists), in log-time order."""
    msgs = rec.messages if hasattr(rec, "messages") else rec
    if callable(msgs):
        msgs = msgs()
    items = list(msgs.get(topic, ()) if isinstance(msgs, Mapping) else ())
    return sorted(items, key=lambda m: m[0])


def _stamp_ns(msg: Mapping[str, Any], default: int) -> int:
    """A foxglove ``time`` ({sec, nsec}) in ns, else ``default``."""
    ts = msg.get("timestamp")
    if isinstance(ts, Mapping) and "sec" in ts:
        return int(ts["sec"]) * 1_000_000_000 + int(ts.get("nsec", 0))
    return default


def _joint_table(msgs: Sequence[tuple[int, dict[str, Any]]], names: Sequence[str] | None
                 ) -> tuple[tuple[str, ...], FloatArray, FloatArray]:
    """foxglove.JointStates messages as (names, stamps ns (N,) int64, positions (N, J) rad), in
    ``names`` order (the first message's when None); messages lacking a joint are skipped."""
    if not msgs:
        return tuple(names or ()), np.zeros(0, dtype=np.int64), _empty(len(names or ()))
    order = tuple(names) if names else tuple(j["name"] for j in msgs[0][1].get("joints", ()))
    t, q = [], []
    for log_ns, m in msgs:
        by_name = {j["name"]: j.get("position") for j in m.get("joints", ())}
        row = [by_name.get(n) for n in order]
        if any(v is None for v in row):
            continue
        t.append(_stamp_ns(m, log_ns))
        q.append(row)
    return order, np.asarray(t, dtype=np.int64), np.asarray(q, dtype=np.float64).reshape(
        -1, len(order))


def _event_text(m: Mapping[str, Any]) -> tuple[str, str, int]:
    return str(m.get("name", "")), str(m.get("message", "")), int(m.get("level", 2) or 2)


def _find_event(events: Iterable[tuple[float, str, str, int]], names: Iterable[str]
                ) -> tuple[float, str, str, int] | None:
    """The first event named one of ``names``."""
    wanted = set(names)
    return next((e for e in events if e[1] in wanted), None)


def _signed_tilt(R: FloatArray, d: FloatArray) -> FloatArray:
    """The bottle axis's tilt from vertical, signed towards the horizontal pour direction
    ``d`` (rad): the planner's definition (trajectories/plan.py ``_signed_tilt``, the spout
    frame's z axis)."""
    z = R[:, :, 2]
    return np.asarray(np.arctan2(z @ d, z[:, 2]), dtype=np.float64)


def _cup_in_world(geometry: CellGeometry, angle_rad: FloatArray) -> FloatArray:
    """The cup opening's centre (N, 3, m, world) with the turntable at ``angle_rad``: the
    formula of :meth:`trajectories.cell.CellGeometry.cup_in_world` with the measured angle
    in place of ``phase + speed * t`` (the cup rides at ``cup_circle_radius_m``)."""
    c = np.asarray(geometry.turntable_centre_in_world_m, dtype=np.float64)
    r = geometry.cup_circle_radius_m
    return np.stack([c[0] + r * np.cos(angle_rad), c[1] + r * np.sin(angle_rad),
                     np.full_like(angle_rad, c[2] + geometry.cup_rim_height_m)], axis=-1)


def trial_series(rec: Any, geometry: CellGeometry | None = None) -> TrialSeries:
    """The time series of a recorded trial (see the module doc). ``geometry``: the cell's
    (the store row's ``cell_config`` geometry; the default cell when None): the bottle of
    the FK and the turntable of the measured cup."""
    geometry = geometry if geometry is not None else CellGeometry()
    s = TrialSeries(truncated=bool(getattr(rec, "truncated", False)))
    plans = _topic(rec, PLAN)
    plan = plans[0][1] if plans else None
    raw_events = [(t, *_event_text(m)) for t, m in _topic(rec, EVENTS)]
    # The zero: the plan's log time (its first sample's, the stream's start); else the
    # stream_start event; else the first message of the file.
    start = _find_event([(float(t), n, msg, lv) for t, n, msg, lv in raw_events],
                        STREAM_START)
    if plans:
        t0_ns = int(plans[0][0])
    elif start is not None:
        t0_ns = int(start[0])
    else:
        firsts = [m[0][0] for m in (_topic(rec, k) for k in (WEIGHT, JOINTS, COMMAND, EVENTS))
                  if m]
        t0_ns = int(min(firsts)) if firsts else 0
    s.t0_ns = t0_ns

    def rel(t_ns: Any) -> Any:
        # In integers first: ns since the epoch do not fit a float64's 53 bits exactly.
        return (np.asarray(t_ns, dtype=np.int64) - t0_ns).astype(np.float64) * 1e-9

    s.events = [(float(rel(t)), n, msg, lv) for t, n, msg, lv in raw_events]

    weights = _topic(rec, WEIGHT)
    s.weight_t_s = rel(np.array([m[0] for m in weights], dtype=np.int64))
    s.weight_g = np.array([float(m[1].get("grams", math.nan)) for m in weights],
                          dtype=np.float64)

    names: tuple[str, ...] | None = None
    if plan is not None:
        s.trial_id = str(plan.get("trial_id", ""))
        s.phases_s = {str(k): (float(v[0]), float(v[1]))
                      for k, v in dict(plan.get("phases_s", {})).items()}
        pt = np.asarray(plan.get("t_s", ()), dtype=np.float64)
        s.plan_t_s = pt - (pt[0] if pt.size else 0.0)
        s.plan_tilt_rad = np.asarray(plan.get("tilt_rad", ()), dtype=np.float64)
        spout = np.asarray(plan.get("spout_in_world", ()), dtype=np.float64).reshape(-1, 3)
        cup = np.asarray(plan.get("cup_in_world", ()), dtype=np.float64).reshape(-1, 3)
        if spout.shape == cup.shape:
            s.plan_spout_cup_m = np.linalg.norm(spout - cup, axis=1)
        names = tuple(plan.get("joint_names", ())) or None

    # Measured: FK of the joint states, cup from the turntable's angle.
    jn, jt, jq = _joint_table(_topic(rec, JOINTS), names)
    s.joint_names = jn
    if jq.shape[0] and jq.shape[1] == 7:
        from trajectories.robot import load_arm

        arm = load_arm(geometry.bottle)
        order = [jn.index(n) for n in arm.joint_names] if set(arm.joint_names) <= set(jn) \
            else list(range(7))
        R, p = arm.spout_fk_batch(jq[:, order])
        s.measured_t_s = jt_s = rel(jt)
        s.measured_tilt_rad = _signed_tilt(R, geometry.pour_direction_in_world)
        table = _topic(rec, TURNTABLE)
        if table:
            tt = rel(np.array([_stamp_ns(m, t) for t, m in table], dtype=np.int64))
            # The state's angle is wrapped to [-π, π]: unwrap before interpolating.
            ang = np.unwrap(np.array([float(m[1]["angle_rad"]) for m in table]))
            cup = _cup_in_world(geometry, np.interp(jt_s, tt, ang))
            inside = (jt_s >= tt[0] - 1e-9) & (jt_s <= tt[-1] + 1e-9)
            dist = np.linalg.norm(p - cup, axis=1)
            dist[~inside] = np.nan  # no extrapolation past the table's own states
            s.measured_spout_cup_m = dist
        else:
            s.measured_spout_cup_m = np.full(jt.shape, np.nan)

    # Tracking error: measured minus commanded at the measured stamps.
    _cn, ct, cq = _joint_table(_topic(rec, COMMAND), jn or names)
    if ct.size >= 2 and jt.size:
        ct_s, jt_s = rel(ct), rel(jt)
        inside = (jt_s >= ct_s[0] - 1e-9) & (jt_s <= ct_s[-1] + 1e-9)
        at = jt_s[inside]
        cmd = np.column_stack([np.interp(at, ct_s, cq[:, j]) for j in range(cq.shape[1])])
        s.error_t_s = at
        s.tracking_error_rad = jq[inside] - cmd
    else:
        s.tracking_error_rad = _empty(len(jn))

    # Settle point, result, where it stopped.
    trials = _topic(rec, TRIAL)
    summary = trials[-1][1] if trials else {}
    s.status = str(summary.get("status", ""))
    s.reason = str(summary.get("reason", "") or "")
    mg = summary.get("measured_g")
    s.measured_g = float(mg) if mg is not None else None
    if not s.trial_id:
        s.trial_id = str(summary.get("trial_id", ""))
    settle = _find_event(s.events, SETTLED)
    if settle is not None and s.weight_t_s.size:
        s.settle_t_s = settle[0]
        k = int(np.searchsorted(s.weight_t_s, settle[0], side="right")) - 1
        s.settle_g = float(s.weight_g[max(k, 0)])
    elif s.measured_g is not None and trials:
        s.settle_t_s, s.settle_g = float(rel(trials[-1][0])), s.measured_g
    capped = _find_event(s.events, CAPPED)
    s.capped_t_s = capped[0] if capped is not None else None
    abort = _find_event(s.events, ABORT)
    ends = s.measured_t_s[-1:].tolist() + s.weight_t_s[-1:].tolist()
    if abort is not None:  # the executor's abort (or refusal) event: where, and why
        s.stopped_t_s, s.stop_reason = abort[0], abort[2] or abort[1]
    elif s.status and s.status != "ok":  # a summary that says it failed, without the event
        s.stopped_t_s = max(ends) if ends else 0.0
        s.stop_reason = s.reason or s.status
    elif s.truncated or (not s.status and s.capped_t_s is None and ends):
        s.stopped_t_s = max(ends) if ends else 0.0
        s.stop_reason = "the recording ends here (cut: the process was killed)" \
            if s.truncated else "the recording has no result"
    return s


# ------------------------------------------------------------------- the figure

#: Shades of the plan's phases (matplotlib's tab10 colours, light).
_PHASE_COLOURS = {
    "approach": "#1f77b4", "lead_in": "#17becf", "forward_tilt": "#2ca02c",
    "steady": "#bcbd22", "reverse_tilt": "#ff7f0e", "lead_out": "#9467bd",
    "return": "#7f7f7f",
}


#: The labelled ticks of the log-scale distance plot (mm).
_DISTANCE_TICKS_MM = (10, 20, 30, 40, 50, 60, 80, 100, 150, 200, 300, 500, 1000)


def plot_series(s: TrialSeries, path: str | Path, *, title: str = "") -> Path:
    """Write the figure of ``s`` to ``path`` (PNG): weight, tilt, spout-to-cup distance,
    tracking error per joint, the phases shaded on each, the settle point and (an aborted,
    failed or cut trial) where and why it stopped."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    fig = Figure(figsize=(11, 12), layout="constrained")
    FigureCanvasAgg(fig)
    ax_w, ax_tilt, ax_d, ax_e = fig.subplots(4, 1, sharex=True)
    for ax in (ax_w, ax_tilt, ax_d, ax_e):
        for name, (a, b) in s.phases_s.items():
            if b > a:
                ax.axvspan(a, b, color=_PHASE_COLOURS.get(name, "#cccccc"), alpha=0.12, lw=0)
        ax.grid(True, alpha=0.3)
        if s.stopped_t_s is not None:
            ax.axvline(s.stopped_t_s, color="red", lw=1.5, ls="--")
        if s.capped_t_s is not None:
            ax.axvline(s.capped_t_s, color="dimgrey", lw=1.2, ls=":")
    # (a) weight
    if s.weight_t_s.size:
        ax_w.plot(s.weight_t_s, s.weight_g, color="k", lw=1.2, label="scale reading")
    if s.settle_t_s is not None and s.settle_g is not None:
        ax_w.plot([s.settle_t_s], [s.settle_g], "o", color="tab:red", ms=8,
                  label=f"settled: {s.settle_g:.1f} g")
    ax_w.set_ylabel("weight on the scale (g)")
    phase_patches = [Patch(color=_PHASE_COLOURS.get(n, "#cccccc"), alpha=0.3,
                           label=n.replace("_", " ")) for n in s.phases_s]
    handles, _labels = ax_w.get_legend_handles_labels()
    ax_w.legend(handles=handles + phase_patches, loc="upper left", fontsize=8, ncol=3,
                title="plan phases shaded", title_fontsize=8)
    # (b) tilt and distance
    if s.plan_t_s.size and s.plan_tilt_rad.size == s.plan_t_s.size:
        ax_tilt.plot(s.plan_t_s, s.plan_tilt_rad, color="tab:blue", lw=1.0, ls="--",
                     label="planned")
    if s.measured_t_s.size:
        ax_tilt.plot(s.measured_t_s, s.measured_tilt_rad, color="tab:blue", lw=1.4,
                     label="measured (FK of the joint states)")
    ax_tilt.set_ylabel("bottle tilt (rad)")
    _legend(ax_tilt)
    if s.plan_t_s.size and s.plan_spout_cup_m.size == s.plan_t_s.size:
        ax_d.plot(s.plan_t_s, s.plan_spout_cup_m * 1e3, color="tab:green", lw=1.0, ls="--",
                  label="planned")
    if s.measured_t_s.size and np.isfinite(s.measured_spout_cup_m).any():
        ax_d.plot(s.measured_t_s, s.measured_spout_cup_m * 1e3, color="tab:green", lw=1.4,
                  label="measured (FK spout vs cup from the turntable angle)")
    ax_d.set_ylabel("spout to cup, log scale (mm)")
    ax_d.set_yscale("log")
    ax_d.yaxis.set_major_locator(FixedLocator(_DISTANCE_TICKS_MM))
    ax_d.yaxis.set_major_formatter(ScalarFormatter())
    ax_d.yaxis.set_minor_formatter(NullFormatter())
    _legend(ax_d)
    # (c) tracking error
    if s.error_t_s.size:
        for j, name in enumerate(s.joint_names):
            ax_e.plot(s.error_t_s, s.tracking_error_rad[:, j] * 1e3, lw=1.0, label=name)
    _legend(ax_e, ncol=7)
    ax_e.set_ylabel("tracking error,\nmeasured − commanded (mrad)")
    ax_e.set_xlabel("time from the stream's start (s)")
    if s.stopped_t_s is not None:
        ax_w.annotate("stopped", xy=(s.stopped_t_s, 0.5), xycoords=("data", "axes fraction"),
                      xytext=(4, 0), textcoords="offset points", ha="left", color="red",
                      fontsize=9, rotation=90, va="center")
    head = title or f"trial {s.trial_id or '?'}"
    verdict = (f"{s.measured_g:.1f} g" if s.measured_g is not None and s.status == "ok"
               else (s.status or ("cut by a kill" if s.truncated else "no result")))
    sub = f"{head}: {verdict}"
    if s.stopped_t_s is not None:
        sub += "\n" + textwrap.fill(f"stopped at {s.stopped_t_s:.2f} s: "
                                    f"{_short(s.stop_reason, 300)}", 110)
    if s.capped_t_s is not None:
        sub += f"\nthe recording reached its size cap at {s.capped_t_s:.2f} s: nothing after"
    fig.suptitle(sub, fontsize=11, color="red" if s.stopped_t_s is not None else "black")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    return out


def _legend(ax: Any, ncol: int = 1) -> None:
    """The axes' legend, or a note that it has nothing to show (a trial never planned or
    never streamed, a file cut before it)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8, ncol=ncol)
    else:
        ax.text(0.5, 0.5, "nothing recorded", transform=ax.transAxes, ha="center",
                va="center", color="grey")


def _short(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def plot_trial(rec: Any, path: str | Path, *, geometry: CellGeometry | None = None,
               title: str = "") -> TrialSeries:
    """:func:`trial_series` of ``rec`` drawn to ``path``; the series."""
    s = trial_series(rec, geometry)
    plot_series(s, path, title=title)
    return s
