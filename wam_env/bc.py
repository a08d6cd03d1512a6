"""A behaviour-cloning policy for the WAM environments, trained from a
policy-level LeRobot export of the grasp database (issue 14, item 5).

The policy sees what the export's frames hold: ``observation.state`` (the
robot part of the observation: q, the velocity estimate, the tool pose, the
hand joints), ``observation.environment_state`` (the object's tracked pose,
held where a camera frame lost it) and ``observation.goal``; each normalised
by the dataset's own mean and std (``meta/stats.json``), as LeRobot's
normaliser does. A small MLP maps them to the env's action, in [-1, 1].
Training is :func:`train` (``scripts/train_bc.py``); a saved policy is a
``.pt`` file :class:`BCPolicy` loads (``scripts/evaluate.py --model X.pt``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from torch import nn

FEATURES = ("observation.state", "observation.environment_state", "observation.goal")


@dataclass
class BCConfig:
    hidden: int = 256
    layers: int = 3
    epochs: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0


def _mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = n_in
    for _ in range(layers - 1):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods += [nn.Linear(d, n_out), nn.Tanh()]          # the env's actions are in [-1, 1]
    return nn.Sequential(*mods)


def load_frames(root: Path) -> tuple[dict[str, np.ndarray], dict, dict]:
    """A policy-level export's frames (its data files), its info and stats."""
    info = json.loads((root / "meta/info.json").read_text())
    stats = json.loads((root / "meta/stats.json").read_text())
    tables = [pq.read_table(p) for p in sorted((root / "data").glob("*/*.parquet"))]
    cols = {}
    for key in (*FEATURES, "action", "episode_index"):
        if key in info["features"]:
            cols[key] = np.concatenate([np.asarray(t.column(key).to_pylist(), np.float64) for t in tables])
    return cols, info, stats


def train(root: Path, out: Path, cfg: BCConfig = BCConfig(), log=print) -> dict:
    """Fit the MLP to a policy-level export at ``root``; saves ``out``
    (``.pt``) and returns the training summary."""
    cols, info, stats = load_frames(root)
    keys = [k for k in FEATURES if k in cols]
    mean = np.concatenate([np.asarray(stats[k]["mean"]) for k in keys])
    std = np.maximum(np.concatenate([np.asarray(stats[k]["std"]) for k in keys]), 1e-6)
    x = (np.concatenate([cols[k].reshape(len(cols[k]), -1) for k in keys], axis=1) - mean) / std
    y = cols["action"]
    torch.manual_seed(cfg.seed)
    net = _mlp(x.shape[1], y.shape[1], cfg.hidden, cfg.layers)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.epochs)
    X, Y = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    g = torch.Generator().manual_seed(cfg.seed)
    for epoch in range(cfg.epochs):
        perm = torch.randperm(len(X), generator=g)
        total = 0.0
        for i in range(0, len(X), cfg.batch_size):
            b = perm[i:i + cfg.batch_size]
            loss = nn.functional.mse_loss(net(X[b]), Y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        sched.step()
        if epoch % max(1, cfg.epochs // 10) == 0 or epoch == cfg.epochs - 1:
            log(f"epoch {epoch + 1:4d}/{cfg.epochs}  mse {total / len(X):.5f}")
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"features": keys, "widths": [int(cols[k].reshape(len(cols[k]), -1).shape[1]) for k in keys],
            "mean": mean.tolist(), "std": std.tolist(), "n_action": int(y.shape[1]), "config": asdict(cfg),
            "dataset": str(root), "frames": int(len(X)), "episodes": int(info["total_episodes"]),
            "final_mse": total / len(X)}
    torch.save({"state_dict": net.state_dict(), "meta": meta}, out)
    return meta


class BCPolicy:
    """``policy(obs, info) -> action`` from a saved ``.pt``; call
    ``policy.reset(info)`` at each episode's start (it holds the object's
    last tracked pose, as the export does)."""

    def __init__(self, path: str | Path, env=None):
        saved = torch.load(path, map_location="cpu", weights_only=False)
        self.meta = m = saved["meta"]
        cfg = m["config"]
        self.net = _mlp(sum(m["widths"]), m["n_action"], cfg["hidden"], cfg["layers"])
        self.net.load_state_dict(saved["state_dict"])
        self.net.eval()
        self.mean, self.std = np.asarray(m["mean"]), np.asarray(m["std"])
        self.d_state = m["widths"][m["features"].index("observation.state")]
        self._object: str | None = None
        self._pose: np.ndarray | None = None
        if env is not None:
            env.set_wrapper_attr("policy_name", f"bc:{Path(path).name}")

    def reset(self, info: dict) -> None:
        self._object, self._pose = info.get("object"), None
        self._track(info)

    def _track(self, info: dict) -> None:
        if self._object is None or "tracking" not in info:
            return
        tr = info["tracking"].track(self._object)
        ok = np.flatnonzero(tr.tracked)
        if len(ok):
            j = ok[-1]
            self._pose = np.r_[tr.position[j], tr.quaternion[j]]

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        self._track(info)
        parts = {"observation.state": np.asarray(obs["observation"])[:self.d_state],
                 "observation.environment_state": self._pose if self._pose is not None else np.zeros(7),
                 "observation.goal": np.asarray(obs["desired_goal"])}
        x = (np.concatenate([parts[k] for k in self.meta["features"]]) - self.mean) / self.std
        with torch.no_grad():
            return self.net(torch.as_tensor(x, dtype=torch.float32)[None])[0].numpy()
