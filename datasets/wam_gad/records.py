"""The episode record stream: typed, columnar batches that every producer
(simulated environment, real-robot bridge) hands to every consumer (database
recorder, Rerun logger).

One episode is

    ExperimentInfo                      once, when the episode begins
    ControllerTicks | TrackingFrames |  any number, in any interleaving,
    HandSamples | GraspContacts |       each a batch of k samples
    EnvSteps
    Outcome                             once, when the episode ends

Batches carry numpy arrays (k rows each) so that a 1 kHz controller hands
over one object per environment step, not one Python object per tick.

What each batch holds is the thesis's data (§3.4.2, Appendix B.3, B.4.2):

* :class:`ControllerTicks` — the arm feedback packet (Table B.5) of every
  control cycle, at the full control rate: block number, the desired
  Cartesian values ``wdes``/``wddes`` (NaN outside Cartesian mode, B.4.2),
  ``qdes``/``qddes``, ``q``/``qd`` and ``tau``, plus the controller time and
  control mode.
* :class:`TrackingFrames` — ``trackData`` of the experiment struct (B.3):
  per frame the frame-updated flag and the raw markers; per trackable its
  position, orientation, marker base positions m_b, actual markers m_a,
  expected markers m_e (eq. 3.17) and marker errors m_err (eq. 3.18).
* :class:`HandSamples` — BarrettHand finger positions, strain and the
  supervisory commands sent (§2.6, B.4.3).
* :class:`GraspContacts` — the hand's contacts with the object (issue 18):
  where, the normal, the force, the link and the friction of each, with the
  object's centre and size, so that the grasp's quality follows from them.
* :class:`EnvSteps` — Gymnasium steps: action, reward, flags, observation.

Every batch validates itself on construction and raises
:class:`~wam_gad.errors.RecordError` naming the field that is wrong.
"""

from __future__ import annotations

import enum
import functools
import uuid as uuid_mod
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone
from typing import Any, Protocol, Union

import numpy as np
from wamctl import Mode

from .errors import RecordError

MAX_JOINTS = 7  #: the 7-DOF WAM; the 4-DOF arm uses the first four columns
CARTESIAN_WIDTH = 6  #: the database's wdes/wddes columns: the widest arm's Cartesian set point
FINGERS = 4  #: BarrettHand motors F1, F2, F3 and spread
STRAIN_GAUGES = 3  #: one strain gauge per finger


class Outcome(str, enum.Enum):
    """How an experiment ended. ``INCOMPLETE`` until the recorder closes it,
    so a crashed or killed recording says so in the database."""

    SUCCESS = "success"
    FAILURE = "failure"
    ABORTED = "aborted"
    INCOMPLETE = "incomplete"

    @classmethod
    def parse(cls, value: str | Outcome) -> Outcome:
        try:
            return cls(value)
        except ValueError:
            raise RecordError(f"outcome must be one of {[o.value for o in cls]}, got {value!r}") from None


class Source(str, enum.Enum):
    """Where the data came from."""

    SIM = "sim"
    REAL = "real"

    @classmethod
    def parse(cls, value: str | Source) -> Source:
        try:
            return cls(value)
        except ValueError:
            raise RecordError(f"source must be 'sim' or 'real', got {value!r}") from None


def cartesian_width(n_joints: int) -> int:
    """The Cartesian set point's width: the 4-DOF arm's 4 values (the selected
    position axis and the axis-angle K̂θ, B.4.1-B.4.2), a 6- or 7-DOF arm's
    full pose (position and rotation vector)."""
    return 4 if n_joints < 6 else 6


def is_cartesian(mode: int) -> bool:
    """A tick of a Cartesian move or of the Cartesian impedance (eq. 2.27).
    A record's mode is the controller's (``wamctl.Mode``, defined once in the
    C++ core) in bits 0-2; bits 3-4, if set, are a Cartesian position axis as
    in the packet id (B.4.1). A value that is no mode is not Cartesian."""
    return int(mode) & 0b111 in (Mode.CARTESIAN, Mode.IMPEDANCE)


def cartesian_axis(mode: int) -> int | None:
    """The controlled position axis of a Cartesian move (0 = x, 1 = y, 2 = z),
    from the position-mask bits 3-4 of the packet id (B.4.1); ``None`` for
    other modes. A Cartesian mode id without mask bits is read as x."""
    if not is_cartesian(mode):
        return None
    mask = (int(mode) >> 3) & 0b11
    return (mask - 1) if mask else 0


# --------------------------------------------------------------------------- helpers

