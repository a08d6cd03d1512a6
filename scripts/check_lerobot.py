#!/usr/bin/env python
"""Our LeRobot exports, checked against the real ``lerobot`` package (issue 14, item 4).

1. Makes its own virtual environment, ``.venv-lerobot`` (once, about a
   minute): the CPU ``torch==2.13.0`` this machine's pip finds, then
   ``lerobot==0.4.4`` and ``torchvision==0.28.0`` with ``--no-deps`` and the
   pinned dataset stack in ``scripts/lerobot_check/requirements.txt``, also
   ``--no-deps``. lerobot 0.4.4 is the release that installs on Python 3.11;
   its metadata pins ``torch<2.11``, so resolving its dependencies would
   download a CUDA torch of several GB.
2. Records scripted grasps on the simulated path (``WAMGrasp-v0``) and on
   the real path (``WAMGraspReal-v0`` driving ``wamd`` and the emulated lab
   over CAN, serial and NatNet), and exports each at both levels.
3. In ``.venv-lerobot`` (``scripts/lerobot_check/child.py``): loads every
   dataset with ``LeRobotDataset``, iterates a ``DataLoader``, applies
   ``delta_timestamps`` at its fps, builds the normaliser from its stats
   (mean/std and quantiles), decodes the policy level's camera videos
   (torchcodec, on PyAV's FFmpeg), and aggregates the sim and real datasets of
   each level with ``aggregate_datasets``. Here: Rerun's
   ``rr.experimental.LeRobotReader`` opens each.

Run: .venv/bin/python scripts/check_lerobot.py [--no-real]   (last line: one JSON object)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import rerun as rr

import wam_env  # noqa: F401  (registers the environments)
import wam_gad
from wam_env.cli_args import quick
from wam_env.scripted import ScriptedGrasp, run_episode
from wam_env.episode_video import EpisodeImages
from wam_gad.lerobot import export_lerobot
from wam_env.cli import OneLineParser

ROOT = Path(__file__).resolve().parent.parent
HERE = ROOT / "scripts" / "lerobot_check"


def ffmpeg_links(venv: Path) -> Path:
    """lerobot decodes video with torchcodec, which loads FFmpeg's shared
    libraries by their sonames; there is no system FFmpeg here, so link the
    ones PyAV's wheel carries (libavcodec-<hash>.so.61 -> libavcodec.so.61)."""
    libs = next((venv / "lib").glob("python3*/site-packages/av.libs"))
    links = venv.resolve() / "ffmpeg"
    links.mkdir(exist_ok=True)
    for f in libs.glob("lib*.so*"):
        m = re.match(r"(lib[a-z0-9_]+)-[0-9a-f]{8}(\.so\.\d+)", f.name)
        if m:
            target = links / (m.group(1) + m.group(2))
            target.unlink(missing_ok=True)
            target.symlink_to(f.resolve())
    return links


def child_env(venv: Path) -> dict[str, str]:
    libs = next((venv / "lib").glob("python3*/site-packages/av.libs"))
    return {**os.environ, "LD_LIBRARY_PATH": f"{venv / 'ffmpeg'}:{libs}"}


def make_venv(venv: Path) -> Path:
    py = venv / "bin" / "python"
    if (venv / ".ready").exists():
        return py
    t0 = time.monotonic()
    print(f"making {venv} (torch 2.13.0 CPU, lerobot 0.4.4, its pinned dataset stack) ...", flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(py), "-m", "pip", "install", "--disable-pip-version-check"]
    subprocess.run(pip + ["torch==2.13.0"], check=True)
    subprocess.run(pip + ["--no-deps", "lerobot==0.4.4", "torchvision==0.28.0", "torchcodec==0.13.0"], check=True)
    subprocess.run(pip + ["--no-deps", "-r", str(HERE / "requirements.txt")], check=True)
    ffmpeg_links(venv)
    version = subprocess.run([str(py), "-c", "import torch; print(torch.__version__)"], capture_output=True,
                             text=True, check=True).stdout.strip()
    if "+cpu" not in version:
        raise SystemExit(f"check_lerobot: {venv} got torch {version}, not the CPU build; remove it and retry")
    (venv / ".ready").write_text(version)
    print(f"made {venv} in {time.monotonic() - t0:.0f} s", flush=True)
    return py


def record(env: gym.Env, db, seeds: range) -> list[int]:
    rec = wam_gad.RecordEpisodes(env, db=db, experiment_type="scripted-grasp")
    policy = ScriptedGrasp(rec)
    ids = []
    for seed in seeds:
        run_episode(rec, policy, seed)
        ids.append(rec.experiment_id)
    rec.close()
    return ids


