"""The live view: a foxglove-sdk WebSocket server that shows the running cell.

Sources are the cell's own link streams (:mod:`drivers.link.keys`), so the view works
alike for the embedded cell of ``learn``/``campaign``, a ``cell --sim`` process and a robot
cell: ``pour/<cell>/arm/<limb>/state`` (:class:`~drivers.link.messages.JointState`),
``pour/<cell>/scale/weight`` (:class:`~drivers.link.messages.WeightReading`) and
``pour/<cell>/turntable/state`` (:class:`~drivers.link.messages.TurntableState`); plus the
pours that ``learn``/``campaign`` complete (:meth:`LiveView.pour_done`, the library).

Served channels (see :data:`VIEW_CHANNELS` and docs/view.md):

- the joint states (``foxglove.JointStates``, JSON, the recording's layout) and
  ``/scale/weight`` / ``/turntable/state`` (JSON, the recording's schemas);
- ``/tf`` (``foxglove.FrameTransforms``, protobuf through the SDK's typed channel): every
  URDF link from forward kinematics (:mod:`baxter_pour.view.kinematics`);
- ``/robot_description``: the URDF as ``{"data": urdf}`` (the field layout of ROS's
  ``std_msgs/String``, which Foxglove's URDF layer reads from a topic), its meshes served
  by the SDK's asset handler (``package://`` URIs, fetched by the client with the
  ws-protocol's ``fetchAsset``);
- ``/scene`` (``foxglove.SceneUpdate``): turntable, cup (from the turntable's angle and
  :class:`~trajectories.cell.CellGeometry`) and the bottle at the gripper;
- ``/library`` (JSON): every pour of the learner's library so far (parameters and grams)
  and the latest one, for the Plot and Raw Messages panels.

The server has its own :class:`foxglove.Context` (never the global one), so two views (or
tests) share nothing. Zenoh callbacks only decode, convert and log to the SDK's channels
(which queue per client and drop the oldest data message for a slow client: the SDK's
``message_backlog_size``), so the view never blocks the cell. It shares the process (and
the GIL) with an embedded simulated cell, whose trial streams run several times faster
than real time: each stream is served at most :attr:`ViewConfig.stream_max_hz` a second of
wall time (the rest dropped before decoding) and ``/tf`` and ``/scene`` at most
:attr:`ViewConfig.scene_max_hz`.

External facts: the schemas' names and field layouts are Foxglove's
(https://docs.foxglove.dev/docs/visualization/message-schemas/); the wire protocol is
foxglove/ws-protocol (docs/spec.md: text JSON ``serverInfo``/``advertise``/``subscribe``,
binary message data frames ``0x01 | u32 subscription id | u64 log time ns | payload``),
spoken by foxglove-sdk 0.30's server under the subprotocol ``foxglove.sdk.v1`` only (the
Foxglove app offers it; a client offering only the legacy ``foxglove.websocket.v1`` is
refused with HTTP 400, seen with websockets 17).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import foxglove
import numpy as np
import pinocchio as pin
import zenoh
from foxglove import channels as fc
from foxglove import messages as fm

from baxter_pour.errors import CommandError
from baxter_pour.recording.channels import (
    arm_status_message,
    joint_states_message,
    timestamp,
    turntable_message,
    weight_message,
)
from baxter_pour.view import ViewConfig
from baxter_pour.view.channels import SCENE_TOPIC, TF_TOPIC, VIEW_CHANNELS
from baxter_pour.view.kinematics import WORLD_FRAME, RobotKinematics
from drivers.link import keys
from drivers.link.errors import LinkError
from drivers.link.messages import JointState, TurntableState, WeightReading, decode
from trajectories.cell import CellGeometry
from trajectories.robot import load_arm
from trajectories.tilt import TILT_PARAM_NAMES

if TYPE_CHECKING:
    from baxter_pour.trial import TrialOutcome
    from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["LiveView", "geometry_of"]

#: Weight readings kept between two polls of the view (the newest; a real scale's 100 Hz
#: needs 2 per poll at 60 Hz, a fast simulated trial drops the rest).
_WEIGHT_RING = 16


def _ts(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _quat_xyzw(rotation: np.ndarray) -> fm.Quaternion:
    q = pin.Quaternion(rotation)
    return fm.Quaternion(x=float(q.x), y=float(q.y), z=float(q.z), w=float(q.w))


def _vec(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _pose(position: Sequence[float], rotation: np.ndarray | None = None) -> fm.Pose:
    rot = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0) if rotation is None else _quat_xyzw(rotation)
    return fm.Pose(position=_vec(position), orientation=rot)


class LiveView:
    """The live view of cell ``cell`` whose streams ``session`` reaches.

    ``geometry``: the cell's (the cup and turntable are drawn from it; default: the
    default cell's). Use as a context manager, or :meth:`start` then :meth:`close`."""

    def __init__(self, session: LinkSession, cell: str, config: ViewConfig | None = None, *,
                 geometry: CellGeometry | None = None, limb: str = "left") -> None:
        self.session = session
        self.cell = keys.validate_name(cell, "cell")
        self.limb = limb
        self.config = config if config is not None else ViewConfig()
        self.geometry = geometry if geometry is not None else CellGeometry()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._kin: RobotKinematics | None = None
        self._arm = load_arm(self.geometry.bottle)
        self._server: Any = None
        self._context: foxglove.Context | None = None
        self._json: dict[str, foxglove.Channel] = {}
        self._tf: Any = None
        self._scene: Any = None
        self._subs: dict[str, zenoh.Subscriber[Any]] = {}
        self._thread: threading.Thread | None = None
        self._last_scene = -math.inf
        self._table_angle_rad = float(self.geometry.turntable_phase_rad)
        self._last_q: tuple[list[str], list[float]] | None = None
        self._pours: list[dict[str, Any]] = []
        self._asset_root: Path | None = None
        self.errors = 0
        self.received: dict[str, int] = {"joint_states": 0, "weight": 0, "turntable": 0}

    # -- life ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port the server listens on (the bound one when configured 0)."""
        if self._server is None:
            raise CommandError("the live view is not started")
        return int(self._server.port)

    @property
    def url(self) -> str:
        return self.config.url(self.port)

    def start(self) -> Self:
        if self._server is not None:
            return self
        self._kin = RobotKinematics()
        # package://example-robot-data/robots/... → <share>/example-robot-data/robots/...
        # (the URDF is <share>/example-robot-data/robots/baxter_description/urdf/baxter.urdf).
        self._asset_root = self._kin.path.parents[4]
        self._context = ctx = foxglove.Context()
        for ch in VIEW_CHANNELS:
            self._json[ch.topic] = foxglove.Channel(
                ch.topic, schema=foxglove.Schema(name=ch.schema_name,
                                                 encoding=ch.schema_encoding,
                                                 data=ch.schema_bytes()),
                message_encoding=ch.message_encoding, context=ctx)
        self._tf = fc.FrameTransformsChannel(TF_TOPIC, context=ctx)
        self._scene = fc.SceneUpdateChannel(SCENE_TOPIC, context=ctx)
        try:
            self._server = foxglove.start_server(
                name=f"{self.config.name} {self.cell}", host=self.config.host,
                port=self.config.port, context=ctx, asset_handler=self._asset)
        except Exception as exc:  # the SDK raises RuntimeError for a port in use
            self._close_channels()
            raise CommandError(f"--view {self.config.host}:{self.config.port}: cannot "
                               f"listen: {exc}") from None
        try:
            # Ring channels (Zenoh keeps the newest samples, in Rust), drained by this
            # view's thread: a Zenoh callback would take the GIL for every sample, and
            # an embedded sim cell's trial streams thousands a second (with callbacks a
            # pour took 2-3 times as long; tests/profile_live_view.py, docs/view.md).
            raw = self.session.raw
            self._subs = {
                "joint_states": raw.declare_subscriber(
                    keys.arm_state(self.cell, self.limb), zenoh.handlers.RingChannel(1)),
                "weight": raw.declare_subscriber(
                    keys.scale_weight(self.cell), zenoh.handlers.RingChannel(_WEIGHT_RING)),
                "turntable": raw.declare_subscriber(
                    keys.turntable_state(self.cell), zenoh.handlers.RingChannel(1)),
            }
            self._stop.clear()
            self._thread = threading.Thread(target=self._run,
                                            name=f"live-view-{self.cell}", daemon=True)
            self._thread.start()
        except BaseException:
            self.close()
            raise
        log.info("live view of cell %s on %s", self.cell, self.url)
        return self

    def close(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        subs, self._subs = self._subs, {}
        if self.session.is_open:
            for sub in subs.values():
                sub.undeclare()
        server, self._server = self._server, None
        if server is not None:
            server.stop()
        self._close_channels()

    def _close_channels(self) -> None:
        for ch in (*self._json.values(), self._tf, self._scene):
            if ch is not None:
                ch.close()
        self._json, self._tf, self._scene, self._context = {}, None, None, None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the learner's library --------------------------------------------------------
    def pour_done(self, trial_id: str, params: Sequence[float],
                  outcome: TrialOutcome) -> None:
        """A pour of ``learn``/``campaign`` came back: add it to ``/library`` and send it."""
        self.add_pour(trial_id, params, outcome.measured_g, str(outcome.status),
                      int(outcome.finished_ns))
        self._send_library()

    def add_pour(self, trial_id: str, params: Sequence[float], measured_g: float | None,
                 status: str, finished_ns: int) -> None:
        """One pour of the library (grams; None: not measured); a trial id seen before
        replaces its pour."""
        pour: dict[str, Any] = {"trial_id": trial_id, "status": status,
                                "finished": timestamp(max(0, int(finished_ns)))}
        if measured_g is not None and math.isfinite(measured_g):
            pour["measured_g"] = float(measured_g)  # optional: absent when not measured
        pour.update({n: float(v) for n, v in zip(TILT_PARAM_NAMES, params, strict=True)})
        with self._lock:
            self._pours = [p for p in self._pours if p["trial_id"] != trial_id]
            self._pours.append(pour)

    def library(self) -> dict[str, Any]:
        """The ``/library`` message now."""
        with self._lock:
            pours = list(self._pours)
        msg: dict[str, Any] = {"timestamp": timestamp(time.time_ns()),
                               "param_names": list(TILT_PARAM_NAMES), "count": len(pours),
                               "pours": pours}
        if pours:
            msg["latest"] = pours[-1]  # optional: absent before the first pour
        return msg

    # -- sources (the view's thread) ---------------------------------------------------
    def _decoded(self, sample: zenoh.Sample, cls: type[Any]) -> Any:
        try:
            return decode(sample.payload.to_bytes(), cls)
        except LinkError as exc:
            self.errors += 1
            if self.errors <= 3:
                log.warning("live view: dropped a %s on %s: %s", cls.__name__,
                            sample.key_expr, exc)
            return None

    def _log(self, topic: str, msg: dict[str, Any], t_ns: int) -> None:
        ch = self._json.get(topic)
        if ch is not None:
            ch.log(msg, log_time=t_ns)

    def _on_arm(self, sample: zenoh.Sample) -> None:
        state: JointState | None = self._decoded(sample, JointState)
        if state is None:
            return
        self.received["joint_states"] += 1
        t = state.stamp_ns
        self._log(VIEW_CHANNELS.joint_states.topic,
                  joint_states_message(t, state.names, state.positions_rad,
                                       state.velocities_rad_s, state.efforts_nm), t)
        self._log(VIEW_CHANNELS.arm_status.topic, arm_status_message(state, t), t)
        with self._lock:
            self._last_q = (list(state.names), list(state.positions_rad))
        self._maybe_scene(state.stamp_ns)

    def _on_weight(self, sample: zenoh.Sample) -> None:
        reading: WeightReading | None = self._decoded(sample, WeightReading)
        if reading is None:
            return
        self.received["weight"] += 1
        self._log(VIEW_CHANNELS.weight.topic, weight_message(reading), reading.stamp_ns)

    def _on_table(self, sample: zenoh.Sample) -> None:
        table: TurntableState | None = self._decoded(sample, TurntableState)
        if table is None:
            return
        self.received["turntable"] += 1
        self._log(VIEW_CHANNELS.turntable.topic, turntable_message(table), table.stamp_ns)
        with self._lock:
            self._table_angle_rad = table.angle_rad
        self._maybe_scene(table.stamp_ns)

    # -- /tf and /scene ----------------------------------------------------------------
    def _maybe_scene(self, t_ns: int) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last_scene < 1.0 / self.config.scene_max_hz or self._kin is None:
                return
            self._last_scene = now
            try:
                self._send_scene(t_ns)
            except Exception as exc:  # a view never disturbs the cell; say it once
                self.errors += 1
                if self.errors <= 3:
                    log.warning("live view: no /tf or /scene update: %s: %s",
                                type(exc).__name__, exc)

    def _send_scene(self, t_ns: int) -> None:
        """Under the lock: ``/tf`` from the last joint state, ``/scene`` from it and the
        turntable's angle."""
        assert self._kin is not None
        stamp = _ts(t_ns)
        entities = [self._table_entity(stamp)]
        if self._last_q is not None:
            names, q = self._last_q
            transforms = [
                fm.FrameTransform(timestamp=stamp, parent_frame_id=t.parent,
                                  child_frame_id=t.child, translation=_vec(t.translation_m),
                                  rotation=fm.Quaternion(x=t.rotation_xyzw[0],
                                                         y=t.rotation_xyzw[1],
                                                         z=t.rotation_xyzw[2],
                                                         w=t.rotation_xyzw[3]))
                for t in self._kin.transforms(names, q)]
            if self._tf is not None:
                self._tf.log(fm.FrameTransforms(transforms=transforms), log_time=t_ns)
            arm_q = self._kin.configuration(names, q)  # full model's q → the arm's 7
            left = [arm_q[self._kin._idx_q[n]] for n in self._arm.joint_names]
            entities.append(self._bottle_entity(stamp, left))
        if self._scene is not None:
            self._scene.log(fm.SceneUpdate(entities=entities), log_time=t_ns)

    def _table_entity(self, stamp: fm.Timestamp) -> fm.SceneEntity:
        g = self.geometry
        c = np.asarray(g.turntable_centre_in_world_m, dtype=float)
        a = self._table_angle_rad
        cup = (c[0] + g.cup_circle_radius_m * math.cos(a),
               c[1] + g.cup_circle_radius_m * math.sin(a), c[2] + 0.5 * g.cup_rim_height_m)
        disc = 0.01  # the turntable's top is at the centre's z: a 1 cm disc below it
        return fm.SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id="cell",
            cylinders=[
                fm.CylinderPrimitive(
                    pose=_pose((c[0], c[1], c[2] - 0.5 * disc)),
                    size=_vec((2 * g.turntable_radius_m, 2 * g.turntable_radius_m, disc)),
                    bottom_scale=1.0, top_scale=1.0,
                    color=fm.Color(r=0.4, g=0.4, b=0.45, a=1.0)),
                fm.CylinderPrimitive(
                    pose=_pose(cup),
                    size=_vec((2 * g.cup_opening_radius_m, 2 * g.cup_opening_radius_m,
                               g.cup_rim_height_m)),
                    bottom_scale=1.0, top_scale=1.0,
                    color=fm.Color(r=0.2, g=0.5, b=0.9, a=0.6))])

    def _bottle_entity(self, stamp: fm.Timestamp, q_left: Sequence[float]) -> fm.SceneEntity:
        b = self.geometry.bottle
        pose = self._arm.frame_pose(np.asarray(q_left, dtype=float), "bottle")
        # The bottle frame is at the grasp point on the bottle's axis (z up the bottle):
        # its centre is half the height above the bottom, grasp_height_m above it.
        centre = pose.act(np.array([0.0, 0.0, 0.5 * b.height_m - b.grasp_height_m]))
        return fm.SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id="bottle",
            cylinders=[fm.CylinderPrimitive(
                pose=_pose(centre, pose.rotation),
                size=_vec((2 * b.radius_m, 2 * b.radius_m, b.height_m)),
                bottom_scale=1.0, top_scale=b.neck_radius_m / b.radius_m,
                color=fm.Color(r=0.9, g=0.6, b=0.2, a=0.8))])

    # -- latched channels ---------------------------------------------------------------
    def _send_library(self) -> None:
        self._log(VIEW_CHANNELS.library.topic, self.library(), time.time_ns())

    def _poll(self) -> None:
        """The newest samples of each stream (every weight reading still in the ring)."""
        handlers = (("joint_states", self._on_arm), ("weight", self._on_weight),
                    ("turntable", self._on_table))
        for stream, handle in handlers:
            sub = self._subs.get(stream)
            while sub is not None and (sample := sub.try_recv()) is not None:
                handle(sample)

    def _run(self) -> None:
        """The view's thread: the streams every ``1 / stream_max_hz`` s, and
        ``/robot_description``, ``/library`` and the scene again every
        ``latched_period_s`` (a client that connects later gets them too)."""
        assert self._kin is not None
        urdf = {"data": self._kin.urdf}
        period = 1.0 / self.config.stream_max_hz
        next_latched = time.monotonic()
        while not self._stop.wait(period):
            try:
                self._poll()
                if time.monotonic() >= next_latched:
                    next_latched = time.monotonic() + self.config.latched_period_s
                    now = time.time_ns()
                    self._log(VIEW_CHANNELS.robot_description.topic, urdf, now)
                    self._send_library()
                    with self._lock:
                        if time.monotonic() - self._last_scene > self.config.latched_period_s:
                            self._last_scene = time.monotonic()
                            self._send_scene(now)
            except Exception as exc:  # the view goes on; a cell is never disturbed
                self.errors += 1
                if self.errors <= 3:
                    log.warning("live view: %s: %s", type(exc).__name__, exc)

    # -- assets (the URDF's meshes) -----------------------------------------------------
    def _asset(self, uri: str) -> bytes | None:
        """The bytes of ``package://example-robot-data/...`` under the installed
        example-robot-data share directory; None (the client is told "not found") for any
        other URI or a path outside it."""
        prefix = "package://"
        root = self._asset_root
        if root is None or not uri.startswith(prefix):
            return None
        path = (root / uri[len(prefix):]).resolve()
        if not path.is_relative_to(root.resolve()) or not path.is_file():
            log.info("live view: asset %s not served", uri)
            return None
        return path.read_bytes()


def geometry_of(info: Mapping[str, Any]) -> CellGeometry | None:
    """The cell geometry of a cell's description (its ``geometry`` fields), if any."""
    fields = info.get("geometry")
    if not fields:
        return None
    try:
        return CellGeometry.from_mapping(fields)
    except Exception as exc:
        log.warning("live view: the cell's geometry is unreadable (%s): drawing the "
                    "default cell", exc)
        return None