def _array(name: str, value: Any, dtype: Any, ndim: int, *, record: str) -> np.ndarray:
    """A read-only copy: a record owns its data, so a producer that reuses
    its buffers for the next step (a C++ core, a UDP receiver) cannot change
    what was already handed over."""
    try:
        a = np.array(value, dtype=dtype, copy=True, order="C")
    except (TypeError, ValueError) as e:
        raise RecordError(f"{record}.{name}: cannot convert to {np.dtype(dtype).name} array: {e}") from None
    if a.ndim != ndim:
        raise RecordError(f"{record}.{name}: expected a {ndim}-D array, got shape {a.shape}")
    a.flags.writeable = False
    return a


def _check_rows(record: str, k: int, **arrays: np.ndarray) -> None:
    for name, a in arrays.items():
        if a.shape[0] != k:
            raise RecordError(f"{record}.{name}: has {a.shape[0]} rows, expected {k} (one per sample)")


def _own(v: Any) -> Any:
    """A private copy of an action/observation value (arrays copied)."""
    if isinstance(v, np.ndarray):
        return v.copy()
    if isinstance(v, Mapping):
        return {k: _own(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return tuple(_own(x) for x in v)
    if isinstance(v, list):
        return [_own(x) for x in v]
    return v


def _set(obj: Any, **values: Any) -> None:
    for k, v in values.items():
        object.__setattr__(obj, k, v)


def _equal(a: Any, b: Any) -> bool:
    """Equal contents, NaN == NaN (NaN is the records' "not applicable")."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    return bool(a == b)


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


class _Batch:
    """What every batch shares: read access by field name as well as by
    attribute (``ticks["q"]`` is ``ticks.q``; ``keys()``, ``dict(batch)``), as
    an environment's ``info`` is read, and equality of contents with NaN ==
    NaN, so that a repeated seeded episode gives equal records (Gymnasium's
    ``check_env`` compares infos). ``len()`` is the number of samples. The
    fields are the dataclass's."""

    __slots__ = ()

    def keys(self) -> tuple[str, ...]:
        return _field_names(type(self))

    def __contains__(self, key: object) -> bool:
        return key in self.keys()

    def __getitem__(self, key: str) -> Any:
        if not isinstance(key, str) or key not in self.keys():
            raise KeyError(f"{type(self).__name__} has no field {key!r}; its fields: {', '.join(self.keys())}")
        return getattr(self, key)

    def __iter__(self):
        raise TypeError(f"a {type(self).__name__} is not iterable: read its fields by name (keys(): "
                        f"{', '.join(self.keys())})")

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_equal(getattr(self, k), getattr(other, k)) for k in self.keys())

    __hash__ = None  # type: ignore[assignment]


# --------------------------------------------------------------------------- metadata

@dataclass(frozen=True)
class Calibration:
    """The camera-to-base calibration (§3.3, B.3 calibration struct).

    ``T_cam_base`` is ``tformData.Tcamwam``: the homogeneous transform taking
    tracking-camera coordinates into robot base coordinates, estimated by
    non-linear least squares; ``err_mean``/``err_max`` are the mean and
    maximum residual distances (footnote 21) and ``residual`` the final
    residual vector f(x). ``q`` holds the joint configurations visited and
    ``p_cam`` the marker positions seen in camera coordinates at each
    (the struct's ``q`` and ``pcam``); ``tracked_markers`` and
    ``marker_failures`` are the struct's ``trackedMarkers`` and
    ``markerFailures``; ``marker3`` the marker on link 3 (the M-th marker).
    The struct's ``stage``/``step``/``waitStart`` are the calibration
    procedure's run-time state and go to ``procedure``.
    """

    T_cam_base: np.ndarray
    err_mean: float
    err_max: float
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    p_cam: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    tracked_markers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    marker3: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    marker_failures: int = 0
    procedure: dict = field(default_factory=dict)
    uuid: str = field(default_factory=lambda: uuid_mod.uuid4().hex)
    created_at: datetime | None = None

    def __post_init__(self) -> None:
        T = _array("T_cam_base", self.T_cam_base, np.float64, 2, record="Calibration")
        if T.shape != (4, 4):
            raise RecordError(f"Calibration.T_cam_base: expected shape (4, 4), got {T.shape}")
        if not np.allclose(T[3], (0, 0, 0, 1)):
            raise RecordError("Calibration.T_cam_base: last row must be (0, 0, 0, 1) (a homogeneous transform)")
        _set(self, T_cam_base=T, err_mean=float(self.err_mean), err_max=float(self.err_max),
             residual=np.asarray(self.residual, dtype=np.float64),
             q=np.asarray(self.q, dtype=np.float64), p_cam=np.asarray(self.p_cam, dtype=np.float64),
             tracked_markers=np.asarray(self.tracked_markers, dtype=np.float64),
             marker3=np.asarray(self.marker3, dtype=np.float64),
             marker_failures=int(self.marker_failures), procedure=dict(self.procedure))


#: what an environment episode's record must say (issue 14): the robot, its
#: controller and the policy that acted; refused at reset without them
REQUIRED_EPISODE_FIELDS = ("robot", "dof", "with_hand", "controller", "gains", "control_rate_hz", "policy")


@dataclass(frozen=True)
class ExperimentInfo:
    """One experiment's metadata (§3.4.2: "one set of meta data for each
    experiment"; B.3), given once when the episode begins.

    ``created_at`` (UTC) is filled in by the recorder when it is ``None``.
    ``env_id``/``env_kwargs``/``seed``/``reset_options`` are what
    :func:`wam_gad.replay.commands` needs to rebuild the environment;
    ``env_module`` is imported first if the id is not registered.
    ``handedness`` is the coordinate-frame handedness of the stored tracking
    data: always "right" once tracking data is in base coordinates (§3.2).
    """

    experiment_type: str = "grasp"
    description: str = ""
    source: Source = Source.SIM
    robot: str | None = None
    dof: int | None = None
    with_hand: bool | None = None
    robot_config: dict = field(default_factory=dict)
    controller: str | None = None
    gains: dict = field(default_factory=dict)
    control_rate_hz: float | None = None
    env_id: str | None = None
    env_module: str | None = None
    env_kwargs: dict = field(default_factory=dict)
    seed: int | None = None
    reset_options: dict | None = None
    policy: str | None = None
    object: str | None = None
    handedness: str = "right"
    calibration: Calibration | None = None
    extra: dict = field(default_factory=dict)
    replay_of: int | None = None
    study: str | None = None           #: the uuid of the grasp study this episode belongs to
    study_cell: dict | None = None     #: its cell of the study's grid (object, policy, seed, ...)
    uuid: str = field(default_factory=lambda: uuid_mod.uuid4().hex)
    created_at: datetime | None = None

    def __post_init__(self) -> None:
        _set(self, source=Source.parse(self.source))
        if isinstance(self.calibration, Mapping):   # as an environment's info gives it
            try:
                _set(self, calibration=Calibration(**self.calibration))
            except TypeError as e:
                raise RecordError(f"ExperimentInfo.calibration: {e} (the fields of Calibration: "
                                  f"{', '.join(f.name for f in fields(Calibration))})") from None
        if self.dof is not None and not (1 <= int(self.dof) <= MAX_JOINTS):
            raise RecordError(f"ExperimentInfo.dof: must be 1..{MAX_JOINTS}, got {self.dof}")
        if self.handedness not in ("right", "left"):
            raise RecordError(f"ExperimentInfo.handedness: 'right' or 'left', got {self.handedness!r}")
        if self.control_rate_hz is not None and not (self.control_rate_hz > 0):
            raise RecordError(f"ExperimentInfo.control_rate_hz: must be > 0, got {self.control_rate_hz}")
        if self.created_at is not None and self.created_at.tzinfo is None:
            raise RecordError("ExperimentInfo.created_at: must be timezone-aware (UTC)")

    def missing(self, names: Iterable[str]) -> list[str]:
        """Those of ``names`` that are unset (None, or an empty mapping)."""
        return [n for n in names if getattr(self, n) is None or getattr(self, n) == {}]

    def with_updates(self, **changes: Any) -> ExperimentInfo:
        """A copy with some fields replaced (unknown names are refused)."""
        known = {f.name for f in fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise RecordError(f"ExperimentInfo: unknown field(s) {sorted(unknown)}")
        return replace(self, **changes)


# --------------------------------------------------------------------------- controller

TICK_VECTOR_FIELDS = ("q", "qd", "qdes", "qddes", "tau")
TICK_CARTESIAN_FIELDS = ("wdes", "wddes")
TICK_KEYS = ("t", "block", "mode", *TICK_VECTOR_FIELDS, *TICK_CARTESIAN_FIELDS)


@dataclass(frozen=True, eq=False)
class ControllerTicks(_Batch):
    """k consecutive controller ticks (Table B.5 plus time and mode).

    =========  ========  =====================================================
    field      shape     meaning (units)
    =========  ========  =====================================================
    t          (k,)      controller time of the tick (s)
    block      (k,)      block number, the control-cycle count (B.4.2)
    mode       (k,)      the controller's mode of the tick (``wamctl.Mode``)
    q, qd      (k, n)    joint positions (rad), velocities (rad/s)
    qdes       (k, n)    desired joint positions (rad)
    qddes      (k, n)    desired joint velocities (rad/s)
    tau        (k, n)    applied joint torques (N·m)
    wdes       (k, c)    desired Cartesian values (NaN outside Cartesian mode,
                         B.4.2); c = :func:`cartesian_width`: 4 on the 4-DOF
                         arm (position along the selected axis (m) and the
                         axis-angle K̂θ (rad)), 6 on the 7-DOF arm (tool
                         position (m) and rotation vector (rad))
    wddes      (k, c)    their rates (m/s, rad/s); NaN outside Cartesian mode
    =========  ========  =====================================================

    An environment's ``info["controller_ticks"]`` is one; so is what the
    database stores and loads.
    """

    t: np.ndarray
    block: np.ndarray
    mode: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdes: np.ndarray
    qddes: np.ndarray
    wdes: np.ndarray
    wddes: np.ndarray
    tau: np.ndarray

    def __post_init__(self) -> None:
        r = "ControllerTicks"
        t = _array("t", self.t, np.float64, 1, record=r)
        k = t.shape[0]
        block = _array("block", self.block, np.int64, 1, record=r)
        mode = _array("mode", self.mode, np.int64, 1, record=r)
        vec = {f: _array(f, getattr(self, f), np.float64, 2, record=r) for f in TICK_VECTOR_FIELDS}
        cart = {f: _array(f, getattr(self, f), np.float64, 2, record=r) for f in TICK_CARTESIAN_FIELDS}
        _check_rows(r, k, block=block, mode=mode, **vec, **cart)
        n = vec["q"].shape[1]
        if not 1 <= n <= MAX_JOINTS:
            raise RecordError(f"{r}.q: {n} joints; the database holds 1..{MAX_JOINTS}")
        for f, a in vec.items():
            if a.shape[1] != n:
                raise RecordError(f"{r}.{f}: {a.shape[1]} columns, expected {n} (one per joint, as q)")
        c = cartesian_width(n)
        for f, a in cart.items():
            if a.shape[1] != c:
                raise RecordError(f"{r}.{f}: {a.shape[1]} columns, expected {c} (the Cartesian set point of a "
                                  f"{n}-joint arm, B.4.2)")
        _set(self, t=t, block=block, mode=mode, **vec, **cart)

    @property
    def n_joints(self) -> int:
        return self.q.shape[1]

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | ControllerTicks) -> ControllerTicks:
        """From ``info["controller_ticks"]``: a batch (returned as it is), or a
        dict of arrays with exactly the keys t, block, mode, q, qd, qdes,
        qddes, wdes, wddes, tau."""
        if isinstance(d, cls):
            return d
        missing = [k for k in TICK_KEYS if k not in d]
        extra = [k for k in d if k not in TICK_KEYS]
        if missing or extra:
            raise RecordError(f"controller_ticks: missing keys {missing}, unknown keys {extra}; "
                              f"expected {list(TICK_KEYS)}")
        return cls(**{k: d[k] for k in TICK_KEYS})

    def as_mapping(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in TICK_KEYS}

    @classmethod
    def empty(cls, n: int) -> ControllerTicks:
        z, c = np.zeros((0, n)), np.zeros((0, cartesian_width(n)))
        return cls(t=np.zeros(0), block=np.zeros(0, np.int64), mode=np.zeros(0, np.int64), q=z, qd=z,
                   qdes=z, qddes=z, wdes=c, wddes=c, tau=z)

    @classmethod
    def concat(cls, batches: Sequence[ControllerTicks], n: int | None = None) -> ControllerTicks:
        """One batch of several (of one arm); validated batches need no
        second validation, so the fresh arrays are adopted as they are."""
        if not batches:
            return cls.empty(n or 1)
        joints = {b.n_joints for b in batches}
        if len(joints) > 1:
            raise RecordError(f"ControllerTicks.concat: batches of {sorted(joints)} joints")
        out = object.__new__(cls)
        for k in TICK_KEYS:
            a = np.concatenate([getattr(b, k) for b in batches])
            a.flags.writeable = False
            object.__setattr__(out, k, a)
        return out

    def __getitem__(self, key: str | slice) -> Any:
        """A field by name, or the ticks of a slice (a batch)."""
        if isinstance(key, slice):
            return ControllerTicks(**{k: getattr(self, k)[key] for k in TICK_KEYS})
        return _Batch.__getitem__(self, key)


# --------------------------------------------------------------------------- tracking

@dataclass(frozen=True, eq=False)
class TrackableTrack(_Batch):
    """One trackable object over the f frames of a :class:`TrackingFrames`
    batch (B.3 ``trackables``: name, lastTrack/tracked, mbase, mapos, mepos,
    merr, tpos, tqtr). All positions are in robot base coordinates (m).

    ``marker_base`` (k, 3) are the m_b of eq. 3.17, fixed in the object frame;
    ``marker_expected`` (f, k, 3) is m_e = H T m_b, ``marker_actual`` (f, k, 3)
    the raw marker m_a matched to each by minimum distance, ``marker_error``
    (f, k) their distance (eq. 3.18). ``quaternion`` is (w, x, y, z).
    """

    name: str
    marker_base: np.ndarray
    tracked: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    marker_actual: np.ndarray
    marker_expected: np.ndarray
    marker_error: np.ndarray

    def __post_init__(self) -> None:
        r = f"TrackableTrack[{self.name!r}]"
        if not isinstance(self.name, str) or not self.name:
            raise RecordError("TrackableTrack.name: must be a non-empty string")
        mb = _array("marker_base", self.marker_base, np.float64, 2, record=r)
        if mb.shape[1] != 3:
            raise RecordError(f"{r}.marker_base: expected shape (k, 3), got {mb.shape}")
        k = mb.shape[0]
        tracked = _array("tracked", self.tracked, np.bool_, 1, record=r)
        f = tracked.shape[0]
        pos = _array("position", self.position, np.float64, 2, record=r)
        quat = _array("quaternion", self.quaternion, np.float64, 2, record=r)
        ma = _array("marker_actual", self.marker_actual, np.float64, 3, record=r)
        me = _array("marker_expected", self.marker_expected, np.float64, 3, record=r)
        err = _array("marker_error", self.marker_error, np.float64, 2, record=r)
        _check_rows(r, f, position=pos, quaternion=quat, marker_actual=ma, marker_expected=me, marker_error=err)
        for name, a, shape in (("position", pos, (f, 3)), ("quaternion", quat, (f, 4)),
                               ("marker_actual", ma, (f, k, 3)), ("marker_expected", me, (f, k, 3)),
                               ("marker_error", err, (f, k))):
            if a.shape != shape:
                raise RecordError(f"{r}.{name}: expected shape {shape}, got {a.shape}")
        _set(self, marker_base=mb, tracked=tracked, position=pos, quaternion=quat,
             marker_actual=ma, marker_expected=me, marker_error=err)

    @property
    def n_markers(self) -> int:
        return self.marker_base.shape[0]

    def __len__(self) -> int:
        return self.tracked.shape[0]

    @classmethod
    def from_mapping(cls, name: str, d: Mapping[str, Any] | TrackableTrack) -> TrackableTrack:
        if isinstance(d, cls):
            return d
        keys = ("marker_base", "tracked", "position", "quaternion", "marker_actual",
                "marker_expected", "marker_error")
        missing = [k for k in keys if k not in d]
        if missing:
            raise RecordError(f"tracking.trackables[{name!r}]: missing keys {missing}")
        return cls(name=name, **{k: d[k] for k in keys})


@dataclass(frozen=True, eq=False)
class TrackingFrames(_Batch):
    """f tracking frames (§3.1.2, §3.4.2, B.3 ``trackData``).

    ``t`` is when the cameras exposed each frame, on the arm's ticks' clock
    (the real path maps Motive's clock to it, offset and drift estimated),
    so a pose meets the tick at which it was seen (§4.1).
    ``frame_updated`` says whether the cameras delivered new data on that
    frame; when not, the values are copies of the last update (§3.4.2).
    ``raw_markers`` holds, per frame, all m_i raw marker positions (m_i, 3)
    in base coordinates — the count varies from frame to frame.

    An environment's ``info["tracking"]`` is one; read by name,
    ``frames["trackables"]`` is a dict of the trackables by their names
    (``frames["trackables"]["box"]["position"]``; also ``frames.track("box")``).
    """

    t: np.ndarray
    frame_updated: np.ndarray
    raw_markers: tuple[np.ndarray, ...]
    trackables: tuple[TrackableTrack, ...] = ()

    def __post_init__(self) -> None:
        r = "TrackingFrames"
        t = _array("t", self.t, np.float64, 1, record=r)
        f = t.shape[0]
        upd = _array("frame_updated", self.frame_updated, np.bool_, 1, record=r)
        _check_rows(r, f, frame_updated=upd)
        raw = self.raw_markers
        if isinstance(raw, np.ndarray) and raw.ndim == 3:
            raw = tuple(raw)
        raw = tuple(_array(f"raw_markers[{i}]", m, np.float64, 2, record=r).reshape(-1, 3)
                    if np.size(m) else np.zeros((0, 3)) for i, m in enumerate(raw))
        if len(raw) != f:
            raise RecordError(f"{r}.raw_markers: {len(raw)} frames, expected {f}")
        names = [tr.name for tr in self.trackables]
        if len(set(names)) != len(names):
            raise RecordError(f"{r}.trackables: duplicate names in {names}")
        for tr in self.trackables:
            if not isinstance(tr, TrackableTrack):
                raise RecordError(f"{r}.trackables: expected TrackableTrack, got {type(tr).__name__}")
            if tr.tracked.shape[0] != f:
                raise RecordError(f"{r}.trackables[{tr.name!r}]: {tr.tracked.shape[0]} frames, expected {f}")
        _set(self, t=t, frame_updated=upd, raw_markers=raw, trackables=tuple(self.trackables))

    def __len__(self) -> int:
        return self.t.shape[0]

    def __getitem__(self, key: str) -> Any:
        if key == "trackables":
            return {tr.name: tr for tr in self.trackables}
        return _Batch.__getitem__(self, key)

    def track(self, name: str) -> TrackableTrack:
        """The trackable ``name`` over these frames."""
        for tr in self.trackables:
            if tr.name == name:
                return tr
        raise KeyError(f"no trackable {name!r} in these frames; tracked: {[tr.name for tr in self.trackables]}")

    def held_pose(self, name: str, times: np.ndarray) -> np.ndarray:
        """The pose of ``name`` (k, 7: position, quaternion wxyz) at the last
        frame at or before each of ``times``, held from the last frame that
        tracked it (before its first fit: the first fitted pose), as a
        tracker's consumer holds it (§3.4.2). Raises :class:`RecordError` if
        it was never tracked."""
        tr = self.track(name)
        pose = np.concatenate([tr.position, tr.quaternion], axis=1)
        ok = np.asarray(tr.tracked, bool) & np.isfinite(pose).all(axis=1)
        if not ok.any():
            raise RecordError(f"the {name} was never tracked in these {len(self)} frames")
        last = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
        last[last < 0] = int(np.flatnonzero(ok)[0])
        i = np.clip(np.searchsorted(self.t, np.asarray(times, float) + 1e-9, side="right") - 1, 0, len(self.t) - 1)
        return pose[last[i]]

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | TrackingFrames) -> TrackingFrames:
        """From ``info["tracking"]``: a batch (returned as it is), or ``{"t":
        (f,), "frame_updated": (f,), "raw_markers": [ (m_i, 3) ... ] or (f,
        m, 3), "trackables": {name: {marker_base, tracked, position,
        quaternion, marker_actual, marker_expected, marker_error}}}``;
        ``trackables`` may be omitted."""
        if isinstance(d, cls):
            return d
        allowed = {"t", "frame_updated", "raw_markers", "trackables"}
        missing = [k for k in ("t", "frame_updated", "raw_markers") if k not in d]
        extra = sorted(set(d) - allowed)
        if missing or extra:
            raise RecordError(f"tracking: missing keys {missing}, unknown keys {extra}")
        trs = d.get("trackables") or {}
        if not isinstance(trs, Mapping):
            raise RecordError("tracking.trackables: expected a dict of name -> arrays")
        return cls(t=d["t"], frame_updated=d["frame_updated"], raw_markers=tuple(d["raw_markers"]),
                   trackables=tuple(TrackableTrack.from_mapping(n, v) for n, v in trs.items()))


