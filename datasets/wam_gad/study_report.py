"""A grasp study's report (``wam experiment report``, and the website's
``/studies/ID``): success per object and policy with 95 % Wilson
intervals, success along each perturbed axis, whether GraspIt!'s ε at the
hold predicts success (the area under its ROC curve), hold-time and slip
distributions, and failures by the hand's first contact.

Counted: the study's finished episodes (success, failure, aborted) not
excluded; an episode that never touched the object has ε = 0.
"""

from __future__ import annotations

import html
import json
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .db import Database, ExperimentFilter, StudyRecord
from .records import Outcome
from .statistics import Rate
from .store import ExperimentRecord
from .web import svg

AXES = ("approach", "mass_scale", "friction", "pose_error_mm")
INTERRUPTED = "interrupted"   #: the label of an episode an interruption cut short (``wam experiment run``)


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``scores`` predicting ``positive``: the
    probability that a positive scores above a negative, ties counting half
    (the Mann-Whitney U over n₊n₋). None without both classes."""
    s, y = np.asarray(scores, float), np.asarray(positive, bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return None
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def roc_curve(scores: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """False and true positive rates at every threshold (score ≥ t), from (0, 0) to (1, 1)."""
    s, y = np.asarray(scores, float), np.asarray(positive, bool)
    thresholds = np.r_[np.inf, np.unique(s)[::-1]]
    tpr = np.array([(s[y] >= t).mean() if y.any() else 0.0 for t in thresholds])
    fpr = np.array([(s[~y] >= t).mean() if (~y).any() else 0.0 for t in thresholds])
    return fpr, tpr


def failure_mode(r: ExperimentRecord) -> str:
    """How a failed grasp began: never touched; touched by one part only; or the part that touched first."""
    g = r.grasp
    if g is None:
        return "never touched"
    touched = {k: t for k, t in g.first_contact.items() if t is not None}
    if len(touched) <= 1:
        return f"only {next(iter(touched), 'one part')} touched"
    return f"{min(touched, key=touched.get)} touched first"


@dataclass
class StudyReport:
    study: dict[str, Any]
    episodes: int
    successes: int
    by_object_policy: list[dict]              # key "object · policy", n, successes, rate, ci95
    by_axis: dict[str, list[dict]]            # an axis with more than one value: its rates
    epsilon_auc: float | None                 # ε at the hold predicting success
    epsilon_auc_by_policy: dict[str, float | None]   # the same within each policy's episodes
    epsilon: dict[str, list[float]]           # ε of successes and of failures
    held_s: dict[str, list[float]]            # grip to hold (s), successes and failures that gripped
    slip_mm: dict[str, list[float]]
    failure_modes: dict[str, dict[str, int]]  # object -> mode -> count
    interrupted: int = 0                      # episodes left incomplete and excluded
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _rates(rows: list[tuple[str, bool]]) -> list[dict]:
    groups: dict[str, list[bool]] = defaultdict(list)
    for k, ok in rows:
        groups[k].append(ok)
    return [Rate(k, len(v), sum(v)).to_json() for k, v in groups.items()]


def _axis_value(v: Any) -> str:
    if v is None:
        return "drawn"
    if isinstance(v, list):
        return f"({', '.join(f'{x:g}' for x in v)})"
    return f"{v:g}" if isinstance(v, float) else str(v)


def build_report(db: Database, study: StudyRecord) -> StudyReport:
    """The report of ``study`` from the database's records."""
    allrec = db.experiments(ExperimentFilter(study=study.uuid))
    recs = [r for r in allrec if r.outcome in (Outcome.SUCCESS, Outcome.FAILURE) and not r.excluded
            and r.info.study_cell]
    # cut short: marked by a resumed run, or still incomplete or aborted (a run killed and not yet resumed)
    interrupted = sum(INTERRUPTED in r.labels or r.outcome in (Outcome.INCOMPLETE, Outcome.ABORTED) for r in allrec)
    ok = [r.outcome == Outcome.SUCCESS for r in recs]
    cells = [r.info.study_cell for r in recs]
    by_op = _rates([(f"{c['object']} · {c['policy']}", s) for c, s in zip(cells, ok)])
    by_axis = {}
    for axis in AXES:
        values = {json.dumps(c.get(axis)) for c in cells}
        if len(values) > 1:
            by_axis[axis] = _rates([(_axis_value(c.get(axis)), s) for c, s in zip(cells, ok)])
    eps = np.array([0.0 if r.grasp is None else float(r.grasp.epsilon) for r in recs])
    pol = np.array([c["policy"] for c in cells], dtype=object)
    y = np.array(ok, bool)
    split = lambda vals: {"success": [v for v, s in zip(vals, ok) if s and v is not None],  # noqa: E731
                          "failure": [v for v, s in zip(vals, ok) if not s and v is not None]}
    held = [None if r.grasp is None or r.grasp.grip_t is None else float(r.grasp.held_s) for r in recs]
    slip = [None if r.grasp is None or r.grasp.slip_m is None else 1000.0 * float(r.grasp.slip_m) for r in recs]
    modes: dict[str, Counter] = defaultdict(Counter)
    for r, s in zip(recs, ok):
        if not s:
            modes[r.info.study_cell["object"]][failure_mode(r)] += 1
    notes = []
    if interrupted:
        notes.append(f"{interrupted} episode(s) interrupted (or still running) left out")
    return StudyReport(
        study={"id": study.id, "uuid": study.uuid, "name": study.name, "created_at": study.created_at.isoformat(),
               "description": study.spec.get("description", ""), "spec_text": study.spec_text},
        episodes=len(recs), successes=int(y.sum()), by_object_policy=by_op, by_axis=by_axis,
        epsilon_auc=roc_auc(eps, y),
        epsilon_auc_by_policy={p: roc_auc(eps[pol == p], y[pol == p]) for p in dict.fromkeys(pol.tolist())},
        epsilon={"success": eps[y].tolist(), "failure": eps[~y].tolist()},
        held_s=split(held), slip_mm=split(slip), failure_modes={k: dict(v) for k, v in modes.items()},
        interrupted=interrupted, notes=notes)


