"""Runs inside .venv-lerobot (the real lerobot 0.4.4): loads the datasets
given on the command line as a LeRobot user would and prints one JSON line.

    python child.py DATASET [DATASET ...]     (aggregates the first two of each level)

PyPI's torchvision 0.28 is linked against CUDA torch, so beside the CPU
torch its C++ operators cannot load and ``import torchvision`` stops at its
fake-op registration; lerobot imports torchvision's Python transforms even
for datasets without images. Declaring the two operator schemas it
registers first lets the real package import; its C++ operators (nms,
video decoding) stay unavailable, which no check here uses.
"""

from __future__ import annotations

import json
import sys
import tempfile
import traceback
from pathlib import Path

import torch

_tv = torch.library.Library("torchvision", "DEF")
_tv.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
_tv.define("qnms(Tensor qdets, Tensor scores, float iou_threshold) -> Tensor")

from lerobot.configs.types import FeatureType, NormalizationMode  # noqa: E402
from lerobot.datasets.aggregate import aggregate_datasets  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.datasets.utils import dataset_to_policy_features  # noqa: E402
from lerobot.processor import NormalizerProcessorStep  # noqa: E402
from lerobot.processor.converters import batch_to_transition, transition_to_batch  # noqa: E402

QUANTILES = ("q01", "q10", "q50", "q90", "q99")


def check_one(root: Path) -> dict:
    ds = LeRobotDataset(repo_id=f"local/{root.name}", root=root)
    out = {"frames": len(ds), "episodes": ds.num_episodes, "fps": ds.fps}
    n = 0
    for batch in torch.utils.data.DataLoader(ds, batch_size=256, shuffle=True, num_workers=0):
        n += len(batch["index"])
        bad = [k for k, v in batch.items() if torch.is_tensor(v) and v.is_floating_point() and not torch.isfinite(v).all()]
        assert not bad, f"non-finite values in {bad}"
    out["loaded"] = n == len(ds)
    # delta_timestamps at the dataset's fps: the last frame and ten ahead
    fps = ds.fps
    d = LeRobotDataset(repo_id=f"local/{root.name}", root=root,
                       delta_timestamps={"observation.state": [-1 / fps, 0.0], "action": [k / fps for k in range(10)]})
    first = d[0]
    out["fps_ok"] = (tuple(first["action"].shape)[0] == 10 and first["observation.state_is_pad"].tolist() == [True, False]
                     and bool(torch.allclose(first["action"][3], ds[3]["action"])))
    stats = ds.meta.stats
    out["quantiles_ok"] = all(all(q in s for q in QUANTILES) for k, s in stats.items())
    ok = True
    for mode in (NormalizationMode.MEAN_STD, NormalizationMode.QUANTILES):
        feats = dataset_to_policy_features(ds.meta.features)
        norm = NormalizerProcessorStep.from_lerobot_dataset(ds, feats, {FeatureType.STATE: mode, FeatureType.ACTION: mode})
        b = next(iter(torch.utils.data.DataLoader(ds, batch_size=512, shuffle=True)))
        nb = transition_to_batch(norm(batch_to_transition(b)))
        ok &= all(bool(torch.isfinite(nb[k]).all()) for k in ("observation.state", "action"))
    out["normalizer_ok"] = bool(ok)
    keys = ds.meta.video_keys
    if keys:
        # decoded at the frame's timestamp (torchcodec), channels first in [0, 1]
        item, last = ds[0], ds[len(ds) - 1]
        h, w = ds.meta.features[keys[0]]["shape"][:2]
        out["images_ok"] = all(tuple(x[k].shape) == (3, h, w) and float(x[k].min()) >= 0.0 and float(x[k].max()) <= 1.0
                               and float(x[k].std()) > 0.01 for k in keys for x in (item, last))
    else:
        out["images_ok"] = None      # no cameras at this level
    return out


def main() -> int:
    roots = [Path(p).resolve() for p in sys.argv[1:]]
    result: dict = {}
    for root in roots:
        try:
            result[root.name] = check_one(root)
        except Exception as e:  # noqa: BLE001 - a check's failure is its result
            tb = traceback.extract_tb(e.__traceback__)[-1]
            result[root.name] = {"loaded": False, "error": f"{type(e).__name__}: {e} ({Path(tb.filename).name}:{tb.lineno})"}
    # two datasets of one level aggregate into one (lerobot's aggregate_datasets), and it loads
    by_level: dict[str, list[Path]] = {}
    for r in roots:
        by_level.setdefault(json.loads((r / "meta/wam_gad.json").read_text())["level"], []).append(r)
    for level, rs in by_level.items():
        try:
            with tempfile.TemporaryDirectory() as tmp:
                aggregate_datasets(repo_ids=[f"local/{r.name}" for r in rs[:2]], roots=rs[:2],
                                   aggr_repo_id="local/aggregated", aggr_root=Path(tmp) / "agg")
                agg = LeRobotDataset(repo_id="local/aggregated", root=Path(tmp) / "agg")
                result[f"aggregate_{level}"] = {"aggregate_ok": len(agg) == sum(result[r.name]["frames"] for r in rs[:2])}
        except Exception as e:  # noqa: BLE001
            result[f"aggregate_{level}"] = {"aggregate_ok": False, "error": f"{type(e).__name__}: {e}"}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