# --------------------------------------------------------------------------- hand

@dataclass(frozen=True, eq=False)
class HandSamples(_Batch):
    """h BarrettHand samples (§2.6, B.4.3).

    ``position`` (h, 4) and ``velocity`` (h, 4) are F1, F2, F3 (proximal
    joint, rad) and spread (rad) and their rates (NaN where not measured —
    the supervisory mode gives no real-time feedback, §2.6); ``strain``
    (h, 3) the finger strain-gauge readings (raw counts, NaN if absent);
    ``command`` the supervisory command string sent at that sample, if any.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    strain: np.ndarray
    command: tuple[str | None, ...]

    def __post_init__(self) -> None:
        r = "HandSamples"
        t = _array("t", self.t, np.float64, 1, record=r)
        h = t.shape[0]
        pos = _array("position", self.position, np.float64, 2, record=r)
        vel = _array("velocity", self.velocity, np.float64, 2, record=r)
        strain = _array("strain", self.strain, np.float64, 2, record=r)
        _check_rows(r, h, position=pos, velocity=vel, strain=strain)
        for name, a, w in (("position", pos, FINGERS), ("velocity", vel, FINGERS),
                           ("strain", strain, STRAIN_GAUGES)):
            if a.shape[1] != w:
                raise RecordError(f"{r}.{name}: {a.shape[1]} columns, expected {w}")
        cmd = tuple(None if c is None else str(c) for c in self.command)
        if len(cmd) != h:
            raise RecordError(f"{r}.command: {len(cmd)} entries, expected {h}")
        _set(self, t=t, position=pos, velocity=vel, strain=strain, command=cmd)

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def concat(cls, batches: Sequence[HandSamples]) -> HandSamples:
        return cls(t=np.concatenate([b.t for b in batches]), position=np.concatenate([b.position for b in batches]),
                   velocity=np.concatenate([b.velocity for b in batches]),
                   strain=np.concatenate([b.strain for b in batches]),
                   command=tuple(c for b in batches for c in b.command))

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | HandSamples) -> HandSamples:
        """From ``info["hand"]``: a batch (returned as it is), or ``{"t",
        "position", "velocity"?, "strain"?, "command"?}``; missing
        velocity/strain become NaN, commands None."""
        if isinstance(d, cls):
            return d
        if "t" not in d or "position" not in d:
            raise RecordError("hand: keys 't' and 'position' are required")
        extra = sorted(set(d) - {"t", "position", "velocity", "strain", "command"})
        if extra:
            raise RecordError(f"hand: unknown keys {extra}")
        h = len(np.atleast_1d(d["t"]))
        return cls(t=d["t"], position=d["position"],
                   velocity=d.get("velocity", np.full((h, FINGERS), np.nan)),
                   strain=d.get("strain", np.full((h, STRAIN_GAUGES), np.nan)),
                   command=tuple(d.get("command", (None,) * h)))


# --------------------------------------------------------------------------- contacts

@dataclass(frozen=True, eq=False)
class GraspContacts(_Batch):
    """c hand–object contacts, of one instant or several (``t`` says which).

    In the arm's base frame: ``position`` (c, 3) m; ``normal`` (c, 3) unit,
    pointing into the object; ``force`` (c, 3) N, the hand's force on the
    object; ``friction`` (c,) Coulomb μ; ``torsion`` (c,) m, the torsional
    friction of a soft finger (0: a hard finger); ``link`` the hand link
    touching (``f1_outer``, ``palm``, ...); ``center`` (c, 3) m, the object's
    centre of mass then, and ``length`` (c,) m, its maximum radius (GraspIt!'s
    torque scale), so that each instant's grasp quality follows from its rows
    (:func:`wam_gad.analysis.contact_quality`).

    How well each row is known: ``position_sd`` (c,) m, the RMS distance of
    the contact point from ``position``; ``normal_sd`` (c,) rad, the RMS angle
    of the normal from ``normal``; ``force_sd`` (c,) N, the RMS error of the
    force. MuJoCo's contacts are exact in their model (0); the real path's are
    estimated (:mod:`wam_gad.analysis.contact_estimate`), and NaN says a value
    was not estimated (a force without a strain reading is 0 with NaN here).
    """

    t: np.ndarray
    link: tuple[str, ...]
    position: np.ndarray
    normal: np.ndarray
    force: np.ndarray
    friction: np.ndarray
    torsion: np.ndarray
    center: np.ndarray
    length: np.ndarray
    position_sd: np.ndarray | None = None
    normal_sd: np.ndarray | None = None
    force_sd: np.ndarray | None = None

    def __post_init__(self) -> None:
        r = "GraspContacts"
        t = _array("t", self.t, np.float64, 1, record=r)
        c = t.shape[0]
        vec = {n: _array(n, getattr(self, n), np.float64, 2, record=r) for n in _CONTACT_VECTORS}
        # only the uncertainties may be left out (None: exact, MuJoCo's)
        val = {n: _array(n, np.zeros(c) if n in _CONTACT_SD and getattr(self, n) is None else getattr(self, n),
                         np.float64, 1, record=r) for n in _CONTACT_VALUES}
        _check_rows(r, c, **vec, **val)
        for name, a in vec.items():
            if a.shape[1] != 3:
                raise RecordError(f"{r}.{name}: {a.shape[1]} columns, expected 3 (x, y, z)")
        link = tuple(str(x) for x in self.link)
        if len(link) != c:
            raise RecordError(f"{r}.link: {len(link)} entries, expected {c}")
        bad = np.flatnonzero(~(np.abs(np.linalg.norm(vec["normal"], axis=1) - 1.0) < 1e-6))
        if len(bad):
            raise RecordError(f"{r}.normal: row {int(bad[0])} is {vec['normal'][bad[0]].tolist()}, not a unit vector")
        _set(self, t=t, link=link, **vec, **val)

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def finger(self) -> tuple[str, ...]:
        """The finger of each contact ("f1", "f2", "f3"), or "palm"."""
        return tuple(finger_of(x) for x in self.link)

    def per_finger(self) -> dict[str, int]:
        """Contacts per finger and on the palm (all rows: one instant's to count its grasp)."""
        counts = dict.fromkeys(CONTACT_PARTS, 0)
        for f in self.finger:
            counts[f] += 1
        return counts

    def times(self) -> np.ndarray:
        """The instants present, in order."""
        return np.unique(self.t)

    def at(self, t: float) -> GraspContacts:
        """The rows of instant ``t``."""
        return self.select(self.t == t)

    def select(self, rows: np.ndarray) -> GraspContacts:
        idx = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, dtype=np.int64)
        return GraspContacts(link=tuple(self.link[i] for i in idx),
                             **{n: getattr(self, n)[idx] for n in ("t", *_CONTACT_VECTORS, *_CONTACT_VALUES)})

    @classmethod
    def empty(cls) -> GraspContacts:
        return cls(t=np.zeros(0), link=(), **{n: np.zeros((0, 3)) for n in _CONTACT_VECTORS},
                   **{n: np.zeros(0) for n in _CONTACT_VALUES})

    @classmethod
    def concat(cls, batches: Sequence[GraspContacts]) -> GraspContacts:
        if not batches:
            return cls.empty()
        cat = {n: np.concatenate([getattr(b, n) for b in batches]) for n in ("t", *_CONTACT_VECTORS, *_CONTACT_VALUES)}
        return cls(link=tuple(x for b in batches for x in b.link), **cat)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | GraspContacts) -> GraspContacts:
        """From ``info["contacts"]``: a batch (returned as it is), or a dict of
        its fields; ``torsion`` (hard fingers) and the uncertainties (exact)
        may be left out."""
        if isinstance(d, cls):
            return d
        names = set(_field_names(cls))
        missing, extra = sorted(names - _CONTACT_OPTIONAL - set(d)), sorted(set(d) - names)
        if missing or extra:
            raise RecordError(f"contacts: {'missing keys ' + str(missing) if missing else ''}"
                              f"{'; ' if missing and extra else ''}{'unknown keys ' + str(extra) if extra else ''}")
        c = len(np.atleast_1d(d["t"]))
        return cls(**{**{"torsion": np.zeros(c)}, **d})


