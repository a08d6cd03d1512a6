"""Charts drawn on the server as SVG: stacked line panels sharing a time
axis, and bars with confidence intervals. No JavaScript, no plotting
library in the request path: a chart is a string, cheap to make and to cache
in the browser, and prints and zooms as the vector drawing it is."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

import numpy as np

# Okabe & Ito's palette: told apart also by people with colour-vision deficiencies
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000")
_LEFT, _RIGHT, _TOP, _GAP, _AXIS = 64, 16, 22, 26, 30


@dataclass
class Line:
    label: str
    x: np.ndarray
    y: np.ndarray
    color: str = PALETTE[0]
    dashed: bool = False


@dataclass
class Panel:
    title: str
    lines: list[Line] = field(default_factory=list)
    unit: str = ""


def nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """About ``n`` round values spanning [lo, hi] (1, 2 or 5 times a power of ten apart)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / max(1, n)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    return [round(first + k * step, 12) for k in range(int((hi - first) / step + 1e-9) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _range(values: list[np.ndarray]) -> tuple[float, float]:
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if len(v)]
    if not finite:
        return 0.0, 1.0
    lo, hi = min(float(v.min()) for v in finite), max(float(v.max()) for v in finite)
    if hi - lo < 1e-12:
        pad = max(abs(lo) * 0.05, 1e-3)
        return lo - pad, hi + pad
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def _points(x: np.ndarray, y: np.ndarray, sx, sy) -> list[str]:
    """Polyline point lists, broken at NaN gaps."""
    ok = np.isfinite(x) & np.isfinite(y)
    runs, cur = [], []
    for xi, yi, good in zip(sx(x), sy(y), ok):
        if good:
            cur.append(f"{xi:.1f},{yi:.1f}")
        elif cur:
            runs.append(" ".join(cur))
            cur = []
    if cur:
        runs.append(" ".join(cur))
    return runs


def line_chart(panels: Sequence[Panel], *, width: int = 900, panel_height: int = 120, x_label: str = "t [s]",
               title: str = "", shared_x: bool = True) -> str:
    """Panels stacked top to bottom, each with its own y axis; x shared."""
    panels = [p for p in panels if p.lines] or [Panel("no data")]
    plot_w = width - _LEFT - _RIGHT
    head = _TOP if title else 6
    height = head + len(panels) * (panel_height + _GAP) + _AXIS
    xs = [ln.x for p in panels for ln in p.lines]
    x_lo, x_hi = _range(xs) if xs else (0.0, 1.0)
    if xs and all(len(x) and np.isfinite(x).any() for x in xs):
        x_lo = min(float(np.nanmin(x)) for x in xs)
        x_hi = max(float(np.nanmax(x)) for x in xs)
        if x_hi <= x_lo:
            x_hi = x_lo + 1.0
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" '
           f'height="{height}" font-family="sans-serif" font-size="11" role="img">',
           f'<rect width="{width}" height="{height}" fill="white"/>']
    if title:
        out.append(f'<text x="{_LEFT}" y="15" font-size="13" font-weight="bold">{escape(title)}</text>')

    def sx(x):
        return _LEFT + (np.asarray(x, dtype=float) - x_lo) / (x_hi - x_lo) * plot_w

    for k, p in enumerate(panels):
        top = head + k * (panel_height + _GAP) + 14
        y_lo, y_hi = _range([ln.y for ln in p.lines])

        def sy(y, top=top, y_lo=y_lo, y_hi=y_hi):
            return top + panel_height - (np.asarray(y, dtype=float) - y_lo) / (y_hi - y_lo) * panel_height

        out.append(f'<g class="panel" data-title="{escape(p.title)}">')
        out.append(f'<text x="{_LEFT}" y="{top - 4}" font-weight="bold">{escape(p.title)}'
                   f'{(" [" + escape(p.unit) + "]") if p.unit else ""}</text>')
        out.append(f'<rect x="{_LEFT}" y="{top}" width="{plot_w}" height="{panel_height}" fill="none" '
                   f'stroke="#bbb"/>')
        for v in nice_ticks(y_lo, y_hi):
            y = float(sy(v))
            out.append(f'<line x1="{_LEFT}" x2="{_LEFT + plot_w}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>'
                       f'<text x="{_LEFT - 4}" y="{y + 4:.1f}" text-anchor="end" fill="#555">{_fmt(v)}</text>')
        legend_x = _LEFT + plot_w
        for ln in reversed(p.lines):
            label = escape(ln.label)
            legend_x -= 8 + 7 * len(ln.label) + 18
            dash = ' stroke-dasharray="5,3"' if ln.dashed else ""
            out.append(f'<line x1="{legend_x}" x2="{legend_x + 14}" y1="{top - 8}" y2="{top - 8}" '
                       f'stroke="{ln.color}" stroke-width="2"{dash}/>'
                       f'<text x="{legend_x + 17}" y="{top - 4}">{label}</text>')
        for ln in p.lines:
            dash = ' stroke-dasharray="5,3"' if ln.dashed else ""
            for pts in _points(ln.x, ln.y, sx, sy):
                out.append(f'<polyline class="series" data-label="{escape(ln.label)}" fill="none" '
                           f'stroke="{ln.color}" stroke-width="1.3"{dash} points="{pts}"/>')
        out.append("</g>")
    base = head + len(panels) * (panel_height + _GAP) - _GAP + 14
    for v in nice_ticks(x_lo, x_hi, 8):
        x = float(sx(v))
        out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{base}" y2="{base + 4}" stroke="#555"/>'
                   f'<text x="{x:.1f}" y="{base + 15}" text-anchor="middle" fill="#555">{_fmt(v)}</text>')
    out.append(f'<text x="{_LEFT + plot_w}" y="{base + 27}" text-anchor="end" fill="#555">{escape(x_label)}</text>')
    out.append("</svg>")
    return "".join(out)


