"""From a streamed frame to tracking data in robot base coordinates
(thesis §3.3, App. B.3 ``trackData``).

:class:`TrackingPipeline` applies, per trackable: the stream-to-camera
convention (eqs. 3.11, 3.14), ``T_camera^object`` (eq. 3.15), the calibration
(eq. 3.16), the expected markers (eq. 3.17), their correlation with the raw
markers and the marker error (eq. 3.18).

A solve the markers do not bear out is not trusted: when the tracker's own
mean marker error is above ``max_marker_error_m``, or fewer than three of the
expected markers (eq. 3.17) lie within it of a measured one (eq. 3.18; not
checked when the stream carries no markers at all), the body is reported
untracked (``tracking_valid`` False, ``rejected`` True) at its last accepted
pose (with none yet, at the rejected one). That is what Motive's solver gives
when two markers passing close swap labels: a wrong pose, tracked, with a
large error.

The same pipeline serves the simulated environments without any network:
:meth:`TrackingPipeline.observe_markers` takes noisy marker positions (as a
camera would see them), solves each object's pose with the rigid fit the
emulator uses in place of Motive, and continues through the same
conversions. So the real and simulated tracked-object observations differ
only below that seam.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import FrameConversionError
from .frames import (CameraConvention, apply_transform, base_T_object, camera_T_object, check_transform,
                     matrix_to_quaternion, stream_to_camera_points)
from .markers import DEFAULT_GATE_M, correlate_markers, expected_markers, fit_rigid_transform, marker_errors, \
    matched_markers
from .natnet_types import Frame, ModelDefinitions


@dataclass(frozen=True)
class TrackedObject:
    """One trackable in robot base coordinates; field names follow the
    thesis's ``trackables`` struct (App. B.3)."""

    name: str
    id: int
    tracking_valid: bool
    last_track: int  # frame number of the last valid solve (-1: never)
    tpos: np.ndarray  # (3,) m, object origin in the base frame
    tqtr: np.ndarray  # (4,) x, y, z, w, object orientation in the base frame
    T_base_object: np.ndarray  # (4, 4)
    mbase: np.ndarray  # (n, 3) marker base positions, right-handed object frame
    mepos: np.ndarray  # (n, 3) expected marker positions, eq. 3.17
    mapos: np.ndarray  # (n, 3) correlated measured markers (NaN: none within the gate)
    merr: np.ndarray  # (n,) eq. 3.18 (NaN where not correlated)
    mean_error: float  # the tracker's own mean marker error, m
    rejected: bool = False  # solved, but not borne out by the markers: reported untracked at the last pose


@dataclass(frozen=True)
class TrackingObservation:
    """What one camera frame tells the experiment (``trackData`` of App. B.3)."""

    frame_number: int
    timestamp: float
    frame_updated: bool
    raw_markers: np.ndarray  # (N, 3) every marker seen, base frame
    trackables: dict[str, TrackedObject] = field(default_factory=dict)


@dataclass(frozen=True)
class MarkerObject:
    """Input of the simulation path: one object's markers as seen (stream
    coordinates; NaN rows for occluded markers, same order as ``marker_base``)."""

    name: str
    id: int
    marker_base: np.ndarray  # (n, 3) stream-frame object coordinates (what MODELDEF would carry)
    markers: np.ndarray  # (n, 3)


#: m: a solve's mean marker error, and each borne-out marker's (eq. 3.18), at most
#: this (17 σ of Motive's typical 0.3 mm; a swap of two markers is centimetres off)
DEFAULT_MAX_MARKER_ERROR_M = 0.005


