"""Read-only records of one environment step, put into ``info`` for the
Grasp Acquisition Database's recorder (thesis §3.4.2, App. B.3).

A record is a ``Mapping[str, value]`` (use it like a dict: ``rec["q"]``,
``rec.keys()``, ``dict(rec)``) but deliberately not a ``dict``:

* Gymnasium's vector environments stack plain-dict infos key by key into
  arrays of shape (num_envs, ...), which fails when two environments' steps
  have different lengths (a diverged step has fewer ticks); a record is kept
  whole, one object per environment.
* NaN is the documented "not applicable" value (Cartesian set points outside
  Cartesian mode, dropped markers), and two records compare equal when
  their arrays are equal with NaN == NaN, so that a repeated seeded episode
  gives equal infos (Gymnasium's ``check_env`` compares them).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    return bool(a == b)


class Record(Mapping):
    """An immutable mapping of names to numpy arrays (or nested records)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Any]):
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Mapping):
            return NotImplemented
        return _equal(self, other)

    def __ne__(self, other: object) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None  # mutable arrays inside

    def __repr__(self) -> str:
        parts = []
        for k, v in self._data.items():
            parts.append(f"{k}: {getattr(v, 'shape', None) or type(v).__name__}")
        return f"{type(self).__name__}({', '.join(map(str, parts))})"

    def __reduce__(self):
        return (type(self), (self._data,))

    def to_dict(self) -> dict[str, Any]:
        """A plain (nested) dict copy."""
        return {k: v.to_dict() if isinstance(v, Record) else v for k, v in self._data.items()}


class ControllerTicks(Record):
    """The full-rate controller log of one step (§3.4.2: joint positions,
    velocities and torques, the commanded joint positions and velocities and
    the Cartesian set points if in Cartesian mode), one row per control tick:

    ``t`` (s, simulation time), ``block`` (tick count, B.4.2), ``mode`` (wamctl.Mode
    value), ``q`` (rad, encoder reading the controller saw), ``qd`` (rad/s, its
    velocity ESTIMATE), ``qdes``, ``qddes`` (desired position and velocity),
    ``wdes``, ``wddes`` (Cartesian set point and its rate: the selected position
    axis + axis-angle, 4 values on the 4-DOF arm, all 6 on the 7-DOF arm; NaN
    outside Cartesian mode), ``tau`` (N·m applied to the motors)."""


class TrackingFrames(Record):
    """The motion-capture frames of one step (§3.4.2): ``t`` (F,), ``frame_updated``
    (F,) bool, ``markers`` (F, k, 3) raw markers in the base frame (NaN when
    dropped), and for each trackable name a record with ``position`` (F, 3),
    ``quaternion`` (F, 4; x, y, z, w), ``marker_error`` (F, k_name; eq. 3.18),
    ``tracked`` (F,) bool (False: the pose is held from the last fit)."""