def bar_chart(labels: Sequence[str], values: Sequence[float], *, lo: Sequence[float] | None = None,
              hi: Sequence[float] | None = None, notes: Sequence[str] | None = None, width: int = 900,
              bar_height: int = 20, title: str = "", unit: str = "", x_max: float | None = None) -> str:
    """Horizontal bars, one per label, with optional interval whiskers
    (``lo``..``hi``) and a note at the end of each bar (e.g. ``7/10``)."""
    n = len(labels)
    label_w = min(260, 12 + 7 * max([len(s) for s in labels] or [4]))
    plot_w = width - label_w - 90
    head = _TOP if title else 6
    height = head + max(1, n) * (bar_height + 6) + _AXIS
    finite = [v for v in list(values) + list(hi or []) if v is not None and math.isfinite(v)]
    top = x_max if x_max is not None else (max(finite) if finite else 1.0) or 1.0

    def sx(v):
        return label_w + max(0.0, min(1.0, v / top)) * plot_w

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" '
           f'height="{height}" font-family="sans-serif" font-size="11" role="img">',
           f'<rect width="{width}" height="{height}" fill="white"/>']
    if title:
        out.append(f'<text x="8" y="15" font-size="13" font-weight="bold">{escape(title)}</text>')
    base = head + max(1, n) * (bar_height + 6) + 4
    for v in nice_ticks(0.0, top, 5):
        x = sx(v)
        out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{head}" y2="{base}" stroke="#eee"/>'
                   f'<text x="{x:.1f}" y="{base + 14}" text-anchor="middle" fill="#555">{_fmt(v)}</text>')
    for k, label in enumerate(labels):
        y = head + k * (bar_height + 6) + 4
        v = values[k]
        out.append(f'<text x="{label_w - 6}" y="{y + bar_height * 0.7:.1f}" text-anchor="end">{escape(label)}</text>')
        if v is not None and math.isfinite(v):
            out.append(f'<rect class="bar" data-label="{escape(label)}" x="{label_w}" y="{y}" '
                       f'width="{sx(v) - label_w:.1f}" height="{bar_height}" fill="{PALETTE[0]}" opacity="0.8"/>')
        if lo is not None and hi is not None:
            a, b = sx(lo[k]), sx(hi[k])
            mid = y + bar_height / 2
            out.append(f'<path d="M{a:.1f},{mid - 5:.1f}v10M{a:.1f},{mid:.1f}H{b:.1f}M{b:.1f},{mid - 5:.1f}v10" '
                       f'stroke="#222" fill="none"/>')
        if notes is not None:
            out.append(f'<text x="{label_w + plot_w + 6}" y="{y + bar_height * 0.7:.1f}" fill="#333">'
                       f'{escape(notes[k])}</text>')
    if unit:
        out.append(f'<text x="{label_w + plot_w}" y="{base + 26}" text-anchor="end" fill="#555">{escape(unit)}</text>')
    out.append("</svg>")
    return "".join(out)