class TrackingPipeline:
    """Converts tracking data to the robot base frame with a fixed calibration."""

    def __init__(self, T_base_camera: np.ndarray, convention: CameraConvention | str,
                 correlation_gate_m: float = DEFAULT_GATE_M,
                 max_marker_error_m: float = DEFAULT_MAX_MARKER_ERROR_M):
        if not max_marker_error_m > 0:
            raise ValueError(f"max_marker_error_m must be > 0 (m), got {max_marker_error_m!r}")
        self.T_base_camera = check_transform(T_base_camera, "T_base^camera")
        self.convention = CameraConvention.parse(convention)
        self.gate = correlation_gate_m
        self.max_marker_error = max_marker_error_m
        self.rejected: dict[str, int] = {}  # per trackable, the solves rejected so far
        self._last_track: dict[int, int] = {}
        self._last_pose: dict[int, np.ndarray] = {}  # the last accepted T_camera^object per rigid body

    @classmethod
    def from_calibration(cls, calibration, correlation_gate_m: float = DEFAULT_GATE_M,
                         max_marker_error_m: float = DEFAULT_MAX_MARKER_ERROR_M) -> "TrackingPipeline":
        """From a saved :class:`wam_env.calibration.Calibration` (its
        ``Tcamwam`` and the camera convention it was made with)."""
        return cls(calibration.Tcamwam, calibration.camera_convention, correlation_gate_m, max_marker_error_m)

    def raw_markers(self, frame: Frame) -> np.ndarray:
        """All marker positions of a frame in the base frame: the labelled
        markers that are not occluded (3.0+ streams list unlabelled ones there
        too), or the legacy unlabelled list if a server sends none."""
        pts = [m.position for m in frame.labeled_markers if not m.occluded]
        if not frame.labeled_markers:
            pts = list(frame.unlabeled_markers)
        if not pts:
            return np.zeros((0, 3))
        return self.to_base(np.asarray(pts, dtype=float))

    def to_base(self, points_stream: np.ndarray) -> np.ndarray:
        """Stream-frame points to the base frame (eq. 3.14 then ``T_base^camera``)."""
        return apply_transform(self.T_base_camera, stream_to_camera_points(points_stream, self.convention))

    def _tracked(self, name: str, rb_id: int, valid: bool, frame_number: int, T_cam_obj: np.ndarray,
                 mbase_stream: np.ndarray, raw_base: np.ndarray, mean_error: float) -> TrackedObject:
        mbase = stream_to_camera_points(np.asarray(mbase_stream, dtype=float).reshape(-1, 3), self.convention)

        def at(T_co: np.ndarray):
            T = base_T_object(self.T_base_camera, T_co)  # eq. 3.16
            me = expected_markers(T, mbase)  # eq. 3.17
            assign = correlate_markers(me, raw_base, self.gate)
            return T, me, assign, marker_errors(me, raw_base, assign)

        T, me, assign, merr = at(T_cam_obj)
        rejected = False
        if valid:
            borne_out = int(np.sum(merr <= self.max_marker_error))  # (NaN: no measured marker within the gate)
            unsupported = len(raw_base) > 0 and borne_out < min(3, len(mbase))   # (a stream without markers: no check)
            if mean_error > self.max_marker_error or unsupported:
                rejected, valid = True, False
                self.rejected[name] = self.rejected.get(name, 0) + 1
                if rb_id in self._last_pose:  # the last accepted pose, as an untracked body's
                    T_cam_obj = self._last_pose[rb_id]
                    T, me, assign, merr = at(T_cam_obj)
        if valid:
            self._last_track[rb_id] = frame_number
            self._last_pose[rb_id] = T_cam_obj
        return TrackedObject(
            name=name, id=rb_id, tracking_valid=valid, last_track=self._last_track.get(rb_id, -1),
            tpos=T[:3, 3].copy(), tqtr=matrix_to_quaternion(T[:3, :3]), T_base_object=T, mbase=mbase,
            mepos=me, mapos=matched_markers(raw_base, assign), merr=merr, mean_error=mean_error,
            rejected=rejected)

    def observe(self, frame: Frame, models: ModelDefinitions | None, frame_updated: bool = True,
                only: Sequence[str] | None = None) -> TrackingObservation:
        """Tracking data of a decoded frame. Rigid bodies need their model
        definition (for the name and the marker base positions); those without
        one are skipped (the client reports them as unknown)."""
        raw = self.raw_markers(frame)
        out: dict[str, TrackedObject] = {}
        for rb in frame.rigid_bodies:
            desc = models.rigid_body(rb.id) if models is not None else None
            if desc is None or (only is not None and desc.name not in only):
                continue
            try:
                T_co = camera_T_object(rb.position, rb.orientation, self.convention)  # eq. 3.15
            except FrameConversionError:
                if rb.tracking_valid:
                    raise
                T_co = np.eye(4)  # untracked bodies may carry a zero quaternion
            out[desc.name] = self._tracked(desc.name, rb.id, rb.tracking_valid, frame.frame_number, T_co,
                                           np.asarray(desc.marker_offsets), raw, rb.mean_error)
        return TrackingObservation(frame.frame_number, frame.suffix.timestamp, frame_updated, raw, out)

    def observe_markers(self, objects: Sequence[MarkerObject], loose_markers: np.ndarray | None = None,
                        frame_number: int = 0, timestamp: float = 0.0,
                        frame_updated: bool = True) -> TrackingObservation:
        """The simulation path: poses solved from noisy markers (stream
        coordinates), then the same conversions as :meth:`observe`."""
        raw_stream = [np.asarray(o.markers, dtype=float).reshape(-1, 3) for o in objects]
        if loose_markers is not None:
            raw_stream.append(np.asarray(loose_markers, dtype=float).reshape(-1, 3))
        raw_all = np.concatenate(raw_stream) if raw_stream else np.zeros((0, 3))
        raw_all = raw_all[np.all(np.isfinite(raw_all), axis=1)]
        raw = self.to_base(raw_all) if len(raw_all) else np.zeros((0, 3))
        out: dict[str, TrackedObject] = {}
        for o in objects:
            mb = np.asarray(o.marker_base, dtype=float).reshape(-1, 3)
            try:
                fit = fit_rigid_transform(stream_to_camera_points(mb, self.convention),
                                          stream_to_camera_points(o.markers, self.convention))
                T_co, valid, err = fit.T, True, fit.mean_error
            except FrameConversionError:  # < 3 markers seen: keep the last pose, flagged invalid
                T_co, valid, err = self._last_pose.get(o.id, np.eye(4)), False, float("nan")
            out[o.name] = self._tracked(o.name, o.id, valid, frame_number, T_co, mb, raw, err)
        return TrackingObservation(frame_number, timestamp, frame_updated, raw, out)
