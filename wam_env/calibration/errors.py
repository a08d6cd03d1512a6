"""Exceptions of the calibration package: one base, one class per domain."""

from __future__ import annotations

from ..errors import WamEnvError


class CalibrationError(WamEnvError):
    """Base of every error raised by :mod:`wam_env.calibration`."""


class DegenerateCalibrationError(CalibrationError, ValueError):
    """The captured data cannot determine the transform: the message names
    what is missing (too few configurations, collinear markers, no joint-2
    arc so the base origin's height and yaw are unobservable, ...)."""


class CorrespondenceError(CalibrationError):
    """Markers could not be matched consistently across configurations."""


class CalibrationFileError(CalibrationError, ValueError):
    """A saved calibration is malformed; the message names the file and field."""


class CalibrationSourceError(CalibrationError):
    """A data source (simulation or robot + NatNet) failed to deliver a capture."""
