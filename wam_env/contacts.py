"""The hand's contacts with the object in the simulation (issue 18, item 1):
where each touches, its normal into the object, the force on the object, the
link, and the friction MuJoCo applies there, as the record the database keeps
(:class:`wam_gad.records.GraspContacts`); their grasp's quality is
:func:`wam_gad.analysis.contact_quality` (GraspIt!'s ε and volume).

MuJoCo's contact frame has the normal first, from geom1 to geom2; it is turned
here to point into the object. The force is MuJoCo's (``mj_contactForce``: the
normal, then the two tangential components of the contact frame) in the base
frame, the world of the scene. The contacts are those of the last physics
step. A contact of condim 4 or more is a soft finger: its torsional friction
(MuJoCo's ``friction[2]``, m; the contact's five coefficients are tangent 1,
tangent 2, spin, roll 1, roll 2) is the quality's torsion.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wam_gad.records import GraspContacts


def hand_object_contacts(model: mujoco.MjModel, data: mujoco.MjData, hand_bodies: set[int], object_geoms,
                         object_body: int, max_radius: float, t: float) -> GraspContacts:
    """The contacts between the object's geoms (its convex parts) and any geom
    of ``hand_bodies``, stamped ``t`` (s, the episode's clock); ``max_radius``
    (m, the surface's farthest point from the centre of mass) scales torques."""
    parts = {int(g) for g in object_geoms}
    pos, nrm, frc, mu, tor, link = [], [], [], [], [], []
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if c.geom2 in parts:
            other, sign = c.geom1, 1.0
        elif c.geom1 in parts:
            other, sign = c.geom2, -1.0
        else:
            continue
        body = int(model.geom_bodyid[other])
        if body not in hand_bodies:
            continue
        frame = c.frame.reshape(3, 3)
        mujoco.mj_contactForce(model, data, i, f6)
        pos.append(c.pos.copy())
        nrm.append(sign * frame[0])
        frc.append(sign * (frame.T @ f6[:3]))        # MuJoCo's force is geom1's on geom2
        mu.append(float(c.friction[0]))
        tor.append(float(c.friction[2]) if c.dim >= 4 else 0.0)
        link.append(model.body(body).name)
    k = len(link)
    return GraspContacts(t=np.full(k, t), link=tuple(link), position=np.array(pos).reshape(k, 3),
                         normal=np.array(nrm).reshape(k, 3), force=np.array(frc).reshape(k, 3),
                         friction=np.array(mu, float), torsion=np.array(tor, float),
                         center=np.repeat(data.xipos[object_body][None], k, 0),
                         length=np.full(k, float(max_radius)))


def subtree(model: mujoco.MjModel, root: int) -> set[int]:
    """The body ``root`` and every body below it."""
    out = {root}
    for b in range(root + 1, model.nbody):           # MuJoCo numbers a parent before its children
        if int(model.body_parentid[b]) in out:
            out.add(b)
    return out