_CONTACT_VECTORS = ("position", "normal", "force", "center")
_CONTACT_VALUES = ("friction", "torsion", "length", "position_sd", "normal_sd", "force_sd")
_CONTACT_SD = ("position_sd", "normal_sd", "force_sd")
_CONTACT_OPTIONAL = {"torsion", *_CONTACT_SD}

CONTACT_PARTS = ("f1", "f2", "f3", "palm")  #: where the hand touches: the three fingers' links, or the palm


def finger_of(link: str) -> str:
    """"f2_outer" -> "f2"; any other hand link (the palm, the wrist) -> "palm"."""
    head = link.split("_", 1)[0]
    return head if head in CONTACT_PARTS[:3] else "palm"


# --------------------------------------------------------------------------- env

@dataclass(frozen=True, eq=False)
class EnvSteps(_Batch):
    """s Gymnasium steps. Row i holds the action given, then the reward,
    termination flags and observation that ``env.step`` returned. Actions and
    observations keep their own structure (arrays, dicts, tuples, scalars);
    the reset observation belongs to the episode (``Recorder.set_initial_observation``)."""

    t: np.ndarray
    action: tuple[Any, ...]
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    observation: tuple[Any, ...]

    def __post_init__(self) -> None:
        r = "EnvSteps"
        t = _array("t", self.t, np.float64, 1, record=r)
        s = t.shape[0]
        reward = _array("reward", self.reward, np.float64, 1, record=r)
        term = _array("terminated", self.terminated, np.bool_, 1, record=r)
        trunc = _array("truncated", self.truncated, np.bool_, 1, record=r)
        _check_rows(r, s, reward=reward, terminated=term, truncated=trunc)
        action, obs = tuple(_own(a) for a in self.action), tuple(_own(o) for o in self.observation)
        if len(action) != s or len(obs) != s:
            raise RecordError(f"{r}: {len(action)} actions and {len(obs)} observations for {s} steps")
        _set(self, t=t, reward=reward, terminated=term, truncated=trunc, action=action, observation=obs)

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def concat(cls, batches: Sequence[EnvSteps]) -> EnvSteps:
        return cls(t=np.concatenate([b.t for b in batches]), action=tuple(a for b in batches for a in b.action),
                   reward=np.concatenate([b.reward for b in batches]),
                   terminated=np.concatenate([b.terminated for b in batches]),
                   truncated=np.concatenate([b.truncated for b in batches]),
                   observation=tuple(o for b in batches for o in b.observation))

    @classmethod
    def single(cls, t: float, action: Any, reward: float, terminated: bool, truncated: bool,
               observation: Any) -> EnvSteps:
        return cls(t=[t], action=(action,), reward=[reward], terminated=[terminated],
                   truncated=[truncated], observation=(observation,))


Record = Union[ControllerTicks, TrackingFrames, HandSamples, GraspContacts, EnvSteps]
RECORD_TYPES = (ControllerTicks, TrackingFrames, HandSamples, GraspContacts, EnvSteps)


class EpisodeSink(Protocol):
    """A consumer of the record stream: the database :class:`~wam_gad.recorder.Recorder`
    and the :class:`~wam_gad.rerun_log.RerunLogger` both are one."""

    def begin(self, info: ExperimentInfo) -> None: ...

    def set_initial_observation(self, observation: Any) -> None: ...

    def write(self, record: Record) -> None: ...

    def end(self, outcome: Outcome) -> None: ...


def utc_now() -> datetime:
    return datetime.now(timezone.utc)

