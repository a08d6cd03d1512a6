"""Rerun visualisation of the record stream, live or from the database.

:class:`RerunLogger` is an :class:`~wam_gad.records.EpisodeSink` — the same
stream the database recorder consumes — so it shows an episode while it
runs (``RecordEpisodes(env, db, rerun=RerunLogger.spawn())``) and replays a
stored one (:func:`log_episode`, ``wam db replay <id>``). One Rerun
recording per episode, its recording id the experiment uuid.

What is logged (entity paths):

=======================================  =====================================================
``/robot/<urdf name>/...``               the robot from its URDF (``wam_description.urdf
                                         .to_urdf(load(arm), hand="full")``), static
``/robot/joint_transforms/<joint>``      per-joint Transform3D from q (arm, at
                                         ``transform_rate_hz``) and from the hand samples
``/robot/tool_frame``                    axes of the tool frame (frame n+1, the palm)
``/world/table``                         the table top (box, from the scene description)
``/world/camera``                        the tracking camera's frame (the calibration's T_cam_base)
``/world/tool/actual``, ``desired``      the tool position from q and from qdes (forward
                                         kinematics), and at the episode's end both paths
                                         as lines (``/world/tool_path/*``)
``/world/objects/<name>``                trackable pose (Transform3D, base -> object frame)
``/world/objects/<name>/geometry``       the object's shape at its tracked pose
``/world/objects/<name>/markers_*``      m_b (object frame), m_a and m_e (base frame)
``/world/markers/raw``                   raw markers of each tracking frame
``/plots/position/joint<j>``             q vs qdes            (Figs. 2.10, 2.11)
``/plots/velocity/joint<j>``             qd vs qddes          (Figs. 2.10, 2.11)
``/plots/torque/joint<j>``               tau
``/plots/cartesian/w<c>``                w vs wdes            (Fig. 2.12; Cartesian ticks only)
``/plots/cartesian_velocity/w<c>``       wd vs wddes
``/plots/hand/*``, ``/plots/env/*``      finger positions/velocities/strain; reward
``/world/contacts/*``                    the hand's contacts with the object: points by finger,
                                         normals (into the object) and forces, each env step;
                                         an estimated one's uncertainty (a sphere of position_sd)
``/world/grasp/cones``                   the friction cones' edges at the hold (the episode's end)
``/plots/grasp/*``                       contacts per step and their ε (GraspIt!'s, L1, 8 edges)
``/experiment``, ``/events``             metadata text, episode events
=======================================  =====================================================

The actual Cartesian vector w is not in the feedback packet (B.4.2 carries
only wdes/wddes); it is computed here from q by the D-H forward kinematics
of the robot description (eq. 2.2): the tool position along the axis the
mode selects (B.4.1 position mask) and the axis-angle K̂θ of the tool
orientation, both in base coordinates; wd is [ṗ_axis, θ̇, 0, 0] by finite
differences, matching wddes's layout (B.4.1).

Timelines: ``time`` (controller/episode seconds, a duration) everywhere and
``tick`` (block number) on controller data.
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .analysis.grasp import EDGES, contact_quality, contacts_of, summarise_grasp
from .analysis.quality import contact_wrenches
from .records import (CONTACT_PARTS, ControllerTicks, EnvSteps, ExperimentInfo, GraspContacts, HandSamples, Outcome,
                      Record, TrackingFrames, cartesian_axis, cartesian_width, is_cartesian)
from .viewer import GRPC_PORT, LOOPBACK, WEB_PORT, WebViewer
from wam_description import load
from wam_description.dh import DHChain
from wam_description.objects import OBJECTS
from wam_description.scene import SceneConfig, table_z
from wam_description.urdf import to_urdf

APPLICATION_ID = "wam_gad"
_AXIS = "xyz"
EYE = (1.9, -1.6, 0.7)                 # the 3-D view's eye and target, base frame (m)
LOOK_AT = (0.35, 0.0, -0.25)
_OBJECT_COLOUR = [200, 60, 50]
_TOOL_COLOURS = {"actual": [30, 120, 220], "desired": [240, 160, 20]}     # the tool from q and from qdes
_PART_COLOURS = {"f1": [230, 60, 60], "f2": [60, 190, 60], "f3": [60, 110, 240], "palm": [170, 170, 170]}
NORMAL_LENGTH = 0.03     # m drawn per unit normal
FORCE_SCALE = 0.005      # m drawn per N of contact force
CONE_LENGTH = 0.025      # m drawn per friction-cone edge (unit normal force)


# --------------------------------------------------------------------------- kinematics

def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """Axis-angle K̂θ (k, 3) of rotation matrices R (k, 3, 3), θ in [0, π].

    Through the unit quaternion by Shepperd's method (numerically safe for
    every angle, including θ near π), vectorised; written here rather than
    taken from scipy.spatial.transform because importing scipy.spatial
    costs ~0.8 s, too much for a live logger's first step."""
    R = np.asarray(R, np.float64)
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr], axis=1)
    best = diag.argmax(axis=1)
    q = np.empty((R.shape[0], 4))  # x, y, z, w
    for i in range(3):  # a diagonal element is largest
        m = best == i
        if m.any():
            j, k = (i + 1) % 3, (i + 2) % 3
            Rm = R[m]
            r = np.sqrt(np.maximum(1.0 + 2.0 * Rm[:, i, i] - tr[m], 0.0))
            q[m, i] = r / 2
            q[m, j] = (Rm[:, j, i] + Rm[:, i, j]) / (2 * r)
            q[m, k] = (Rm[:, k, i] + Rm[:, i, k]) / (2 * r)
            q[m, 3] = (Rm[:, k, j] - Rm[:, j, k]) / (2 * r)
    m = best == 3  # the trace is largest
    if m.any():
        Rm = R[m]
        r = np.sqrt(np.maximum(1.0 + tr[m], 0.0))
        q[m, 3] = r / 2
        q[m, 0] = (Rm[:, 2, 1] - Rm[:, 1, 2]) / (2 * r)
        q[m, 1] = (Rm[:, 0, 2] - Rm[:, 2, 0]) / (2 * r)
        q[m, 2] = (Rm[:, 1, 0] - Rm[:, 0, 1]) / (2 * r)
    q[q[:, 3] < 0] *= -1.0  # w >= 0: the angle in [0, π]
    v, w = q[:, :3], q[:, 3]
    n = np.linalg.norm(v, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(n > 1e-12, 2.0 * np.arctan2(n, w) / n, 2.0 / w)
    return v * scale[:, None]


def cartesian_w(T_tool: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The thesis's 4-vector w for each tick: tool position along ``axis``
    (0/1/2) and axis-angle K̂θ of the tool orientation (B.4.1)."""
    p = T_tool[np.arange(len(axis)), axis, 3]
    return np.column_stack([p, rotvec_from_matrix(T_tool[:, :3, :3])])


# --------------------------------------------------------------------------- blueprint

def default_blueprint(n_joints: int = 4, *, robot_root: str = "/robot") -> rrb.Blueprint:
    """3-D scene on the left; on the right one tab per thesis figure, one
    time-series view per joint (q vs qdes, qd vs qddes, tau) and per
    Cartesian component (w vs wdes)."""
    joints = range(1, n_joints + 1)

    def grid(kind: str, title: str, names: list[str]) -> rrb.Grid:
        return rrb.Grid(*[rrb.TimeSeriesView(origin=f"/plots/{kind}/{nm}", name=f"{title} {nm}") for nm in names],
                        name=title)

    jn = [f"joint{j}" for j in joints]
    wn = [f"w{c}" for c in range(1, cartesian_width(n_joints) + 1)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/", contents=["/robot/**", "/world/**"], name="robot and objects",
                              spatial_information=rrb.SpatialInformation(target_frame="base", show_axes=True),
                              # the whole workcell, from in front of the table and above it (base frame, m)
                              eye_controls=rrb.EyeControls3D(position=EYE, look_target=LOOK_AT, eye_up=(0, 0, 1))),
            rrb.Tabs(
                grid("position", "q vs qdes", jn),
                grid("velocity", "qd vs qddes", jn),
                grid("torque", "tau", jn),
                grid("cartesian", "w vs wdes", wn),
                grid("cartesian_velocity", "wd vs wddes", wn),
                rrb.Vertical(rrb.TimeSeriesView(origin="/plots/hand", name="hand"),
                             rrb.TimeSeriesView(origin="/plots/env", name="env"),
                             rrb.TimeSeriesView(origin="/plots/grasp", name="grasp"),
                             rrb.TextDocumentView(origin="/experiment", name="experiment"), name="hand, env"),
            ),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline="time"),
    )


# --------------------------------------------------------------------------- logger

class RerunLogger:
    """Log episodes to Rerun. Build one with :meth:`spawn` (a local viewer),
    :meth:`save` (an ``.rrd`` file per episode), :meth:`serve` (a gRPC server
    plus web viewer) or ``RerunLogger(sink=callable)`` for any other set-up
    (``sink(recording, blueprint)`` attaches each new recording).

    ``transform_rate_hz`` bounds the rate of the 3-D robot transforms (None,
    the default: every controller tick, as the plots; the
    plots keep every tick). Batches are sent to Rerun at most every
    ``batch_s`` seconds of wall time (and at the episode end): one columnar
    send per entity for many environment steps keeps the logger's cost well
    below the simulation's.
    """

    def __init__(self, sink=None, *, application_id: str = APPLICATION_ID, transform_rate_hz: float | None = None,
                 batch_s: float = 0.1, keep_alive: bool = False, flush_timeout_s: float = 10.0):
        self._sink = sink
        self.flush_timeout_s = float(flush_timeout_s)
        # serve mode: a recording that is disconnected (or collected) shuts its
        # gRPC server down, so ended recordings are kept until close()
        self._keep_alive = keep_alive
        self._kept: list[rr.RecordingStream] = []
        self.batch_s = float(batch_s)
        self._pending: list[Record] = []
        self._last_send = 0.0
        self.application_id = application_id
        self.transform_rate_hz = None if transform_rate_hz is None else float(transform_rate_hz)
        self.recording: rr.RecordingStream | None = None
        self.paths: list[Path] = []
        self._tmp = tempfile.TemporaryDirectory(prefix="gad-rerun-")
        self._episode = 0
        self.served_url: str | None = None
        self._viewer: WebViewer | None = None

    # ---------------------------------------------------------------- sinks
    @classmethod
    def spawn(cls, *, port: int = GRPC_PORT, **kw: Any) -> RerunLogger:
        """Spawn (or reuse) a native viewer on ``port``. The ``rerun``
        executable is looked up in PATH, then next to this Python (a venv
        that is not activated still finds the viewer its rerun-sdk ships)."""
        import shutil
        import sys

        exe = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))

        def attach(rec: rr.RecordingStream, bp: rrb.Blueprint) -> None:
            rr.spawn(port=port, default_blueprint=bp, recording=rec, executable_path=exe)
        return cls(attach, **kw)

    @classmethod
    def save(cls, path: str | os.PathLike, **kw: Any) -> RerunLogger:
        """Save each episode to an ``.rrd``: ``path`` for the first; later
        ones to ``<stem>-2.rrd``, ... (or ``path`` formatted with
        ``{episode}`` / ``{uuid}`` if it contains them)."""
        path = Path(path)
        logger: RerunLogger

        def attach(rec: rr.RecordingStream, bp: rrb.Blueprint) -> None:
            k, uuid = logger._episode, logger._uuid
            if "{" in str(path):
                p = Path(str(path).format(episode=k, uuid=uuid))
            else:
                p = path if k == 1 else path.with_name(f"{path.stem}-{k}{path.suffix}")
            p.parent.mkdir(parents=True, exist_ok=True)
            rec.save(p, default_blueprint=bp)
            logger.paths.append(p)

        logger = cls(attach, **kw)
        return logger

    @classmethod
    def serve(cls, *, bind: str = LOOPBACK, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT, **kw: Any) -> RerunLogger:
        """Stream the episodes into Rerun's web viewer on ``bind``
        (loopback by default; :class:`wam_gad.viewer.WebViewer`): open
        ``served_url`` in a browser. :meth:`close` stops the viewer."""
        viewer = WebViewer(bind=bind, web_port=web_port, grpc_port=grpc_port).start()

        def attach(rec: rr.RecordingStream, bp: rrb.Blueprint) -> None:
            rec.connect_grpc(viewer.grpc_url, default_blueprint=bp)

        logger = cls(attach, keep_alive=True, **kw)
        logger._viewer = viewer
        logger.served_url = viewer.url()
        return logger

    # ---------------------------------------------------------------- EpisodeSink
    def begin(self, info: ExperimentInfo) -> None:
        self._episode += 1
        self._uuid = info.uuid
        self.info = info
        self._n = info.dof
        self._tick_count = 0
        self._stride = 1 if self.transform_rate_hz is None else \
            max(1, int(round((info.control_rate_hz or 1000.0) / self.transform_rate_hz)))
        self._last_w: tuple[float, np.ndarray] | None = None
        self._seen_trackables: set[str] = set()
        self._contacts: list[GraspContacts] = []
        self._touched: set[float] = set()      # instants with contacts (they come before their step)
        rec = rr.RecordingStream(self.application_id, recording_id=info.uuid)
        self.recording = rec
        self._robot = self._load_robot(info)
        bp = default_blueprint(info.dof or (self._robot[0].dof if self._robot else 4))
        if self._sink is not None:
            self._sink(rec, bp)
        self._log_static(info)

    def set_initial_observation(self, observation: Any) -> None:
        pass  # the state is in the ticks; the observation is env-specific

    def write(self, record: Record) -> None:
        self._pending.append(record)
        now = time.monotonic()
        if now - self._last_send >= self.batch_s:
            self._send()
            self._last_send = now

    def _send(self) -> None:
        pending, self._pending = self._pending, []
        by_type: dict[type, list] = {}
        for r in pending:
            by_type.setdefault(type(r), []).append(r)
        for tk in _runs(by_type.get(ControllerTicks, []), lambda b: b.n_joints):
            self._ticks(ControllerTicks.concat(tk))
        for fr in by_type.get(TrackingFrames, []):
            self._tracking(fr)
        if by_type.get(HandSamples):
            self._hand(HandSamples.concat(by_type[HandSamples]))
        if by_type.get(GraspContacts) or by_type.get(EnvSteps):
            steps = EnvSteps.concat(by_type[EnvSteps]) if by_type.get(EnvSteps) else None
            self._contacts_of(GraspContacts.concat(by_type.get(GraspContacts, [])), steps)
        if by_type.get(EnvSteps):
            self._steps(EnvSteps.concat(by_type[EnvSteps]))

    def end(self, outcome: Outcome) -> None:
        rec = self.recording
        if rec is None:
            return
        self._send()
        self._hold()
        if self._robot is not None:
            for which, colour in _TOOL_COLOURS.items():
                pts = self._tool_path[which]
                if pts:
                    rec.log(f"world/tool_path/{which}", rr.LineStrips3D([np.concatenate(pts)], colors=[colour],
                                                                         radii=0.002), rr.CoordinateFrame("base"),
                            static=True)
        rec.log("events", rr.TextLog(f"episode ended: {Outcome.parse(outcome).value}"))
        # bounded: a viewer that died (no display, closed window) must not hang the episode end
        rec.flush(timeout_sec=self.flush_timeout_s)
        if self._keep_alive:
            self._kept.append(rec)
        else:
            rec.disconnect()
        self.recording = None

    def close(self) -> None:
        """End an open episode (``incomplete``) and shut down every sink."""
        if self.recording is not None:
            self.end(Outcome.INCOMPLETE)
        for rec in self._kept:
            rec.disconnect()
        self._kept.clear()
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self._tmp.cleanup()

    # ---------------------------------------------------------------- static
    def _load_robot(self, info: ExperimentInfo):
        if info.robot is None:
            return None
        try:
            from rerun.urdf import UrdfTree

            robot = load(info.robot, with_hand=True if info.with_hand is None else bool(info.with_hand))
            path = Path(self._tmp.name) / f"{info.robot}-{self._episode}.urdf"
            path.write_text(to_urdf(robot, hand="full"))
            tree = UrdfTree.from_file_path(path, entity_path_prefix="robot")
            return robot, tree, DHChain.from_robot(robot)
        except Exception as e:  # an unknown arm still gets its plots
            warnings.warn(f"robot {info.robot!r}: no 3-D model ({e})", stacklevel=3)
            return None

    def _log_static(self, info: ExperimentInfo) -> None:
        rec = self.recording
        rec.log("world", rr.CoordinateFrame("base"), static=True)
        if self._robot is not None:
            robot, tree, _ = self._robot
            tree.log_urdf_to_recording(rec)
            rec.log("robot/tool_frame", rr.CoordinateFrame("tool"), rr.TransformAxes3D(0.1), static=True)
            self._log_scene(info, robot)
        n = info.dof or (self._robot[0].dof if self._robot else 0)
        for j in range(1, n + 1):
            rec.log(f"plots/position/joint{j}", rr.SeriesLines(names=[f"q{j}", f"qdes{j}"]), static=True)
            rec.log(f"plots/velocity/joint{j}", rr.SeriesLines(names=[f"qd{j}", f"qddes{j}"]), static=True)
            rec.log(f"plots/torque/joint{j}", rr.SeriesLines(names=[f"tau{j}"]), static=True)
        for c in range(1, cartesian_width(n) + 1 if n else 5):
            rec.log(f"plots/cartesian/w{c}", rr.SeriesLines(names=[f"w{c}", f"wdes{c}"]), static=True)
            rec.log(f"plots/cartesian_velocity/w{c}", rr.SeriesLines(names=[f"wd{c}", f"wddes{c}"]), static=True)
        lines = [f"# experiment {info.uuid}", "", f"* type: {info.experiment_type}",
                 f"* description: {info.description}", f"* source: {info.source.value}",
                 f"* robot: {info.robot} ({info.dof} DOF), controller: {info.controller}",
                 f"* object: {info.object}, policy: {info.policy}", f"* env: {info.env_id} seed {info.seed}",
                 f"* created: {info.created_at}"]
        rec.log("experiment", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_scene(self, info: ExperimentInfo, robot) -> None:
        """The workcell around the robot: the table, the camera, the object's shape."""
        rec = self.recording
        sc = SceneConfig()
        tz = table_z(robot)
        (hx, hy), (cx, cy) = sc.table_half, sc.table_center_xy
        rec.log("world/table", rr.Boxes3D(centers=[[cx, cy, tz - sc.table_thickness / 2]],
                                          half_sizes=[[hx, hy, sc.table_thickness / 2]], colors=[[170, 130, 90]],
                                          fill_mode="solid"), rr.CoordinateFrame("base"), static=True)
        if info.calibration is not None:
            T = np.asarray(info.calibration.T_cam_base)       # camera coordinates -> base: the camera's pose
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3], parent_frame="base",
                                                   child_frame="camera"), rr.TransformAxes3D(0.2), static=True)
        obj = (info.robot_config or {}).get("object")
        if obj:
            name, size = obj["name"], obj["size"]
            frame = rr.CoordinateFrame(f"object:{name}")
            if name in OBJECTS:         # the library's surface, its convex parts together
                V, F = OBJECTS[name].surface_mesh()
                shape = rr.Mesh3D(vertex_positions=V, triangle_indices=F, albedo_factor=_OBJECT_COLOUR)
            else:                       # an object this version does not know: its recorded bounding box
                shape = rr.Boxes3D(half_sizes=[size if len(size) == 3 else [max(size)] * 3],
                                   colors=[_OBJECT_COLOUR], fill_mode="solid")
            rec.log(f"world/objects/{name}/geometry", shape, frame, static=True)
        self._tool_path: dict[str, list[np.ndarray]] = {which: [] for which in _TOOL_COLOURS}
        for which, colour in _TOOL_COLOURS.items():
            rec.log(f"world/tool/{which}", rr.CoordinateFrame("base"), rr.Points3D.from_fields(colors=[colour],
                                                                                             radii=[0.008]), static=True)

    # ---------------------------------------------------------------- streams
    def _ticks(self, tk: ControllerTicks) -> None:
        k = len(tk)
        if not k:
            return
        rec, n = self.recording, tk.n_joints
        if self._n is None:
            self._n = n
        times = [rr.TimeColumn("time", duration=tk.t), rr.TimeColumn("tick", sequence=tk.block)]

        def scalars(path: str, *series: np.ndarray) -> None:
            X = np.column_stack(series)
            rec.send_columns(path, indexes=times,
                             columns=rr.Scalars.columns(scalars=X.reshape(-1)).partition(np.full(k, X.shape[1])))

        for j in range(n):
            scalars(f"plots/position/joint{j + 1}", tk.q[:, j], tk.qdes[:, j])
            scalars(f"plots/velocity/joint{j + 1}", tk.qd[:, j], tk.qddes[:, j])
            scalars(f"plots/torque/joint{j + 1}", tk.tau[:, j])
        if self._robot is None:
            self._tick_count += k
            return
        robot, tree, kin = self._robot
        # Cartesian w vs wdes on the ticks in Cartesian mode
        cart = np.array([is_cartesian(m) for m in tk.mode])
        if cart.any():
            idx = np.flatnonzero(cart)
            t = tk.t[idx]
            width = tk.wdes.shape[1]
            if width == 4:
                # the 4-DOF arm: the selected position axis and K̂θ; rates of the position and of θ (B.4.2)
                axis = np.array([cartesian_axis(m) for m in tk.mode[idx]])
                w = cartesian_w(kin.tool(tk.q[idx]), axis)
                theta = np.linalg.norm(w[:, 1:], axis=1)
                if len(idx) > 1:
                    wd_p, wd_th = np.gradient(w[:, 0], t), np.gradient(theta, t)
                else:
                    wd_p = wd_th = np.zeros(1)
                    if self._last_w is not None and t[0] > self._last_w[0]:
                        dt = t[0] - self._last_w[0]
                        wd_p = (w[:, 0] - self._last_w[1][0]) / dt
                        wd_th = (theta - np.linalg.norm(self._last_w[1][1:])) / dt
                wd = np.column_stack([wd_p, wd_th, np.zeros(len(idx)), np.zeros(len(idx))])
            else:
                # the 7-DOF arm: the tool position and rotation vector, and their rates
                T = kin.tool(tk.q[idx])
                w = np.column_stack([T[:, :3, 3], rotvec_from_matrix(T[:, :3, :3])])
                if len(idx) > 1:
                    wd = np.gradient(w, t, axis=0)
                elif self._last_w is not None and t[0] > self._last_w[0]:
                    wd = (w - self._last_w[1]) / (t[0] - self._last_w[0])
                else:
                    wd = np.zeros_like(w)
            self._last_w = (float(t[-1]), w[-1])
            ct = [rr.TimeColumn("time", duration=t), rr.TimeColumn("tick", sequence=tk.block[idx])]
            for c in range(width):
                for kind, act, des in (("cartesian", w, tk.wdes), ("cartesian_velocity", wd, tk.wddes)):
                    X = np.column_stack([act[:, c], des[idx, c]])
                    rec.send_columns(f"plots/{kind}/w{c + 1}", indexes=ct,
                                     columns=rr.Scalars.columns(scalars=X.reshape(-1)).partition(np.full(len(idx), 2)))
        # per-link transforms, downsampled for the 3-D view
        sel = np.flatnonzero((np.arange(k) + self._tick_count) % self._stride == 0)
        self._tick_count += k
        if not len(sel):
            return
        st = [rr.TimeColumn("time", duration=tk.t[sel]), rr.TimeColumn("tick", sequence=tk.block[sel])]
        for which, q in (("actual", tk.q[sel]), ("desired", tk.qdes[sel])):
            p = kin.tool(q)[:, :3, 3]
            self._tool_path[which].append(p)
            rec.send_columns(f"world/tool/{which}", indexes=st,
                             columns=rr.Points3D.columns(positions=p).partition(np.ones(len(sel), int)))
        for j in range(n):
            joint = tree.get_joint_by_name(f"j{j + 1}")
            if joint is not None:
                rec.send_columns(f"robot/joint_transforms/j{j + 1}", indexes=st,
                                 columns=joint.compute_transform_columns(tk.q[sel, j], clamp=False))

    def _tracking(self, fr: TrackingFrames) -> None:
        rec = self.recording
        for j in range(len(fr)):
            rec.set_time("time", duration=float(fr.t[j]))
            rec.log("world/markers/raw", rr.Points3D(fr.raw_markers[j], radii=0.004, colors=[200, 200, 200]),
                    rr.CoordinateFrame("base"))
            for tr in fr.trackables:
                name = tr.name
                if name not in self._seen_trackables:
                    self._seen_trackables.add(name)
                    rec.log(f"world/objects/{name}/markers_base", rr.Points3D(tr.marker_base, radii=0.005,
                            colors=[255, 160, 0]), rr.CoordinateFrame(f"object:{name}"), static=True)
                q = tr.quaternion[j]
                if tr.tracked[j] and np.isfinite(q).all():
                    rec.log(f"world/objects/{name}", rr.Transform3D(
                        translation=tr.position[j], quaternion=rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]]),
                        parent_frame="base", child_frame=f"object:{name}"), rr.TransformAxes3D(0.05))
                rec.log(f"world/objects/{name}/markers_actual", rr.Points3D(tr.marker_actual[j], radii=0.003,
                        colors=[0, 200, 0]), rr.CoordinateFrame("base"))
                rec.log(f"world/objects/{name}/markers_expected", rr.Points3D(tr.marker_expected[j], radii=0.003,
                        colors=[200, 0, 200]), rr.CoordinateFrame("base"))
                if np.isfinite(tr.marker_error[j]).all() and tr.marker_error[j].size:
                    rec.log(f"plots/tracking/{name}/mean_marker_error", rr.Scalars(float(np.mean(tr.marker_error[j]))))
        rec.reset_time()

    def _hand(self, h: HandSamples) -> None:
        k = len(h)
        if not k:
            return
        rec = self.recording
        times = [rr.TimeColumn("time", duration=h.t)]
        for path, X in (("plots/hand/position", h.position), ("plots/hand/velocity", h.velocity),
                        ("plots/hand/strain", h.strain)):
            rec.send_columns(path, indexes=times,
                             columns=rr.Scalars.columns(scalars=X.reshape(-1)).partition(np.full(k, X.shape[1])))
        for t, cmd in zip(h.t, h.command):
            if cmd is not None:
                rec.set_time("time", duration=float(t))
                rec.log("events", rr.TextLog(f"hand command {cmd!r}"))
                rec.reset_time()
        if self._robot is None:
            return
        _, tree, _ = self._robot
        drive = {"f1_inner": h.position[:, 0], "f2_inner": h.position[:, 1], "f3_inner": h.position[:, 2],
                 "f1_spread": h.position[:, 3]}
        for joint in tree.joints():
            m = joint.mimic
            if joint.name in drive:
                values = drive[joint.name]
            elif m is not None and m.joint in drive:
                values = m.multiplier * drive[m.joint] + m.offset
            else:
                continue
            if np.isfinite(values).all():
                rec.send_columns(f"robot/joint_transforms/{joint.name}", indexes=times,
                                 columns=joint.compute_transform_columns(values, clamp=False))

    def _contacts_of(self, gc: GraspContacts, steps: EnvSteps | None) -> None:
        """Each instant's contacts, and the view cleared at steps without any."""
        rec = self.recording
        if len(gc):
            self._contacts.append(gc)
        touched = set(gc.times().tolist())
        self._touched |= touched
        for t in sorted(touched | (set(steps.t.tolist()) if steps is not None else set())):
            rec.set_time("time", duration=float(t))
            if t not in self._touched:
                rec.log("world/contacts", rr.Clear(recursive=True))
                rec.log("plots/grasp/contacts", rr.Scalars(0.0))
                continue
            if t not in touched:
                continue                               # drawn with its contacts, in an earlier batch
            c = gc.at(t)
            colours = [_PART_COLOURS[f] for f in c.finger]
            rec.log("world/contacts/points", rr.Points3D(c.position, radii=0.004, colors=colours,
                                                         labels=list(c.link)), rr.CoordinateFrame("base"))
            rec.log("world/contacts/normals", rr.Arrows3D(origins=c.position - NORMAL_LENGTH * c.normal,
                                                          vectors=NORMAL_LENGTH * c.normal, colors=colours,
                                                          radii=0.001), rr.CoordinateFrame("base"))
            rec.log("world/contacts/forces", rr.Arrows3D(origins=c.position, vectors=FORCE_SCALE * c.force,
                                                         colors=[[250, 200, 0]], radii=0.0015),
                    rr.CoordinateFrame("base"))
            # an estimated contact (the real path's) is somewhere in this sphere: its position_sd
            sd = np.nan_to_num(c.position_sd)
            if (sd > 0).any():
                rec.log("world/contacts/uncertainty", rr.Ellipsoids3D(
                    centers=c.position[sd > 0], radii=sd[sd > 0], colors=[colours[i] for i in np.flatnonzero(sd > 0)],
                    line_radii=0.0004), rr.CoordinateFrame("base"))
            rec.log("plots/grasp/contacts", rr.Scalars(float(len(c))))
            rec.log("plots/grasp/epsilon", rr.Scalars(contact_quality(c).epsilon))
        rec.reset_time()

    def _hold(self) -> None:
        """The friction cones at the hold, and the grasp's summary as an event."""
        gc = GraspContacts.concat(self._contacts)
        summary = summarise_grasp(gc)
        if summary is None:
            return
        rec = self.recording
        hold = gc.at(summary.t_hold)
        edges = [w[:EDGES, :3] for w in contact_wrenches(contacts_of(hold), hold.center[0], float(hold.length[0]),
                                                         EDGES)]
        origins = np.concatenate([np.repeat(p[None], len(e), 0) for p, e in zip(hold.position, edges)])
        colours = [_PART_COLOURS[f] for f, e in zip(hold.finger, edges) for _ in range(len(e))]
        rec.set_time("time", duration=summary.t_hold)
        # each edge drawn from outside the object onto the contact: the cone the finger may push within
        vectors = CONE_LENGTH * np.concatenate(edges)
        rec.log("world/grasp/cones", rr.Arrows3D(origins=origins - vectors, vectors=vectors, colors=colours,
                                                 radii=0.0008), rr.CoordinateFrame("base"))
        rec.log("events", rr.TextLog(
            f"grasp at t = {summary.t_hold:.2f} s: {summary.contacts} contacts "
            f"({', '.join(f'{p} {summary.per_finger[p]}' for p in CONTACT_PARTS)}), epsilon {summary.epsilon:.4f}, "
            f"volume {summary.volume:.3g}{'' if summary.force_closure else ', no force closure'}"))
        rec.reset_time()

    def _steps(self, s: EnvSteps) -> None:
        k = len(s)
        if not k:
            return
        self.recording.send_columns("plots/env/reward", indexes=[rr.TimeColumn("time", duration=s.t)],
                                    columns=rr.Scalars.columns(scalars=s.reward))


