"""Where the procedures may put the arm: a configuration is usable when it
is inside the joint limits less the margin, every frame from the elbow out
clears the table guard, no two bodies of the description's collision
envelopes come within a clearance of each other (the hand folds into the base
at some elbow angles), and every joint carries enough inertia for the
controller's gains (see :data:`MIN_JOINT_INERTIA`). Moves between usable
configurations go straight in joint space when the whole segment is usable,
else through the arm upright.

The collision check is MuJoCo's own collision detection on the MJCF generated
from the description (the same envelopes the simulated plant uses, and the
ones a real arm's description gives), with every geom's margin set to the
clearance.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wam_description import Robot, load
from wam_description.mjcf import to_mjcf
from ..kinematics import Kinematics
from .safety import SafetyLimits

#: Smallest diagonal joint inertia (kg·m²) a configuration may have. With the
#: forearm nearly in line with the upper arm (|q4| small) joint 3 carries only
#: 0.011 kg·m² in the simulated arm (no rotor inertia is modelled: armature =
#: 0), and Table B.3's joint-3 gains with the default Kalman velocity
#: estimator go into a limit cycle during small moves at M33 = 0.067 kg·m²
#: (q4 = 0.5) and below, not at 0.089 (q4 = 2.8) and above (measured; with the
#: backward-Euler estimator it stays stable throughout). 0.1 keeps q4 within
#: about [0.65, 2.75] on the 4-DOF arm.
MIN_JOINT_INERTIA = 0.1


class Workspace:
    """Usable configurations and safe joint-space paths for one arm."""

    def __init__(self, robot: Robot | None = None, *, limits: SafetyLimits | None = None,
                 table_clearance: float = 0.1, body_clearance: float = 0.02,
                 min_inertia: float = MIN_JOINT_INERTIA):
        self.robot = robot or load("wam4")
        self.limits = limits or SafetyLimits()
        self.kin = Kinematics(self.robot)
        self.table_clearance = table_clearance
        self.body_clearance = body_clearance
        self.min_inertia = min_inertia
        self.model = mujoco.MjModel.from_xml_string(to_mjcf(self.robot))
        self.model.geom_margin[:] = body_clearance
        self.data = mujoco.MjData(self.model)
        self.n = self.robot.dof
        # Pairs that sit within the clearance by construction (link 1 on the
        # base, the fingers beside each other and the palm) are near in every
        # configuration: found at a neutral pose and ignored.
        self._ignored: set[frozenset[str]] = set()
        neutral = np.zeros(self.n)
        if self.n >= 4:
            neutral[3] = 1.5
        self._ignored = {frozenset((a, b)) for a, b, _ in self.contacts(neutral)}
        m = self.limits.joint_margin
        self.lower = self.robot.lower + m
        self.upper = self.robot.upper - m

    # ---- single configurations
    def in_limits(self, q, extra: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower + extra - 1e-12) and np.all(q <= self.upper - extra + 1e-12))

    def above_table(self, q, clearance: float | None = None) -> bool:
        c = self.table_clearance if clearance is None else clearance
        z_min = self.robot.safety["table_z"] + self.robot.safety["table_margin"] + c
        T = self.kin.frame_transforms(np.asarray(q, dtype=float))
        return bool(np.all(T[3:, 2, 3] >= z_min))  # frames 3.. (elbow on) and the tool

    def contacts(self, q) -> list[tuple[str, str, float]]:
        """Body pairs within ``body_clearance`` of each other at q (fingers open)."""
        self.data.qpos[:] = 0.0
        self.data.qpos[: self.n] = q
        mujoco.mj_forward(self.model, self.data)
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            b1 = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, self.model.geom_bodyid[c.geom1])
            b2 = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, self.model.geom_bodyid[c.geom2])
            if frozenset((b1, b2)) not in self._ignored:
                out.append((b1, b2, float(c.dist)))
        return out

    def collision_free(self, q) -> bool:
        return not self.contacts(q)

    def well_loaded(self, q) -> bool:
        return bool(np.min(np.diag(self.kin.mass_matrix(np.asarray(q, dtype=float)))) >= self.min_inertia)

    def usable(self, q, *, extra_margin: float = 0.0) -> bool:
        """All four checks (limits less margin + extra, table, bodies, inertia)."""
        q = np.asarray(q, dtype=float)
        return (self.in_limits(q, extra_margin) and self.above_table(q) and self.well_loaded(q)
                and self.collision_free(q))

    def why_not(self, q, *, extra_margin: float = 0.0) -> str | None:
        q = np.asarray(q, dtype=float)
        if not self.in_limits(q, extra_margin):
            return "outside the joint limits less the margin"
        if not self.above_table(q):
            return "too close to the table"
        if not self.well_loaded(q):
            return f"a joint inertia below {self.min_inertia} kg·m²"
        c = self.contacts(q)
        if c:
            return f"bodies {c[0][0]} and {c[0][1]} within {self.body_clearance} m"
        return None

    # ---- paths
    def segment_usable(self, qa, qb, steps: int = 25, skip_start: float = 0.0) -> bool:
        """Every point of the straight joint-space segment qa -> qb usable
        (table and bodies at half clearance: the segment is sampled), from
        fraction ``skip_start`` on (a start on the stops touches them)."""
        qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
        for s in np.linspace(skip_start, 1.0, steps):
            q = qa + s * (qb - qa)
            if not (self.above_table(q, 0.5 * self.table_clearance) and self.collision_free(q)):
                return False
            if s > 0.5 and not self.well_loaded(q):  # the end of a move is where the arm settles
                return False
        return True

    def transit(self, qa, qb) -> list[np.ndarray]:
        """Targets from qa to qb: [qb] when the straight segment is usable,
        else via the arm upright (shoulder at 0, elbow bent).

        A start whose joint inertias are below ``min_inertia`` (the home
        pose, elbow folded on its stop) is left first by unfolding the elbow
        alone (q4 into [0.9, 2.6]), with joint 3 still: it is joint 3 moving
        while light that the controller's gains cannot hold.
        """
        qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
        lead: list[np.ndarray] = []
        if self.n >= 4 and not self.well_loaded(qa):
            first = qa.copy()
            first[3] = float(np.clip(qa[3], 0.9, 2.6))
            first = np.clip(first, self.lower, self.upper)
            lead = [first]
            qa = first
        start_touching = not self.collision_free(qa)
        skip = 0.2 if start_touching else 0.0
        if self.segment_usable(qa, qb, skip_start=skip):
            return lead + [qb]
        if self.n < 4:
            raise ValueError("transit through the upright arm needs the 4-DOF layout")
        up = qb.copy()
        up[1] = 0.0
        up[3] = float(np.clip(up[3], 0.9, 1.6))
        if self.segment_usable(qa, up, skip_start=skip) and self.segment_usable(up, qb):
            return lead + [up, qb]
        mid = qa.copy()
        mid[1], mid[2], mid[3] = 0.0, 0.0, 1.2
        mid = np.clip(mid, self.lower, self.upper)
        for path in ([mid, up, qb], [mid, qb]):
            pts = [qa] + path
            if all(self.segment_usable(a, b, skip_start=skip if i == 0 else 0.0)
                   for i, (a, b) in enumerate(zip(pts[:-1], pts[1:]))):
                return lead + path
        raise ValueError(f"no usable joint-space path from {np.round(qa, 3)} to {np.round(qb, 3)}")

    def sample(self, count: int, rng: np.random.Generator, *, extra_margin: float = 0.0,
               fixed: dict[int, float] | None = None, max_tries: int = 200000) -> np.ndarray:
        """``count`` usable configurations uniform inside the limits less
        margin + extra (joints in ``fixed`` held at the given angle)."""
        lo, hi = self.lower + extra_margin, self.upper - extra_margin
        out = []
        tries = 0
        while len(out) < count:
            tries += 1
            if tries > max_tries:
                raise ValueError(f"found only {len(out)} usable configurations in {max_tries} tries")
            q = rng.uniform(lo, hi)
            for j, v in (fixed or {}).items():
                q[j] = v
            if self.usable(q, extra_margin=extra_margin):
                out.append(q)
        return np.array(out)


__all__ = ["MIN_JOINT_INERTIA", "Workspace"]
