"""The grasp of a recorded episode, from its hand–object contacts (issue 18):
each instant's quality (:func:`contact_quality`, GraspIt!'s ε and volume of
:mod:`.quality`) and the episode's summary at the hold (:func:`summarise_grasp`).

The hold is the episode's last instant with the hand on the object: for a
successful grasp, the object lifted in the hand when the episode ends; for a
failed one, the last touch before it slipped or was let go. Contacts per
finger are counted there; first-contact times are each finger's (and the
palm's) first touch in the episode.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..records import CONTACT_PARTS, GraspContacts
from .quality import Contact, GraspQuality, Norm, grasp_quality

EDGES = 8          #: friction cone edges of the stored quality (GraspIt!'s default)
NORM: Norm = "L1"  #: the stored quality's norm (GraspIt!'s default: a bound on the sum of the normal forces)


def contact_quality(contacts: GraspContacts, edges: int = EDGES, norm: Norm = NORM) -> GraspQuality:
    """ε and volume of one instant's contacts (no contacts: ε = 0)."""
    times = contacts.times()
    if len(times) > 1:
        raise ValueError(f"contact_quality: {len(times)} instants; take one with contacts.at(t)")
    if not len(contacts):
        return grasp_quality([], np.zeros(3), 1.0, edges=edges, norm=norm)
    cs = [Contact(p, n, float(mu), float(g))
          for p, n, mu, g in zip(contacts.position, contacts.normal, contacts.friction, contacts.torsion)]
    return grasp_quality(cs, contacts.center[0], float(contacts.length[0]), edges=edges, norm=norm)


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

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GraspSummary:
        return cls(**d)


def summarise_grasp(contacts: GraspContacts, edges: int = EDGES, norm: Norm = NORM) -> GraspSummary | None:
    """The summary of an episode's contacts (all its instants); None if the
    hand never touched the object."""
    if not len(contacts):
        return None
    t_hold = float(contacts.t.max())
    hold = contacts.at(t_hold)
    q = contact_quality(hold, edges, norm)
    fingers = np.array(contacts.finger)
    first = {p: float(contacts.t[fingers == p].min()) if (fingers == p).any() else None for p in CONTACT_PARTS}
    return GraspSummary(t_hold=t_hold, contacts=len(hold), per_finger=hold.per_finger(), first_contact=first,
                        epsilon=q.epsilon, volume=q.volume, force_closure=q.force_closure, edges=edges, norm=norm)
