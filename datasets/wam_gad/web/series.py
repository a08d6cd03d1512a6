"""An experiment's signals for plotting, read column by column and decimated
on the server, so a 60 s episode at 500 Hz (30 000 ticks) draws at once.

Decimation is min/max per pixel column (the M4 family's simplest member:
Jugel et al. 2014, "M4: A Visualization-Oriented Time Series Data
Aggregation"): the samples of each of ``width`` equal slices keep their
minimum and their maximum, in time order, so every spike a pixel column
would show survives, and a line has at most ``2 width`` points. Uniformly
sampled streams (ticks, hand samples, steps) are sliced by index.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa

from wam_description import DescriptionError
from wam_description.dh import DHChain

from .. import schema as S
from ..db import Database
from ..errors import FilterError
from ..records import FINGERS
from ..store import fetch_floats

#: the signal families a plot or ``GET /api/experiments/{id}/series`` may ask for
SIGNALS = {
    "joints": "joint position q and desired qdes [rad]",
    "velocity": "joint velocity qd [rad/s]",
    "torque": "joint torque tau [N·m]",
    "tool": "tool position from q and from qdes (forward kinematics, eq. 2.2) [m]",
    "object": "tracked object height z [m]",
    "hand": "hand joint positions [rad]",
    "reward": "environment reward per step",
}
WIDTH_RANGE = (16, 4000)


def minmax_decimate(t: np.ndarray, y: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``2 width`` of the samples (t, y): each slice's minimum and
    maximum, in time order (module docstring). NaN samples are gaps and are
    kept only where a slice has nothing else."""
    n = len(y)
    if n <= 2 * width:
        return t, y
    size = -(-n // width)
    rows = -(-n // size)
    pad = rows * size - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(rows, size)
    nan = np.isnan(yy)
    lo = np.argmin(np.where(nan, np.inf, yy), axis=1)
    hi = np.argmax(np.where(nan, -np.inf, yy), axis=1)
    base = np.arange(rows) * size
    i = np.sort(np.stack([base + lo, base + hi], axis=1), axis=1).ravel()
    i = i[i < n]
    i = i[np.r_[True, np.diff(i) > 0]]
    return t[i], y[i]


@dataclass(frozen=True)
class Series:
    """One line: its name, panel, times and values (decimated)."""

    name: str
    panel: str
    t: np.ndarray
    y: np.ndarray
    desired: bool = False   #: a set point (drawn dashed beside the measured line)

    def to_json(self) -> dict:
        return {"name": self.name, "panel": self.panel, "desired": self.desired,
                "t": _finite(self.t), "y": _finite(self.y)}


def _finite(a: np.ndarray) -> list[float | None]:
    """JSON has no NaN: a gap is null; values to 6 decimals (µm, µrad)."""
    a = np.asarray(a, dtype=float)
    ok = np.isfinite(a)
    out = np.round(np.where(ok, a, 0.0), 6).astype(object)
    out[~ok] = None
    return out.tolist()


def parse_signals(text: str | None) -> list[str]:
    """``joints,torque`` -> the names; unknown ones are refused with the list."""
    names = [s.strip() for s in (text or "joints").split(",") if s.strip()]
    bad = [s for s in names if s not in SIGNALS]
    if bad or not names:
        raise FilterError(f"signals: unknown {', '.join(map(repr, bad)) or 'none given'} "
                          f"(one or more of {', '.join(SIGNALS)}, comma-separated)")
    return list(dict.fromkeys(names))


def parse_signal(text: str | None) -> str:
    """The one signal family a plot draws: the first of ``text`` (see :func:`parse_signals`)."""
    return parse_signals(text)[0]


def check_width(width: int) -> int:
    lo, hi = WIDTH_RANGE
    if not lo <= width <= hi:
        raise FilterError(f"width: {width} pixels is outside {lo}..{hi}")
    return width


def _since(t: np.ndarray, t0: float | None) -> np.ndarray:
    """Times from the experiment's first tick; without ticks, from the stream's first sample."""
    return t - (t0 if t0 is not None else (t[0] if len(t) else 0.0))


def load_series(db: Database, experiment: int | str, signals: list[str], width: int) -> list[Series]:
    """The decimated lines of ``signals`` for one experiment, in one snapshot.
    Times are seconds from the experiment's first tick (or first sample)."""
    check_width(width)
    out: list[Series] = []
    with db.reading() as conn:
        eid = db._resolve_id(conn, experiment)
        e = conn.execute(sa.select(S.experiment.c.dof, S.experiment.c.robot)
                         .where(S.experiment.c.id == eid)).one()
        dof = int(e.dof or 0)
        t0 = conn.execute(sa.select(sa.func.min(S.controller_tick.c.t))
                          .where(S.controller_tick.c.experiment_id == eid)).scalar()
        for sig in signals:
            if sig in ("joints", "velocity", "torque", "tool") and dof:
                vectors = {"joints": ("q", "qdes"), "velocity": ("qd",), "torque": ("tau",),
                           "tool": ("q", "qdes")}[sig]
                cols = [f"{v}{j}" for v in vectors for j in range(1, dof + 1)]
                A = fetch_floats(conn, "controller_tick", ["t", *cols], {"experiment_id": eid})
                t = _since(A[:, 0], t0)
                if sig == "tool":
                    out += _tool(e.robot, A[:, 1:1 + dof], A[:, 1 + dof:], t, width)
                    continue
                for k, v in enumerate(vectors):
                    for j in range(dof):
                        tt, yy = minmax_decimate(t, A[:, 1 + k * dof + j], width)
                        out.append(Series(f"{v}{j + 1}", f"J{j + 1}", tt, yy, desired=v in ("qdes",)))
            elif sig == "object":
                out += _object(conn, eid, t0, width)
            elif sig == "hand":
                A = fetch_floats(conn, "hand_sample", ["t", *[f"p{k}" for k in range(1, FINGERS + 1)]],
                                 {"experiment_id": eid})
                t = _since(A[:, 0], t0)
                names = ("F1", "F2", "F3", "spread")
                for k in range(FINGERS):
                    tt, yy = minmax_decimate(t, A[:, 1 + k], width)
                    out.append(Series(names[k], "hand", tt, yy))
            elif sig == "reward":
                A = fetch_floats(conn, "env_step", ["t", "reward"], {"experiment_id": eid})
                t = _since(A[:, 0], t0)
                tt, yy = minmax_decimate(t, A[:, 1], width)
                out.append(Series("reward", "reward", tt, yy))
    return out


@functools.lru_cache(maxsize=4)
def _chain(robot: str) -> DHChain | None:
    try:
        return DHChain.load(robot)
    except DescriptionError:
        return None


def _tool(robot: str | None, q: np.ndarray, qdes: np.ndarray, t: np.ndarray, width: int) -> list[Series]:
    chain = _chain(robot or "wam4")
    if chain is None or chain.dof != q.shape[1] or not len(q):
        return []
    out = []
    for name, qq, desired in (("tool", q, False), ("tool desired", qdes, True)):
        ok = np.isfinite(qq).all(axis=1)
        p = np.full((len(qq), 3), np.nan)
        if ok.any():
            p[ok] = chain.tool(qq[ok])[:, :3, 3]
        for k, axis in enumerate("xyz"):
            tt, yy = minmax_decimate(t, p[:, k], width)
            out.append(Series(f"{name} {axis}", axis, tt, yy, desired=desired))
    return out


def _object(conn: sa.Connection, eid: int, t0: float | None, width: int) -> list[Series]:
    tr = S.trackable.c
    frames = fetch_floats(conn, "tracking_frame", ["i", "t"], {"experiment_id": eid})
    if not len(frames):
        return []
    t_of = dict(zip(frames[:, 0].astype(np.int64).tolist(), frames[:, 1].tolist()))
    out: list[Series] = []
    for tid, name in conn.execute(sa.select(tr.id, tr.name).where(tr.experiment_id == eid).order_by(tr.name)):
        A = fetch_floats(conn, "trackable_sample", ["frame_i", "z", "tracked"],
                         {"experiment_id": eid, "trackable_id": tid}, order="frame_i")
        t = np.array([t_of.get(int(i), np.nan) for i in A[:, 0]]) - (t0 if t0 is not None else frames[0, 1])
        z = np.where(A[:, 2] > 0, A[:, 1], np.nan)
        tt, yy = minmax_decimate(t, z, width)
        out.append(Series(f"{name} z", "height", tt, yy))
    return out