def _runs(batches: list, key) -> list[list]:
    """Consecutive batches with the same key (ticks of one arm concatenate)."""
    out: list[list] = []
    for b in batches:
        if out and key(out[-1][-1]) == key(b):
            out[-1].append(b)
        else:
            out.append([b])
    return out


def log_episode(episode, logger: RerunLogger) -> None:
    """Log a stored :class:`~wam_gad.db.Episode` through ``logger`` (the
    database replay path: the same code as live logging)."""
    logger.begin(episode.info)
    if episode.ticks is not None:
        logger.write(episode.ticks)
    logger.write(episode.tracking)
    logger.write(episode.hand)
    logger.write(episode.contacts)
    logger.write(episode.steps)
    logger.end(episode.record.outcome)


def replay_from_database(db, experiment_id: int | str, *, save: str | os.PathLike | None = None,
                         spawn: bool = False, serve: bool = False, bind: str = LOOPBACK, web_port: int = WEB_PORT,
                         grpc_port: int = GRPC_PORT) -> RerunLogger:
    """``wam db replay``: load an experiment and log it to Rerun (a file,
    a native viewer, or the web viewer on ``bind``)."""
    if save is not None:
        logger = RerunLogger.save(save)
    elif serve:
        logger = RerunLogger.serve(bind=bind, web_port=web_port, grpc_port=grpc_port)
    elif spawn:
        logger = RerunLogger.spawn()
    else:
        raise ValueError("choose one of save=, spawn=True, serve=True")
    log_episode(db.load_episode(experiment_id), logger)
    return logger