# ---------------------------------------------------------------- rendering
def _rate_chart(rows: list[dict], title: str) -> str:
    return svg.bar_chart([r["key"] for r in rows], [r["rate"] or 0.0 for r in rows],
                         lo=[r["ci95"][0] for r in rows], hi=[r["ci95"][1] for r in rows],
                         notes=[f"{r['successes']}/{r['n']}" for r in rows], x_max=1.0, title=title)


def _distributions(rep: StudyReport) -> str:
    """ε, grip-to-hold time and slip, successes against failures: one figure (an inline PNG)."""
    import base64
    import io

    from matplotlib.figure import Figure      # not pyplot: the website renders in its worker threads

    fig = Figure(figsize=(12, 3.0))
    axes = fig.subplots(1, 3)
    for ax, (groups, label) in zip(axes, ((rep.epsilon, "ε at the hold (L1, 8 cone edges)"),
                                          (rep.held_s, "grip to hold (s)"), (rep.slip_mm, "slip in the hand (mm)"))):
        values = [v for vs in groups.values() for v in vs]
        if values:
            edges = np.histogram_bin_edges(values, bins=15)
            for name, colour in (("success", "#3a8a4a"), ("failure", "#c0392b")):
                ax.hist(groups[name], bins=edges, alpha=0.6, color=colour, label=f"{name} ({len(groups[name])})")
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no episode", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.set_ylabel("episodes")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return (f"<img id='distributions' alt='ε, hold time and slip, successes and failures' "
            f"src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>")


