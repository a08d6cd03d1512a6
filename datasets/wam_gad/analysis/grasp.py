"""The grasp of a recorded episode, from its hand–object contacts (issue 18):
each instant's quality (:func:`contact_quality`, GraspIt!'s ε and volume of
:mod:`.quality`) and the episode's summary at the hold (:func:`summarise_grasp`).

The hold is the episode's last instant with the hand on the object: for a
successful grasp, the object lifted in the hand when the episode ends; for a
failed one, the last touch before it slipped or was let go. Contacts per
finger are counted there; first-contact times are each finger's (and the
palm's) first touch in the episode.

The grip starts at the first instant two parts of the hand (two fingers, or a
finger and the palm) touch the object; from then to the hold the object is
held, and its slip is how far it moves in the tool frame (the palm, from the
joint positions by the D-H kinematics, eq. 2.2) over that time: the largest
distance (m) and rotation (rad) of its tracked pose there from its pose at
the first tracked frame of the grip (:func:`object_in_tool`; the tracker's
noise, about a millimetre, is its floor).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from wam_description.dh import DHChain
from wam_description.geometry import quat_xyzw_to_mat

from ..records import CONTACT_PARTS, GraspContacts
from .quality import Contact, GraspQuality, Norm, grasp_quality

EDGES = 8          #: friction cone edges of the stored quality (GraspIt!'s default)
NORM: Norm = "L1"  #: the stored quality's norm (GraspIt!'s default: a bound on the sum of the normal forces)


def contacts_of(contacts: GraspContacts) -> list[Contact]:
    """The record's rows as the quality's contacts (same frame)."""
    return [Contact(p, n, float(mu), float(g))
            for p, n, mu, g in zip(contacts.position, contacts.normal, contacts.friction, contacts.torsion)]


def contact_quality(contacts: GraspContacts, edges: int = EDGES, norm: Norm = NORM) -> GraspQuality:
    """ε and volume of one instant's contacts (no contacts: ε = 0)."""
    times = contacts.times()
    if len(times) > 1:
        raise ValueError(f"contact_quality: {len(times)} instants; take one with contacts.at(t)")
    if not len(contacts):
        return grasp_quality([], np.zeros(3), 1.0, edges=edges, norm=norm)
    return grasp_quality(contacts_of(contacts), contacts.center[0], float(contacts.length[0]), edges=edges, norm=norm)


@dataclass(frozen=True)
class GraspSummary:
    """An episode's grasp, as the database keeps it (``experiment.grasp_*``)."""

    t_hold: float                          # s, the last instant with the hand on the object
    contacts: int                          # contacts then
    per_finger: dict[str, int]             # contacts then, by finger and palm
    first_contact: dict[str, float | None]  # s, each finger's (and the palm's) first touch; None: never
    epsilon: float                         # GraspIt!'s ε at the hold (0: no force closure)
    volume: float                          # of the grasp wrench space at the hold
    force_closure: bool
    edges: int
    norm: str
    grip_t: float | None = None            # s, the first instant two parts of the hand touch; None: never
    held_s: float = 0.0                     # s, from the grip to the hold
    slip_m: float | None = None            # m, the object's largest displacement in the tool frame while held
    slip_rad: float | None = None          # rad, its largest rotation there; None: not tracked while held

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GraspSummary:
        return cls(**d)


@dataclass(frozen=True)
class ObjectInTool:
    """The tracked object's pose in the tool frame at f tracking frames."""

    t: np.ndarray          # (f,) s
    position: np.ndarray   # (f, 3) m
    rotation: np.ndarray   # (f, 3, 3)

    @classmethod
    def concat(cls, parts: list[ObjectInTool]) -> ObjectInTool:
        if not parts:
            return cls(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)))
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in ("t", "position", "rotation")))


def object_in_tool(chain: DHChain, tick_t: np.ndarray, tick_q: np.ndarray, frame_t: np.ndarray,
                   tracked: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> ObjectInTool:
    """The object's tracked pose (base frame; quaternion w, x, y, z) in the
    tool frame of the last tick at or before each tracked frame (frames
    before the first tick, or untracked, are left out)."""
    i = np.searchsorted(tick_t, frame_t, side="right") - 1
    keep = (i >= 0) & np.asarray(tracked, bool) & np.isfinite(position).all(axis=1)
    if not keep.any():
        return ObjectInTool.concat([])
    T = chain.tool(tick_q[i[keep]])
    R_obj = quat_xyzw_to_mat(np.asarray(quaternion, float)[keep][:, [1, 2, 3, 0]])   # stored w, x, y, z
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    p = np.einsum("fij,fj->fi", Rt, position[keep] - T[:, :3, 3])
    return ObjectInTool(np.asarray(frame_t, float)[keep], p, Rt @ R_obj)


def grip_time(contacts: GraspContacts) -> float | None:
    """The first instant two parts of the hand touch the object."""
    fingers = np.array(contacts.finger)
    for t in contacts.times():
        if len(set(fingers[contacts.t == t])) >= 2:
            return float(t)
    return None


def slip(pose: ObjectInTool, t0: float, t1: float) -> tuple[float, float] | None:
    """Largest displacement (m) and rotation (rad) of the object in the tool
    frame over [t0, t1], from its first tracked pose there; None if untracked."""
    sel = (pose.t >= t0) & (pose.t <= t1)
    if not sel.any():
        return None
    p, R = pose.position[sel], pose.rotation[sel]
    cos = np.clip((np.einsum("ij,fij->f", R[0], R) - 1.0) / 2.0, -1.0, 1.0)   # trace(R0ᵀ R) = 1 + 2 cos θ
    return float(np.linalg.norm(p - p[0], axis=1).max()), float(np.arccos(cos).max())


def summarise_grasp(contacts: GraspContacts, edges: int = EDGES, norm: Norm = NORM,
                    pose: ObjectInTool | None = None) -> GraspSummary | None:
    """The summary of an episode's contacts (all its instants), with the
    object's slip where its pose in the tool frame is given; None if the hand
    never touched the object."""
    if not len(contacts):
        return None
    t_hold = float(contacts.t.max())
    hold = contacts.at(t_hold)
    q = contact_quality(hold, edges, norm)
    fingers = np.array(contacts.finger)
    first = {p: float(contacts.t[fingers == p].min()) if (fingers == p).any() else None for p in CONTACT_PARTS}
    grip = grip_time(contacts)
    moved = slip(pose, grip, t_hold) if pose is not None and grip is not None else None
    return GraspSummary(t_hold=t_hold, contacts=len(hold), per_finger=hold.per_finger(), first_contact=first,
                        epsilon=q.epsilon, volume=q.volume, force_closure=q.force_closure, edges=edges, norm=norm,
                        grip_t=grip, held_s=0.0 if grip is None else t_hold - grip,
                        slip_m=None if moved is None else moved[0], slip_rad=None if moved is None else moved[1])
