"""Success rates and distributions over many experiments (the website's
statistics page, ``GET /api/stats``).

A success rate counts the finished episodes (success, failure or aborted;
an incomplete one has no outcome yet) and leaves out those marked excluded
(:meth:`Database.set_excluded`) and those in the trash. Its 95 % interval
is Wilson's score interval, which stays inside [0, 1] and is sound for the
small counts of a day's experiments, where the normal approximation is not
(Brown, Cai & DasGupta 2001, "Interval Estimation for a Binomial
Proportion").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from datetime import date
from typing import Any

import numpy as np
import sqlalchemy as sa

from . import schema as S
from .db import Database, ExperimentFilter
from .records import Outcome

GROUPS = ("object", "policy", "env_id")
FINISHED = (Outcome.SUCCESS.value, Outcome.FAILURE.value, Outcome.ABORTED.value)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson's score interval for ``successes`` of ``n`` (95 % by default);
    (0, 1) when ``n`` is 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Rate:
    """Successes of finished episodes in one group, with the 95 % interval."""

    key: str
    n: int
    successes: int

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    def to_json(self) -> dict[str, Any]:
        lo, hi = self.interval
        return {"key": self.key, "n": self.n, "successes": self.successes,
                "rate": None if not self.n else self.rate, "ci95": [lo, hi]}


@dataclass(frozen=True)
class Statistics:
    """What the statistics page shows, for one filter."""

    experiments: int                              #: matching (trash left out)
    outcomes: dict[str, int]                      #: every outcome's count, excluded ones included
    excluded: int
    by: dict[str, list[Rate]]                     #: per group of :data:`GROUPS`
    by_day: list[Rate]                            #: key: the UTC date
    steps_histogram: tuple[list[float], list[int]] = field(default=([], []))   #: whole-step bin edges, counts
    steps_mean: float | None = None

    def to_json(self) -> dict[str, Any]:
        edges, counts = self.steps_histogram
        return {"experiments": self.experiments, "outcomes": self.outcomes, "excluded": self.excluded,
                "success_rate": {g: [r.to_json() for r in rates] for g, rates in self.by.items()},
                "success_rate_by_day": [r.to_json() for r in self.by_day],
                "episode_length": {"unit": "environment steps", "bin_edges": edges, "counts": counts,
                                   "mean": self.steps_mean}}


def _day(conn: sa.Connection) -> sa.ColumnElement:
    c = S.experiment.c.created_at
    return sa.func.date(c) if conn.dialect.name == "sqlite" else sa.cast(sa.func.timezone("UTC", c), sa.Date)


def statistics(db: Database, flt: ExperimentFilter | None = None, *, bins: int = 20) -> Statistics:
    """The statistics of the experiments ``flt`` selects (its order, limit
    and offset aside), from one scan of their rows in one snapshot."""
    flt = replace(flt or ExperimentFilter(), limit=None, offset=0)
    c = S.experiment.c
    with db.reading() as conn:
        day = _day(conn)
        stmt = sa.select(c.object, c.policy, c.env_id, c.outcome, c.excluded, day, c.n_steps).where(*flt.where())
        # SQLAlchemy binds the filter (its dates as stored); the rows come as the DB-API's tuples, not Row
        # objects (10^4 of them)
        result = conn.execute(stmt)
        rows = result.cursor.fetchall()
        result.close()
    outcomes = {o.value: 0 for o in Outcome}
    excluded = 0
    counts: dict[str, dict[str, list[int]]] = {g: {} for g in (*GROUPS, "day")}
    steps: list[int] = []
    for obj, policy, env, outcome, excl, d, n_steps in rows:
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if excl:
            excluded += 1
            continue
        if outcome not in FINISHED:
            continue
        ok = outcome == Outcome.SUCCESS.value
        for g, key in zip((*GROUPS, "day"), (obj, policy, env, d)):
            k = "(none)" if key is None else (key.isoformat() if isinstance(key, date) else str(key))
            cell = counts[g].setdefault(k, [0, 0])
            cell[0] += 1
            cell[1] += ok
        steps.append(int(n_steps or 0))

    def rates(g: str) -> list[Rate]:
        return [Rate(k, n, ok) for k, (n, ok) in sorted(counts[g].items(), key=lambda kv: (kv[0] == "(none)", kv[0]))]

    a = np.array(steps, dtype=float)
    hist: tuple[list[float], list[int]] = ([], [])
    if len(a):
        lo, hi = int(a.min()), int(a.max())
        width = -(-(hi - lo + 1) // bins)                  # whole steps per bin: bin k is [lo + k w, lo + (k+1) w)
        edges = np.arange(lo, hi + width + 1, width)
        k, _ = np.histogram(a, bins=edges)
        hist = ([float(e) for e in edges], [int(x) for x in k])
    return Statistics(experiments=len(rows), outcomes=outcomes, excluded=excluded, by={g: rates(g) for g in GROUPS},
                      by_day=rates("day"), steps_histogram=hist, steps_mean=float(a.mean()) if len(a) else None)