def report_body(rep: StudyReport) -> str:
    """The report's content (HTML: inline SVG charts and one inline PNG), for a page of its own or the website's."""
    s = rep.study
    auc = "—" if rep.epsilon_auc is None else f"{rep.epsilon_auc:.3f}"
    rate = f"{rep.successes}/{rep.episodes}" + (f" ({100 * rep.successes / rep.episodes:.1f} %)" if rep.episodes else "")
    parts = [f"<h1>Study {s['id']}: {html.escape(s['name'])}</h1>",
             f"<p>{html.escape(s['description'])}</p>" if s["description"] else "",
             f"<p id='headline'>{rate} grasps succeeded; ε at the hold predicts success with ROC AUC "
             f"<b id='auc'>{auc}</b> (0.5: no better than chance)"
             + ("; within each policy: " + ", ".join(f"{html.escape(p)} {'—' if a is None else f'{a:.3f}'}"
                                                     for p, a in rep.epsilon_auc_by_policy.items())
                if len(rep.epsilon_auc_by_policy) > 1 else "") + ".</p>",
             *[f"<p class='note'>{html.escape(n)}</p>" for n in rep.notes],
             "<h2>Success per object and policy</h2>",
             _rate_chart(rep.by_object_policy, "success rate (95 % Wilson interval)")]
    for axis, rows in rep.by_axis.items():
        parts += [f"<h2>Success by {axis.replace('_', ' ')}</h2>", _rate_chart(rows, f"success by {axis}")]
    parts += ["<h2>ε at the hold, hold time and slip: successes and failures</h2>", _distributions(rep),
              "<h2>Failures by first contact</h2>"]
    if rep.failure_modes:
        modes = sorted({m for v in rep.failure_modes.values() for m in v})
        head = "".join(f"<th>{html.escape(m)}</th>" for m in modes)
        body = "".join(f"<tr><td>{html.escape(o)}</td>" + "".join(f"<td>{v.get(m, 0)}</td>" for m in modes) + "</tr>"
                       for o, v in sorted(rep.failure_modes.items()))
        parts.append(f"<table id='failures'><tr><th>object</th>{head}</tr>{body}</table>")
    else:
        parts.append("<p class='empty'>no failures</p>")
    parts += ["<h2>Spec</h2>", f"<pre>{html.escape(s['spec_text'])}</pre>"]
    return "".join(parts)


def report_html(rep: StudyReport) -> str:
    """The report as one self-contained HTML page."""
    s = rep.study
    style = ("body{font-family:system-ui,sans-serif;max-width:960px;margin:1em auto;color:#222}"
             "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
             "pre{background:#f4f4f4;padding:8px}.note{color:#a50}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>Study {s['id']}: {html.escape(s['name'])}"
            f"</title><style>{style}</style></head><body>{report_body(rep)}</body></html>")


def report_png(rep: StudyReport, path: Path) -> Path:
    """The headline figures as one PNG: success per object and policy, and ε's ROC curve."""
    from matplotlib.figure import Figure

    rows = rep.by_object_policy
    fig = Figure(figsize=(12, max(3.0, 0.28 * len(rows) + 1.2)))
    a, b = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2, 1]})
    y = np.arange(len(rows))
    rates = np.array([r["rate"] or 0.0 for r in rows])
    lo = np.clip(rates - np.array([r["ci95"][0] for r in rows]), 0, None)
    hi = np.clip(np.array([r["ci95"][1] for r in rows]) - rates, 0, None)
    a.barh(y, rates, xerr=[lo, hi], color="#4a7ab5", ecolor="#333", capsize=2)
    a.set_yticks(y, [r["key"] for r in rows], fontsize=7)
    a.invert_yaxis()
    a.set_xlim(0, 1)
    a.set_xlabel("success rate (95 % Wilson interval)")
    a.set_title(f"study {rep.study['id']}: {rep.study['name']} ({rep.successes}/{rep.episodes})")
    eps = np.r_[rep.epsilon["success"], rep.epsilon["failure"]]
    ok = np.r_[np.ones(len(rep.epsilon["success"]), bool), np.zeros(len(rep.epsilon["failure"]), bool)]
    fpr, tpr = roc_curve(eps, ok)
    b.plot(fpr, tpr, drawstyle="steps-post")
    b.plot([0, 1], [0, 1], "k:", lw=0.8)
    b.set_xlabel("false positive rate")
    b.set_ylabel("true positive rate")
    b.set_title("ε at the hold predicting success: AUC " + ("—" if rep.epsilon_auc is None
                                                             else f"{rep.epsilon_auc:.3f}"))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def write_report(db: Database, study: StudyRecord, out: Path) -> dict[str, Path]:
    """``out/study-ID.html``, ``.png`` and ``.json``; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    rep = build_report(db, study)
    stem = out / f"study-{study.id}"
    paths = {"html": stem.with_suffix(".html"), "png": stem.with_suffix(".png"), "json": stem.with_suffix(".json")}
    paths["html"].write_text(report_html(rep))
    report_png(rep, paths["png"])
    paths["json"].write_text(json.dumps(rep.to_json(), indent=1))
    return paths


__all__ = ["AXES", "StudyReport", "build_report", "failure_mode", "report_body", "report_html", "report_png", "roc_auc",
           "roc_curve", "write_report"]
