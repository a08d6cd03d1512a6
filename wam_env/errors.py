"""Errors of the simulated test bed's environments (one base class, one
subclass per domain), so that a caller can catch ``WamEnvError`` and get a
message naming what was wrong."""

from __future__ import annotations


class WamEnvError(Exception):
    """Base class of every error raised by the environments."""


class EnvConfigError(WamEnvError, ValueError):
    """A constructor argument (``gym.make`` kwarg) is unknown or out of range."""


class InvalidAction(WamEnvError, ValueError):
    """An action has the wrong shape or non-finite entries (NaN/inf). Finite
    out-of-range entries are clipped to the action space instead, as
    Gymnasium's ``ClipAction`` does."""


class ResetNeeded(WamEnvError, RuntimeError):
    """``step`` was called before ``reset`` or after the simulation diverged."""


class RenderUnavailable(WamEnvError, RuntimeError):
    """No OpenGL context could be created for rendering (no display, no EGL,
    no OSMesa); the message says what to install or set."""


class MotionCaptureError(WamEnvError, ValueError):
    """The motion capture cannot serve: a marker layout or tracking
    configuration is unusable (fewer than three markers, collinear markers,
    bad rates), or the object was not tracked when the episode needs it.
    (The NatNet client's own errors are :class:`wam_bridge.tracking.errors.TrackingError`.)"""
