#!/usr/bin/env python
"""Benchmark of the grasp quality measures (issue 18, item 2): the error of ε and
of the GWS volume against the cases derived by hand in
tests/analysis/test_grasp_quality.py, and the time of one measure.

Cases: twelve frictionless contacts on a cube (L1 and L∞, three offsets), two
soft fingers antipodal on a sphere (L1, three μ/γ/edges). Speed: a generic
three-finger grasp of a cylinder (soft fingers, 8 cone edges), L1, median of
repeated calls; L∞ of the same grasp at 4 edges for scale. Goals: ε error
≤ 1e-9, volume relative error ≤ 1e-9, ≤ 5 ms per L1 grasp. `objects` counts
the scene's graspable objects (issue 18, item 3 asks for 20).

Run: .venv/bin/python scripts/bench_grasp_quality.py   (last line: one JSON object)
"""

from __future__ import annotations

import json
import math
import statistics
import time

import numpy as np

from wam_description.objects import OBJECTS
from wam_env.cli import OneLineParser
from wam_gad.analysis import Contact, grasp_quality


def cube_twelve(b: float) -> list[Contact]:
    out = []
    for s in (1, -1):
        for o in (1, -1):
            out.append(Contact(np.array([s, 0, o * b]), np.array([-s, 0, 0]), friction=0))
            out.append(Contact(np.array([o * b, s, 0]), np.array([0, -s, 0]), friction=0))
            out.append(Contact(np.array([0, o * b, s]), np.array([0, 0, -s]), friction=0))
    return out


def cylinder_three() -> list[Contact]:
    out = []
    for k, z in zip(range(3), (0.0, 0.01, -0.01)):
        a = 2 * math.pi * k / 3 + 0.2
        out.append(Contact(np.array([0.04 * math.cos(a), 0.04 * math.sin(a), z]),
                           -np.array([math.cos(a + 0.1), math.sin(a + 0.1), 0.05]), 0.6, 0.01))
    return out


def cases() -> list[tuple[str, float, float, float | None, float | None]]:
    """(name, ε, volume, expected ε, expected volume)."""
    rows = []
    for b in (0.25, 0.5, 1.5):
        q = grasp_quality(cube_twelve(b), np.zeros(3), 1.0)
        rows.append((f"cube 12 frictionless, L1, c={b}", q.epsilon, q.volume, min(1, b) / math.sqrt(3),
                     (4 * b) ** 3 * 8 / 720))
        q = grasp_quality(cube_twelve(b), np.zeros(3), 1.0, norm="Linf")
        rows.append((f"cube 12 frictionless, Linf, c={b}", q.epsilon, q.volume, 2 * b / math.sqrt(1 + b * b),
                     (8 * b) ** 3))
    for mu, g, m in ((0.5, 0.3, 8), (1.0, 0.1, 4), (0.3, 0.5, 16)):
        cs = [Contact(np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]), mu, g),
              Contact(np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]), mu, g)]
        q = grasp_quality(cs, np.zeros(3), 1.0, edges=m)
        k = math.sqrt(2) * mu * math.cos(math.pi / m)
        rows.append((f"sphere 2 soft antipodal, L1, mu={mu} gamma={g} edges={m}", q.epsilon, q.volume,
                     min(1 / math.sqrt(2 / k ** 2 + 1 / g ** 2), k / math.sqrt(4 + k ** 2)), None))
    return rows


def timed(f, n: int) -> float:
    """Median seconds of n calls."""
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return statistics.median(t)


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=200, help="calls timed per L1 measure")
    args = ap.parse_args()
    rows = cases()
    print(f"{'case':58s} {'epsilon':>12s} {'expected':>12s} {'|err|':>9s} {'volume':>12s} {'rel err':>9s}")
    eps_err, vol_err = 0.0, 0.0
    for name, e, v, e0, v0 in rows:
        ee = abs(e - e0)
        ve = abs(v - v0) / v0 if v0 else None
        eps_err = max(eps_err, ee)
        vol_err = max(vol_err, ve or 0.0)
        print(f"{name:58s} {e:12.9f} {e0:12.9f} {ee:9.1e} {v:12.6g} {'' if ve is None else f'{ve:9.1e}'}")
    cs = cylinder_three()
    l1_ms = 1e3 * timed(lambda: grasp_quality(cs, np.zeros(3), 0.05), args.repeat)
    linf_ms = 1e3 * timed(lambda: grasp_quality(cs, np.zeros(3), 0.05, edges=4, norm="Linf"), 5)
    print(f"\nthree soft fingers on a cylinder: L1, 8 edges {l1_ms:.2f} ms per grasp (goal 5); "
          f"Linf, 4 edges {linf_ms:.0f} ms")
    print(f"graspable objects in the scene: {len(OBJECTS)} ({', '.join(sorted(OBJECTS))}; issue 18 item 3 asks 20)")
    print(json.dumps({"epsilon_max_abs_err": eps_err, "volume_max_rel_err": vol_err,
                      "quality_ms_per_grasp": round(l1_ms, 3), "quality_ms_per_grasp_linf_4_edges": round(linf_ms, 1),
                      "objects": len(OBJECTS)}))


if __name__ == "__main__":
    main()
