"""LeRobot's feature statistics: per episode, and aggregated over a dataset.

What ``lerobot`` 0.4 computes and reads (``lerobot.datasets.compute_stats``):
for every feature that is not a string, ``min``, ``max``, ``mean``, ``std``,
``count`` and the quantiles ``q01``, ``q10``, ``q50``, ``q90``, ``q99`` per
dimension, per episode (``meta/episodes``' ``stats/<feature>/<stat>``
columns) and for the dataset (``meta/stats.json``). The dataset's are
aggregated from the episodes' as LeRobot's ``aggregate_stats`` does: the
count-weighted mean, the pooled variance (within plus between episodes),
and the count-weighted mean of the episodes' quantiles. The episodes'
quantiles here are exact (``numpy.quantile``); LeRobot's own writer
approximates them with running histograms.

Every value is finite: a NaN in a feature is an export bug (the controller
level masks its Cartesian set point instead), refused here by name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ExportError

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STATS = ("min", "max", "mean", "std", "count", *QUANTILES)

Stats = dict[str, np.ndarray]


def episode_stats(feature: str, values: np.ndarray) -> Stats:
    """The statistics of one episode's ``values`` (frames, ...) per dimension."""
    a = np.asarray(values, np.float64).reshape(len(values), -1)
    if not len(a):
        raise ExportError(f"{feature}: no frames to compute statistics of")
    if not np.isfinite(a).all():
        raise ExportError(f"{feature}: {int((~np.isfinite(a)).sum())} non-finite values; a LeRobot feature "
                          "must be finite (mask it)")
    q = np.quantile(a, list(QUANTILES.values()), axis=0)
    out = {"min": a.min(axis=0), "max": a.max(axis=0), "mean": a.mean(axis=0), "std": a.std(axis=0),
           "count": np.array([len(a)], np.int64)}
    out.update({k: q[i] for i, k in enumerate(QUANTILES)})
    return out


def image_stats(feature: str, frames: np.ndarray) -> Stats:
    """LeRobot's image statistics: per channel of frames (k, H, W, 3) uint8,
    in [0, 1], shaped (3, 1, 1); ``count`` the frames."""
    out = {k: v.reshape(3, 1, 1) for k, v in episode_stats(feature, frames.reshape(-1, 3) / 255.0).items()
           if k != "count"}
    out["count"] = np.array([len(frames)], np.int64)
    return out


def aggregate(per_episode: Sequence[Stats]) -> Stats:
    """One feature's dataset statistics from its episodes' (LeRobot's
    ``aggregate_feature_stats``)."""
    if not per_episode:
        raise ExportError("no episodes to aggregate statistics over")
    counts = np.array([int(s["count"][0]) for s in per_episode], np.float64)
    w = (counts / counts.sum()).reshape((-1,) + (1,) * np.ndim(per_episode[0]["mean"]))
    means = np.stack([s["mean"] for s in per_episode])
    mean = (w * means).sum(axis=0)
    var = (w * (np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2)).sum(axis=0)
    out = {"min": np.min([s["min"] for s in per_episode], axis=0), "max": np.max([s["max"] for s in per_episode], axis=0),
           "mean": mean, "std": np.sqrt(var), "count": np.array([int(counts.sum())], np.int64)}
    for k in QUANTILES:
        out[k] = (w * np.stack([s[k] for s in per_episode])).sum(axis=0)
    return out


def to_json(stats: Mapping[str, Stats]) -> dict[str, dict[str, list]]:
    """``meta/stats.json``'s content: lists of numbers, nothing null."""
    return {f: {k: v.tolist() for k, v in s.items()} for f, s in stats.items()}


def episode_columns(stats: Mapping[str, Stats]) -> dict[str, list]:
    """One episode's ``stats/<feature>/<stat>`` values for ``meta/episodes``."""
    return {f"stats/{f}/{k}": v.tolist() for f, s in stats.items() for k, v in s.items()}
