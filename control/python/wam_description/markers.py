"""The calibration markers on the arm (thesis §3.2.3.1): which D-H link each
is fixed to and where on it. The thesis glues four markers to link 1 and one
(marker M) to link 3; the emulated lab mounts them there and the calibration
designs list them."""

from __future__ import annotations

import numpy as np

THESIS_MARKER_LINKS = (1, 1, 1, 1, 3)   # the last is marker M


def default_marker_offsets(marker_links: tuple[int, ...]) -> np.ndarray:
    """Plausible, deliberately asymmetric marker positions (m) in their D-H
    link frames. Link 1 (α = -π/2): y1 points down z0, so ``-y`` is the
    height above the shoulder; x1/z1 are radial. Link 3: ``+y3`` points back
    along the upper arm toward the shoulder."""
    link1 = [(0.12, 0.10, 0.03), (0.05, 0.18, -0.11), (-0.09, 0.06, 0.10), (0.02, 0.24, 0.13),
             (-0.11, 0.15, -0.04), (0.07, 0.03, 0.12)]
    link3 = [(0.04, 0.16, 0.06), (-0.05, 0.25, 0.05), (0.06, 0.32, -0.04)]
    out, i1, i3 = [], 0, 0
    for link in marker_links:
        if link == 1:
            out.append(link1[i1 % len(link1)])
            i1 += 1
        else:
            out.append(link3[i3 % len(link3)])
            i3 += 1
    return np.array(out, dtype=float)