def record_real(db, episodes: int) -> list[int]:
    from wam_lab.lab import LabConfig
    from wam_lab.process import EmulatedLabProcess
    with EmulatedLabProcess(LabConfig(objects=("box",), with_wamd=True, seed=0)) as lab, \
            tempfile.TemporaryDirectory() as tmp:
        a = lab.addresses()
        # the camera-to-base calibration the real environment needs (§3.2.3), through wamd and NatNet
        cal = Path(tmp) / "calibration.json"
        subprocess.run([sys.executable, "-m", "wam_env.cli", "calibrate", "--wamd", a["wamd"], "--natnet", a["natnet"],
                        "--unicast", "--frames", "5", "--settle", "0.2", "--out", str(cal), "--quiet"], check=True,
                       timeout=300)
        env = gym.make("WAMGraspReal-v0", objects="box", operator=lab.operator, calibration=str(cal),
                       backend=dict(wamd=a["wamd"], hand_port=a["hand_port"], natnet=a["natnet"],
                                    natnet_multicast=False))
        return record(env, db, range(episodes))


def main() -> int:
    ap = OneLineParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--venv", type=Path, default=ROOT / ".venv-lerobot", help="lerobot's venv (default: .venv-lerobot)")
    ap.add_argument("--episodes", type=int, default=2, help="scripted grasps per path (default: 2)")
    ap.add_argument("--no-real", action="store_true", help="skip the real path (wamd and the emulated lab)")
    ap.add_argument("--out", type=Path, default=None, help="keep the datasets here (default: a temporary directory)")
    args = quick(ap.parse_args(), episodes=1)
    py = make_venv(args.venv)
    out = args.out or Path(tempfile.mkdtemp(prefix="check_lerobot."))
    out.mkdir(parents=True, exist_ok=True)
    roots: list[Path] = []
    images = EpisodeImages()           # the overview and close-up cameras, 320x240, rendered from each record
    with wam_gad.Database(out / "gad.sqlite") as db:
        paths = {"sim": record(gym.make("WAMGrasp-v0", objects=("box", "cylinder")), db,
                               range(args.episodes))}
        if not args.no_real:
            paths["real"] = record_real(db, args.episodes)
        for path, ids in paths.items():
            for level in ("controller", "policy"):
                root = out / f"{path}_{level}"
                rep = export_lerobot(db, ids, root, level=level, overwrite=True, progress=False,
                                     images=images if level == "policy" else None)
                print(f"{path:>4} path, {level:>10} level: {rep.episodes} episodes, {rep.frames} frames at {rep.fps} Hz",
                      flush=True)
                roots.append(root)
    run = subprocess.run([str(py), str(HERE / "child.py"), *map(str, roots)], capture_output=True, text=True,
                         timeout=900, env=child_env(args.venv))
    if run.returncode != 0:
        print(run.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"check_lerobot: the lerobot check failed (exit {run.returncode})")
    res = json.loads(run.stdout.strip().splitlines()[-1])
    rerun_ok = True
    for root in roots:
        try:
            rr.experimental.LeRobotReader(root).episodes
        except Exception as e:  # noqa: BLE001 - the reader's failure is the result
            rerun_ok = False
            res.setdefault(root.name, {})["rerun_error"] = f"{type(e).__name__}: {e}"
    print(f"\n{'dataset':<18} {'frames':>7} {'fps':>5} {'loaded':>7} {'fps_ok':>7} {'normalizer':>11} {'quantiles':>10}")
    for root in roots:
        r = res[root.name]
        print(f"{root.name:<18} {r.get('frames', 0):>7} {r.get('fps', 0):>5} {str(r.get('loaded')):>7} "
              f"{str(r.get('fps_ok')):>7} {str(r.get('normalizer_ok')):>11} {str(r.get('quantiles_ok')):>10}"
              + (f"  {r['error']}" if "error" in r else ""))
    for k, v in res.items():
        if k.startswith("aggregate_"):
            print(f"{k}: {v}")
    per = [res[r.name] for r in roots]
    summary = {
        "loaded": all(r.get("loaded") is True for r in per),
        "frames": sum(r.get("frames", 0) for r in per),
        "fps_ok": all(r.get("fps_ok") is True for r in per),
        "normalizer_ok": all(r.get("normalizer_ok") is True for r in per),
        "aggregate_ok": all(v.get("aggregate_ok") is True for k, v in res.items() if k.startswith("aggregate_")),
        "quantiles_ok": all(r.get("quantiles_ok") is True for r in per),
        "images_ok": all(res[r.name].get("images_ok") is True for r in roots if r.name.endswith("_policy")),
        "rerun_reader_ok": rerun_ok,
        "datasets": [r.name for r in roots],
    }
    print(json.dumps(summary))
    return 0 if all(v is not False for v in summary.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
