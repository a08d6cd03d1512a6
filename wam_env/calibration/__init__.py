"""Camera-to-robot calibration (thesis §3.2.3): the arcs of markers on links 1
and 3, marker correspondence, the non-linear least squares of eqs. 3.4-3.9,
and the saved ``Tcamwam`` record (App. B.3)."""

from .arm_moves import ArmMoveConfig, ArmMover
from .correspondence import CorrespondenceOptions, label_captures, match_constellation, relabel_with_model
from .data import Capture, LabelledData
from .design import CalibrationDesign, Sweep, dense_design, design_by_name, extended_design, thesis_design
from .errors import (CalibrationError, CalibrationFileError, CalibrationSourceError, CorrespondenceError,
                     DegenerateCalibrationError)
from .procedure import collect, fit, run_calibration, to_record
from .record import Calibration
from .solver import Solution, SolverOptions, solve
from .sources import (CalibrationSource, NatNetCalibrationSource, SimulatedCalibrationSource, SimulatedRig,
                      random_camera_pose, simulated_source)

__all__ = [name for name in dir() if not name.startswith("_")]
