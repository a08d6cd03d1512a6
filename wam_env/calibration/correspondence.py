"""Marker correspondence across calibration configurations (thesis §3.2.3.1).

The camera returns each configuration's markers unordered and unnamed. The
thesis matched them "by the shortest distance between marker locations over
each frame", which needs small steps and every marker visible. Here:

1. **Rigid-constellation matching.** The markers on link 1 keep their mutual
   distances whatever the joints do. For each configuration, reference
   triples are matched to observed triples with the same side lengths; each
   hypothesis gives a rigid transform (Kabsch), must rotate by the angle the
   joint readings say link 1 turned since the reference capture, and is
   scored by how many reference markers it brings within a gate of an
   observed one (optimal assignment, ``linear_sum_assignment``). Any order,
   a missing marker and stray reflections are tolerated; a symmetric
   constellation that stays ambiguous is reported.
2. **Telling link 3 from link 1.** In configurations where joints 2-3 differ
   from the reference capture, the link-3 marker no longer fits the link-1
   constellation; the labels that consistently drop out are the link-3
   markers. Without such configurations (no joint-2 arc) that is impossible
   and so is the calibration's z, and the error says so.
3. **Arc screening** (:func:`screen_arcs`). Within a sweep each moving
   marker draws a circle; observations off the best circle through three of
   them (RANSAC) are dropped, e.g. a stray reflection taken for a hidden
   link-3 marker.
4. **Model-based relabelling** (:func:`relabel_with_model`). After a first
   fit, every marker's position is predicted in every configuration and the
   observations are reassigned by optimal assignment within a gate; this
   recovers configurations left ambiguous by step 2 (e.g. a stray point next
   to the lone link-3 marker, or two of three link-3 markers).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from wam_bridge.tracking.frames import apply_transform, invert_transform
from wam_bridge.tracking.markers import correlate_markers, fit_rigid_transform
from wam_description.dh import DHChain

from .data import Capture, LabelledData
from .design import CalibrationDesign
from .errors import CorrespondenceError, DegenerateCalibrationError


@dataclass(frozen=True)
class CorrespondenceOptions:
    distance_tol_m: float = 0.005  # pairwise distances of a matched triple agree this well
    gate_m: float = 0.008  # a predicted marker and its observation lie this close
    angle_tol_rad: float = math.radians(5.0)  # hypothesis rotation vs joint-reading rotation
    min_triangle_height_m: float = 0.01  # reference triples flatter than this are not used


@dataclass(frozen=True)
class ConstellationMatch:
    assign: np.ndarray  # (n_ref,) index into the observed points, -1 when unmatched
    T: np.ndarray  # observed ≈ T reference
    rms: float
    inliers: int
    ambiguous: bool = False


def _rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _triangle_height(p: np.ndarray) -> float:
    """Smallest height of the triangle p[0], p[1], p[2] (0 when collinear)."""
    a, b, c = p
    area2 = np.linalg.norm(np.cross(b - a, c - a))
    longest = max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b))
    return float(area2 / longest) if longest > 0 else 0.0


def usable_triples(ref: np.ndarray, opts: CorrespondenceOptions) -> list[tuple[int, int, int]]:
    return [t for t in itertools.combinations(range(len(ref)), 3)
            if _triangle_height(ref[list(t)]) >= opts.min_triangle_height_m]


def match_constellation(ref: np.ndarray, pts: np.ndarray, opts: CorrespondenceOptions = CorrespondenceOptions(),
                        expected_angle: float | None = None,
                        triples: list[tuple[int, int, int]] | None = None) -> ConstellationMatch | None:
    """Match reference markers to observed points under a rigid motion;
    None when no hypothesis brings three reference markers onto observations.
    ``triples`` (from :func:`usable_triples`) can be passed to save recomputing
    them for every capture."""
    ref = np.asarray(ref, float).reshape(-1, 3)
    pts = np.asarray(pts, float).reshape(-1, 3)
    triples = usable_triples(ref, opts) if triples is None else triples
    if not triples:
        raise DegenerateCalibrationError(
            f"the {len(ref)} reference markers are collinear (no triangle higher than "
            f"{opts.min_triangle_height_m * 1e3:.0f} mm): a rigid correspondence needs three non-collinear "
            f"markers on link 1")
    if len(pts) < 3:
        return None
    Dr = np.linalg.norm(ref[:, None] - ref[None], axis=-1)
    Dp = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    tol = opts.distance_tol_m
    best: list[tuple[int, float, tuple[int, ...], np.ndarray]] = []
    seen: set[tuple[int, ...]] = set()
    complete = min(len(ref), len(pts))
    for a, b, c in triples:
        # Once a hypothesis accounts for every marker, the remaining reference
        # triples would only find it again; the candidates of the triple that
        # found it were all tried (which is where a symmetric twin shows up).
        if best and max(h[0] for h in best) == complete:
            break
        ii, jj = np.nonzero(np.abs(Dp - Dr[a, b]) < tol)
        for i, j in zip(ii, jj):
            if i == j:
                continue
            ks = np.nonzero((np.abs(Dp[i] - Dr[a, c]) < tol) & (np.abs(Dp[j] - Dr[b, c]) < tol))[0]
            for k in ks:
                if k in (i, j):
                    continue
                fit = fit_rigid_transform(ref[[a, b, c]], pts[[i, j, k]])
                angle_err = 0.0 if expected_angle is None else abs(_rotation_angle(fit.T[:3, :3]) - expected_angle)
                if angle_err > opts.angle_tol_rad:
                    continue
                assign = correlate_markers(apply_transform(fit.T, ref), pts, opts.gate_m)
                key = tuple(assign)
                if key in seen:
                    continue
                seen.add(key)
                n_in = int(np.sum(assign >= 0))
                if n_in < 3:
                    continue
                ok = assign >= 0
                refit = fit_rigid_transform(ref[ok], pts[assign[ok]])
                # ties between equally complete hypotheses go to the one turning
                # by the joint-reading angle (1° counts like 0.9 mm of rms)
                best.append((n_in, refit.rms + 0.05 * angle_err, key, refit.T, refit.rms))
    if not best:
        return None
    best.sort(key=lambda h: (-h[0], h[1]))
    n_in, _, key, T, rms = best[0]
    a0 = np.array(key)
    # A symmetric constellation: another hypothesis as complete and nearly as
    # tight that maps (at least three of) the same markers to other points.
    # Hypotheses fitting a different subset (another link's markers) are not.
    ambiguous = False
    for h in best[1:]:
        if h[0] != n_in or h[4] >= rms + 0.25 * tol:
            continue
        a1 = np.array(h[2])
        both = (a0 >= 0) & (a1 >= 0)
        if np.sum(both) >= 3 and np.any(a0[both] != a1[both]):
            ambiguous = True
            break
    return ConstellationMatch(a0.astype(int), T, rms, n_in, ambiguous)


def _link_angle(chain: DHChain, link: int, q: np.ndarray, q_ref: np.ndarray) -> float:
    """Angle link ``link`` turned between two configurations (what a rigid
    constellation on it must rotate by, seen from any fixed frame)."""
    Ra = chain.transform(q, link)[:3, :3]
    Rb = chain.transform(q_ref, link)[:3, :3]
    return _rotation_angle(Ra @ Rb.T)


@dataclass
class _Pass:
    capture: list[int] = field(default_factory=list)
    marker: list[int] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)
    missing: dict[int, list[int]] = field(default_factory=dict)
    unassigned: dict[int, int] = field(default_factory=dict)

    def add(self, c: int, m: int, p: np.ndarray) -> None:
        self.capture.append(c)
        self.marker.append(m)
        self.points.append(p)

    def result(self, captures: tuple[Capture, ...]) -> LabelledData:
        return LabelledData(captures, np.array(self.capture, dtype=int), np.array(self.marker, dtype=int),
                            np.array(self.points, dtype=float).reshape(-1, 3), self.missing, self.unassigned)


def _reference_capture(captures: tuple[Capture, ...], design: CalibrationDesign, chain: DHChain,
                       opts: CorrespondenceOptions) -> int:
    """A joint-1 capture with exactly the design's marker count whose
    constellation the other captures of its sweep confirm: each of its points
    must reappear (rigidly moved) in most of them. A capture where a stray
    reflection stands in for a hidden marker fails that test."""
    n = design.n_markers
    candidates = [i for i, c in enumerate(captures) if design.sweeps[c.sweep].joint == 1 and len(c.points) == n]
    for i in candidates:
        ref = captures[i]
        others = [c for j, c in enumerate(captures) if j != i and c.sweep == ref.sweep]
        if not others:
            return i
        seen = np.zeros(n)
        triples = usable_triples(ref.points, opts)
        for c in others:
            m = match_constellation(ref.points, c.points, opts, _link_angle(chain, 1, c.q, ref.q), triples)
            if m is not None:
                seen += m.assign >= 0
        if np.all(seen >= 0.5 * len(others)):
            return i
    raise CorrespondenceError(
        f"no joint-1 capture shows exactly the design's {n} markers in a constellation the other captures "
        f"confirm; one is needed as the reference (marker counts seen: {[len(c.points) for c in captures]})")


def _arc_outliers(pts: np.ndarray, gate_m: float, max_hypotheses: int = 400) -> np.ndarray:
    """Mask of points off the arc: RANSAC over the circles through every
    three observations (vectorised), keeping the circle with most points
    within ``gate_m``; a least-squares circle would be dragged toward a far
    outlier."""
    n = len(pts)
    tri = np.array(list(itertools.combinations(range(n), 3)))
    if len(tri) > max_hypotheses:
        tri = tri[np.random.default_rng(0).choice(len(tri), max_hypotheses, replace=False)]
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    ab, ac = b - a, c - a
    nrm = np.cross(ab, ac)
    nn = np.einsum("ij,ij->i", nrm, nrm)
    ok = nn > 1e-12
    if not np.any(ok):
        return np.zeros(n, dtype=bool)
    a, ab, ac, nrm, nn = a[ok], ab[ok], ac[ok], nrm[ok], nn[ok]
    # circumcentre of each triangle
    centre = a + (np.cross(nrm, ab) * np.einsum("ij,ij->i", ac, ac)[:, None]
                  + np.cross(ac, nrm) * np.einsum("ij,ij->i", ab, ab)[:, None]) / (2.0 * nn[:, None])
    r = np.linalg.norm(a - centre, axis=1)
    unit = nrm / np.sqrt(nn)[:, None]
    rel = pts[None, :, :] - centre[:, None, :]  # (T, n, 3)
    d = np.einsum("tnk,tk->tn", rel, unit)
    rho = np.linalg.norm(rel - d[..., None] * unit[:, None, :], axis=2)
    res = np.hypot(rho - r[:, None], d)
    best = int(np.argmax(np.sum(res <= gate_m, axis=1)))
    return res[best] > gate_m


def screen_arcs(data: LabelledData, design: CalibrationDesign, gate_m: float) -> LabelledData:
    """Drop observations that do not lie on their arc. Within one sweep every
    marker that moves draws a circle about the swept joint's axis; a point off
    that circle by more than ``gate_m`` is a mislabel (typically a stray
    reflection taken for a hidden marker) and is removed."""
    keep = np.ones(len(data.marker), dtype=bool)
    sweep_of = np.array([data.captures[c].sweep for c in data.capture], dtype=int)
    for si in range(len(design.sweeps)):
        for m in range(design.n_markers):
            if not design.uses(si, m):
                continue
            idx = np.nonzero((sweep_of == si) & (data.marker == m))[0]
            if len(idx) >= 4:
                keep[idx[_arc_outliers(data.points[idx], gate_m)]] = False
    if np.all(keep):
        return data
    missing = {k: list(v) for k, v in data.missing.items()}
    unassigned = dict(data.unassigned)
    for k in np.nonzero(~keep)[0]:
        c = int(data.capture[k])
        missing.setdefault(c, []).append(int(data.marker[k]))
        unassigned[c] = unassigned.get(c, 0) + 1
    return LabelledData(data.captures, data.capture[keep], data.marker[keep], data.points[keep],
                        {k: sorted(v) for k, v in missing.items()}, unassigned)


def label_captures(captures: list[Capture] | tuple[Capture, ...], design: CalibrationDesign, chain: DHChain,
                   opts: CorrespondenceOptions = CorrespondenceOptions()) -> LabelledData:
    """Give every observed point a design marker index (steps 1-2 above)."""
    captures = tuple(captures)
    n = design.n_markers
    if not captures:
        raise DegenerateCalibrationError("no captures: nothing to calibrate from")
    ref_i = _reference_capture(captures, design, chain, opts)
    ref = captures[ref_i]
    link1 = [m for m in range(n) if design.marker_links[m] == 1]
    higher = [m for m in range(n) if design.marker_links[m] > 1]
    top_link = max(design.marker_links)
    if len(link1) < 3:
        raise DegenerateCalibrationError(f"the design has {len(link1)} marker(s) on link 1; the correspondence "
                                         f"and the arcs of §3.2.3.1 need at least 3")

    def same_arm(c: Capture) -> bool:  # links 2..top placed as in the reference, relative to link 1
        return bool(np.allclose(c.q[1:top_link], ref.q[1:top_link], atol=1e-9))

    matches: list[ConstellationMatch | None] = []
    ref_triples = usable_triples(ref.points, opts)
    for i, c in enumerate(captures):
        m = match_constellation(ref.points, c.points, opts, _link_angle(chain, 1, c.q, ref.q), ref_triples)
        if m is not None and m.ambiguous:
            raise CorrespondenceError(
                f"capture {i} (q = {np.round(c.q, 3).tolist()}): two labellings of the markers fit equally "
                f"well; the link-1 markers are placed (nearly) symmetrically, move one")
        matches.append(m)

    # Which reference labels are the higher-link markers: those that stop
    # fitting the link-1 constellation once joints 2..top move.
    label_to_marker = np.full(n, -1, dtype=int)
    if higher:
        moved = [i for i, c in enumerate(captures) if not same_arm(c) and matches[i] is not None]
        if not moved and any(not same_arm(c) for c in captures):
            # joint-2 configurations exist, but the link-1 markers matched in none
            if any(not usable_triples(ref.points[list(sub)], opts)
                   for sub in itertools.combinations(range(n), len(link1))):
                raise DegenerateCalibrationError(
                    f"the link-1 markers are collinear (no triangle among them higher than "
                    f"{opts.min_triangle_height_m * 1e3:.0f} mm): their rigid correspondence and the rotation "
                    f"about their line are undetermined; place them off one line")
            raise CorrespondenceError("the link-1 markers could not be matched in any capture where joints 2-3 "
                                      "moved: at least three of them must be visible there")
        if not moved:
            raise DegenerateCalibrationError(
                "no capture moves joints 2-3 away from the reference configuration: nothing tells the "
                f"link-{top_link} marker from the link-1 markers, and the base origin's height (z) and the yaw "
                "about z0 are unobservable. The joint-2 arc is missing (the link-3 marker while joint 2 "
                "sweeps, thesis §3.2.3.1)")
        fits = np.array([[matches[i].assign[lab] >= 0 for lab in range(n)] for i in moved])
        frac = fits.mean(axis=0)
        higher_labels = [lab for lab in range(n) if frac[lab] < 0.5]
        if len(higher_labels) != len(higher):
            raise CorrespondenceError(
                f"expected {len(higher)} marker(s) moving relative to link 1 when joints 2-3 move, found "
                f"{len(higher_labels)} (share of moved captures in which each reference marker still fits the "
                f"link-1 constellation: {np.round(frac, 2).tolist()})")
        link1_labels = [lab for lab in range(n) if lab not in higher_labels]
        label_to_marker[link1_labels] = link1
        label_to_marker[higher_labels] = higher
    else:
        higher_labels, link1_labels = [], list(range(n))
        label_to_marker[:] = link1

    # Captures where the higher links moved: match the link-1 markers alone,
    # so the higher-link group cannot compete for the rigid fit.
    if higher:
        link1_triples = usable_triples(ref.points[link1_labels], opts)
        higher_triples = usable_triples(ref.points[higher_labels], opts) if len(higher_labels) >= 3 else []
        for i, c in enumerate(captures):
            if not same_arm(c):
                m1 = match_constellation(ref.points[link1_labels], c.points, opts,
                                         _link_angle(chain, 1, c.q, ref.q), link1_triples)
                if m1 is None:
                    matches[i] = None
                else:
                    full = np.full(n, -1, dtype=int)
                    full[link1_labels] = m1.assign
                    matches[i] = ConstellationMatch(full, m1.T, m1.rms, m1.inliers, m1.ambiguous)

    out = _Pass()
    for i, c in enumerate(captures):
        m = matches[i]
        if m is None:
            out.missing[i] = list(range(n))
            out.unassigned[i] = len(c.points)
            continue
        used = set()
        labels = range(n) if same_arm(c) else link1_labels
        for lab in labels:
            if m.assign[lab] >= 0:
                out.add(i, int(label_to_marker[lab]), c.points[m.assign[lab]])
                used.add(int(m.assign[lab]))
        if not same_arm(c) and higher_labels:
            left = [k for k in range(len(c.points)) if k not in used]
            if len(higher_labels) == 1:
                if len(left) == 1:
                    out.add(i, int(label_to_marker[higher_labels[0]]), c.points[left[0]])
                    used.add(left[0])
            elif higher_triples and len(left) >= 3:
                hm = match_constellation(ref.points[higher_labels], c.points[left], opts,
                                         _link_angle(chain, top_link, c.q, ref.q), higher_triples)
                if hm is not None and not hm.ambiguous:
                    for j, lab in enumerate(higher_labels):
                        if hm.assign[j] >= 0:
                            out.add(i, int(label_to_marker[lab]), c.points[left[hm.assign[j]]])
                            used.add(left[hm.assign[j]])
        got = {mk for cc, mk in zip(out.capture, out.marker) if cc == i}
        if len(got) < n:
            out.missing[i] = [mk for mk in range(n) if mk not in got]
        if len(used) < len(c.points):
            out.unassigned[i] = len(c.points) - len(used)
    return screen_arcs(out.result(captures), design, opts.gate_m)


def relabel_with_model(captures: tuple[Capture, ...], design: CalibrationDesign, chain: DHChain,
                       T_base_camera: np.ndarray, offsets: np.ndarray, gate_m: float) -> LabelledData:
    """Step 3: assign observations to the markers a fitted model predicts
    (``T_camera^base T_0^k(q) s_i``), by optimal assignment within ``gate_m``."""
    T_cb = invert_transform(T_base_camera)
    out = _Pass()
    n = design.n_markers
    for i, c in enumerate(captures):
        pred = np.array([apply_transform(T_cb, apply_transform(chain.transform(c.q, design.marker_links[m]),
                                                               offsets[m])) for m in range(n)])
        assign = correlate_markers(pred, c.points, gate_m)
        for m in range(n):
            if assign[m] >= 0:
                out.add(i, m, c.points[assign[m]])
        if np.any(assign < 0):
            out.missing[i] = [m for m in range(n) if assign[m] < 0]
        if int(np.sum(assign >= 0)) < len(c.points):
            out.unassigned[i] = len(c.points) - int(np.sum(assign >= 0))
    return out.result(captures)
