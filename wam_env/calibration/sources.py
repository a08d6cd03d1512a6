"""Where calibration captures come from.

:class:`CalibrationSource` is the seam: one call per configuration, "move
the arm to q, wait until it is still, read the markers". Two sources:

* :class:`SimulatedCalibrationSource`: the robot's D-H kinematics, a true
  camera pose, marker noise (default σ = 0.5 mm per axis), optional
  dropouts, reordering and stray points. No hardware.
* :class:`NatNetCalibrationSource`: the NatNet half of the real procedure.
  The arm is moved by a callback the caller supplies (the lead's ``wamd``
  bridge); this class then waits for fresh frames from a
  :class:`~wam_bridge.tracking.natnet.NatNetClient`, tracks the loose markers
  over several frames (optimal assignment to each track's running mean),
  drops flickering tracks, averages, and converts to the right-handed camera
  frame.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from wam_bridge.tracking.errors import NatNetConnectionError
from wam_bridge.tracking.frames import CameraConvention, apply_transform, invert_transform, make_transform, \
                                       stream_to_camera_points
from wam_bridge.tracking.markers import correlate_markers
from wam_description.dh import DHChain
from wam_description.markers import default_marker_offsets

from .data import Capture
from .design import CalibrationDesign
from .errors import CalibrationSourceError


class CalibrationSource(abc.ABC):
    """Delivers one :class:`~.data.Capture` per configuration."""

    #: convention of the stream the captures were converted from (recorded in the calibration)
    camera_convention: str = CameraConvention.Z_UP.value
    description: str = ""

    @abc.abstractmethod
    def capture(self, sweep: int, q: np.ndarray) -> Capture:
        """Bring the arm to ``q``, and return the markers seen there."""

    def close(self) -> None:
        """Release hardware; the default has nothing to release."""

    def __enter__(self) -> "CalibrationSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------
# Simulation


def random_camera_pose(rng: np.random.Generator, min_distance: float = 0.5, max_distance: float = 2.0
                       ) -> np.ndarray:
    """A random true ``T_base^camera``: any orientation, the robot base
    between ``min_distance`` and ``max_distance`` from the camera origin."""
    R = Rotation.random(random_state=rng).as_matrix()
    d = rng.normal(size=3)
    base_in_camera = d / np.linalg.norm(d) * rng.uniform(min_distance, max_distance)
    T_camera_base = make_transform(R.T, base_in_camera)
    return invert_transform(T_camera_base)


@dataclass
class SimulatedRig:
    """The truth a simulated calibration should recover."""

    chain: DHChain
    T_base_camera: np.ndarray
    marker_links: tuple[int, ...]
    marker_offsets: np.ndarray  # (M, 3)

    def marker_positions_base(self, q: np.ndarray) -> np.ndarray:
        return np.array([apply_transform(self.chain.transform(q, k), s)
                         for k, s in zip(self.marker_links, self.marker_offsets)])

    def marker_positions_camera(self, q: np.ndarray) -> np.ndarray:
        return apply_transform(invert_transform(self.T_base_camera), self.marker_positions_base(q))


class SimulatedCalibrationSource(CalibrationSource):
    """Captures generated from the kinematics (no robot, no camera)."""

    def __init__(self, rig: SimulatedRig, noise_m: float = 0.0005, dropout: float = 0.0,
                 reorder: bool = True, stray_points: float = 0.0, rng: np.random.Generator | None = None,
                 camera_convention: str = CameraConvention.Z_UP.value):
        if noise_m < 0 or not 0 <= dropout <= 1 or stray_points < 0:
            raise ValueError("noise must be >= 0, dropout in [0, 1], stray_points >= 0")
        self.rig = rig
        self.noise_m = noise_m
        self.dropout = dropout
        self.reorder = reorder
        self.stray_points = stray_points  # mean number of spurious reflections per capture
        self.rng = rng or np.random.default_rng()
        self.camera_convention = camera_convention
        self.description = (f"simulation: σ = {noise_m * 1e3:.2f} mm per axis, dropout {dropout:.2f}, "
                            f"{'reordered' if reorder else 'ordered'}")

    def capture(self, sweep: int, q: np.ndarray) -> Capture:
        pts = self.rig.marker_positions_camera(q)
        pts = pts + self.rng.normal(0.0, self.noise_m, pts.shape)
        if self.dropout > 0:
            pts = pts[self.rng.random(len(pts)) >= self.dropout]
        n_stray = self.rng.poisson(self.stray_points) if self.stray_points > 0 else 0
        if n_stray:
            centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
            pts = np.vstack([pts, centre + self.rng.uniform(-0.6, 0.6, (n_stray, 3))])
        if self.reorder:
            pts = pts[self.rng.permutation(len(pts))]
        return Capture(sweep, q, pts)


def simulated_source(design: CalibrationDesign, chain: DHChain, T_base_camera: np.ndarray, *,
                     noise_m: float = 0.0005, dropout: float = 0.0, reorder: bool = True,
                     stray_points: float = 0.0, seed: int | None = None,
                     marker_offsets: np.ndarray | None = None) -> SimulatedCalibrationSource:
    offsets = default_marker_offsets(design.marker_links) if marker_offsets is None else marker_offsets
    rig = SimulatedRig(chain, np.asarray(T_base_camera, float), design.marker_links, np.asarray(offsets, float))
    return SimulatedCalibrationSource(rig, noise_m, dropout, reorder, stray_points, np.random.default_rng(seed))


# --------------------------------------------------------------------------
# NatNet (the real camera; the arm is moved by the caller's callback)


class NatNetCalibrationSource(CalibrationSource):
    """Markers from a NatNet stream while an external callback moves the arm.

    ``move_arm(q)`` must return once the arm has reached ``q`` (e.g. through
    the ``wamd`` bridge). Markers are the frame's labelled-marker entries that
    are not occluded and (``unlabeled_only``) not part of a trackable model,
    which is how calibration markers stuck on the arm appear.
    """

    def __init__(self, client, move_arm: Callable[[np.ndarray], None], *,
                 convention: CameraConvention | str = CameraConvention.MOTIVE_Y_UP, settle_s: float = 0.5,
                 frames: int = 10, frame_timeout_s: float = 1.0, min_presence: float = 0.5,
                 track_gate_m: float = 0.01, unlabeled_only: bool = True):
        self.client = client
        self.move_arm = move_arm
        self.convention = CameraConvention.parse(convention)
        self.camera_convention = self.convention.value
        self.settle_s = settle_s
        self.frames = frames
        self.frame_timeout_s = frame_timeout_s
        self.min_presence = min_presence
        self.track_gate_m = track_gate_m
        self.unlabeled_only = unlabeled_only
        self.description = f"NatNet {client.config.server_address}:{client.config.command_port}"

    def _frame_markers(self, frame) -> np.ndarray:
        pts = [m.position for m in frame.labeled_markers
               if not m.occluded and (not self.unlabeled_only or m.model_id == 0)]
        if not frame.labeled_markers:
            pts = list(frame.unlabeled_markers)
        return np.asarray(pts, dtype=float).reshape(-1, 3)

    def capture(self, sweep: int, q: np.ndarray) -> Capture:
        self.move_arm(np.asarray(q, float))
        if self.settle_s > 0:
            time.sleep(self.settle_s)
        try:
            last = self.client.wait_for_frame(timeout=self.frame_timeout_s).frame_number
        except NatNetConnectionError as e:
            raise CalibrationSourceError(f"no camera frame at q = {np.round(q, 3).tolist()}: {e}") from e
        sums: list[np.ndarray] = []
        counts: list[int] = []
        got = 0
        for _ in range(self.frames):
            try:
                f = self.client.wait_for_frame(after=last, timeout=self.frame_timeout_s)
            except NatNetConnectionError as e:
                raise CalibrationSourceError(f"camera stream stopped at q = {np.round(q, 3).tolist()} after "
                                             f"{got} of {self.frames} frames: {e}") from e
            last = f.frame_number
            got += 1
            pts = self._frame_markers(f)
            means = np.array([s / c for s, c in zip(sums, counts)]).reshape(-1, 3)
            assign = correlate_markers(pts, means, self.track_gate_m) if len(means) else np.full(len(pts), -1)
            for i, a in enumerate(assign):
                if a >= 0:
                    sums[a] = sums[a] + pts[i]
                    counts[a] += 1
                else:
                    sums.append(pts[i].copy())
                    counts.append(1)
        keep = [i for i, c in enumerate(counts) if c >= self.min_presence * got]
        mean_stream = np.array([sums[i] / counts[i] for i in keep]).reshape(-1, 3)
        return Capture(sweep, q, stream_to_camera_points(mean_stream, self.convention), frames=got,
                       discarded=len(counts) - len(keep))
