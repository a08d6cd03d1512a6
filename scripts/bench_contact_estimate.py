#!/usr/bin/env python
"""The real path's contact estimate against the truth (issue 18, item 1).

Nothing measures the hand's contacts on the real test bed; they are estimated
(`wam_gad.analysis.contact_estimate`) from the arm's joints, the hand's joints
and strain, the tracked pose and the object's geometry. Here the estimate is
compared at the hold (the episode's last step with the hand on the object) of
scripted grasps with the contacts MuJoCo computes from the true state:

* **sim**: `WAMGrasp-v0` over the library, the estimate from what the
  simulated test bed measures (the encoders' joints, the hand's joints, the
  tracker's pose: 0.3 mm marker noise, a 1 mm / 1 mrad calibration error),
  against MuJoCo's contacts of that step;
* **real**: `WAMGraspReal-v0` through the emulated lab (wamd over CAN, the
  BH8-262 on its pty reporting motor positions and strain, NatNet, a
  calibration from `wam calibrate`), against the lab's true scene; beside it
  the **naive** estimate (the motors' angles taken for the fingers', no
  strain), the peer that shows what the strain model and the closing buy.

Per case: link recall and precision (against MuJoCo's set of touching links),
the contact's position error on the object (per link: the estimate against
the mean of MuJoCo's points on that link, both in the object's frame), the
fraction of errors within two stated standard deviations, the normal's error,
and the quality (ε, L1, 8 edges) of both. Then one JSON line.

Run: .venv/bin/python scripts/bench_contact_estimate.py [--seeds 3] [--objects a,b]
     [--real-seeds 4] [--real-objects box,cylinder]   (last line: one JSON object)
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import gymnasium as gym
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

import wam_env  # noqa: F401  (registers the environments)
from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.scene import SceneConfig, build_mjcf
from wam_env.cli import OneLineParser
from wam_env.cli_args import object_list
from wam_env.contacts import hand_object_contacts, subtree
from wam_env.scripted import ScriptedGrasp
from wam_gad.analysis import ContactEstimator, EstimateConfig, TrackedPose, contact_quality, tracked_pose
from wam_gad.records import GraspContacts


@dataclass
class Tally:
    true_links: int = 0
    found_links: int = 0
    agreed_links: int = 0
    errors_mm: list = field(default_factory=list)
    z: list = field(default_factory=list)             # error / stated sd
    normal_deg: list = field(default_factory=list)
    epsilon_err: list = field(default_factory=list)
    closure_agree: list = field(default_factory=list)
    ms: list = field(default_factory=list)
    cases: int = 0

    def add(self, est: GraspContacts, pose: TrackedPose, truth: GraspContacts, true_pose: TrackedPose) -> None:
        self.cases += 1
        t_links, e_links = set(truth.link), set(est.link)
        self.true_links += len(t_links)
        self.found_links += len(e_links)
        self.agreed_links += len(t_links & e_links)
        links = np.array(truth.link)
        for i, link in enumerate(est.link):
            if link not in t_links:
                continue
            p_true = (truth.position[links == link].mean(axis=0) - true_pose.p) @ true_pose.R
            p_est = (est.position[i] - pose.p) @ pose.R
            err = float(np.linalg.norm(p_true - p_est))
            self.errors_mm.append(1e3 * err)
            if est.position_sd[i] > 0:
                self.z.append(err / float(est.position_sd[i]))
            n_true = true_pose.R.T @ truth.normal[links == link].mean(axis=0)
            n_est = pose.R.T @ est.normal[i]
            cos = n_true @ n_est / max(np.linalg.norm(n_true), 1e-12)
            self.normal_deg.append(float(np.degrees(np.arccos(np.clip(cos, -1, 1)))))
        qe, qt = contact_quality(est.at(est.t[0]) if len(est) else est), contact_quality(truth.at(truth.t[0]))
        self.epsilon_err.append(abs(qe.epsilon - qt.epsilon))
        self.closure_agree.append(qe.force_closure == qt.force_closure)

    def figures(self) -> dict:
        def p(xs, q):
            return float(np.percentile(xs, q)) if xs else float("nan")
        return {"cases": self.cases,
                "link_recall": self.agreed_links / max(self.true_links, 1),
                "link_precision": self.agreed_links / max(self.found_links, 1),
                "position_err_mm_p50": p(self.errors_mm, 50), "position_err_mm_p90": p(self.errors_mm, 90),
                "within_2sd": float(np.mean(np.array(self.z) <= 2.0)) if self.z else float("nan"),
                "normal_err_deg_p50": p(self.normal_deg, 50),
                "epsilon_abs_err_p50": p(self.epsilon_err, 50),
                "force_closure_agreement": float(np.mean(self.closure_agree)) if self.closure_agree else float("nan"),
                "estimate_ms_p50": p(self.ms, 50)}


def timed(tally: Tally, est: ContactEstimator, *args) -> GraspContacts:
    t0 = time.perf_counter()
    out = est.estimate(*args)
    tally.ms.append(1e3 * (time.perf_counter() - t0))
    return out


def pose_of(quat_xyzw, position) -> TrackedPose:
    return TrackedPose(Rotation.from_quat(quat_xyzw).as_matrix(), np.asarray(position, float))


def sim_run(objects: tuple[str, ...], seeds: int) -> Tally:
    tally = Tally()
    nan = np.full(3, np.nan)
    for name in objects:
        env = gym.make("WAMGrasp-v0", objects=(name,))
        policy, est = ScriptedGrasp(env), ContactEstimator(name)
        for seed in range(seeds):
            obs, info = env.reset(seed=seed)
            policy.reset(info)
            hold = None
            while True:
                obs, _, term, trunc, info = env.step(policy(obs, info))
                if len(info["contacts"]):
                    hold = info
                if term or trunc:
                    break
            if hold is None:
                continue
            track = hold["tracking"].track(name)
            seen = np.flatnonzero(track.tracked)
            if not len(seen):
                continue
            pose = tracked_pose(track, int(seen[-1]))
            gt = hold["ground_truth"]
            e = timed(tally, est, float(hold["contacts"].t[0]), hold["controller_ticks"]["q"][-1],
                      hold["hand"].position[-1], nan, pose)
            tally.add(e, pose, hold["contacts"], pose_of(gt["object_quaternion"], gt["object_position"]))
        env.close()
        print(f"  sim {name:12s} {tally.cases:4d} cases so far", file=sys.stderr, flush=True)
    return tally


def real_run(objects: tuple[str, ...], seeds: int) -> tuple[Tally, Tally]:
    from wam_lab import EmulatedLabProcess, LabConfig
    ours, naive = Tally(), Tally()
    robot = load()
    m = mujoco.MjModel.from_xml_string(build_mjcf(robot, SceneConfig(objects=objects, sleep=False), timestep=0.001))
    d = mujoco.MjData(m)
    hand = subtree(m, m.body("palm").id)
    exact = EstimateConfig(samples=1, object_position_sd=0.0, object_rotation_sd=0.0, arm_joint_sd=0.0,
                           hand_joint_sd=0.0, spread_sd=0.0, strain_error=0.0)
    with EmulatedLabProcess(LabConfig(objects=objects, with_wamd=True, seed=0)) as lab:
        a = lab.addresses()
        cal = tempfile.mkdtemp() + "/calibration.json"
        run = subprocess.run([sys.executable, "-m", "wam_env.cli", "calibrate", "--wamd", a["wamd"], "--natnet",
                              a["natnet"], "--unicast", "--frames", "5", "--settle", "0.2", "--out", cal, "--quiet"],
                             capture_output=True, text=True, timeout=300)
        if run.returncode != 0:
            raise SystemExit(f"wam calibrate against the lab failed: {run.stderr[-500:]}")
        for name in objects:
            env = gym.make("WAMGraspReal-v0", objects=name, calibration=cal, operator=lab.operator,
                           backend=dict(wamd=a["wamd"], hand_port=a["hand_port"], natnet=a["natnet"],
                                        natnet_multicast=False))
            u = env.unwrapped
            policy, flat = ScriptedGrasp(u), ContactEstimator(name, config=exact)
            body = m.body(name).id
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
            for seed in range(seeds):
                obs, info = env.reset(seed=seed)
                policy.reset(info)
                for _ in range(200):
                    obs, _, term, trunc, info = env.step(policy(obs, info))
                    if info["is_success"] or term or trunc:
                        break
                # the estimate from the last readings, beside the lab's scene now: the object held still
                d.qpos[:] = lab.scene_qpos()
                mujoco.mj_forward(m, d)
                truth = hand_object_contacts(m, d, hand, geoms, body, OBJECTS[name].max_radius, 0.0)
                if not len(truth):
                    print(f"  real {name:12s} seed {seed}: {'held' if info['is_success'] else 'not held'}, "
                          "the hand off the object at the end: no case", file=sys.stderr, flush=True)
                    continue
                track = info["tracking"].track(name)
                seen = np.flatnonzero(track.tracked)
                pose = tracked_pose(track, int(seen[-1]))
                true_pose = TrackedPose(d.xmat[body].reshape(3, 3).copy(), d.xpos[body].copy())
                positions, strain = u._hand_worker.reading()
                t = time.perf_counter()
                e = u._estimator.estimate(0.0, u._q_meas, positions, strain, pose)
                ours.ms.append(1e3 * (time.perf_counter() - t))
                ours.add(e, pose, truth, true_pose)
                naive.add(flat.estimate(0.0, u._q_meas, positions, np.full(3, np.nan), pose), pose, truth, true_pose)
                print(f"  real {name:12s} seed {seed}: {'held' if info['is_success'] else 'not held'}, "
                      f"true {sorted(set(truth.link))}, estimated {list(e.link)}", file=sys.stderr, flush=True)
            env.close()
    return ours, naive


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="simulated episodes per object")
    ap.add_argument("--objects", type=object_list, default=tuple(OBJECTS),
                    help="objects of the simulated part (default: the whole library)")
    ap.add_argument("--real-seeds", type=int, default=4, help="episodes per object through the emulated lab")
    ap.add_argument("--real-objects", type=object_list, default=("box", "cylinder"),
                    help="objects of the real path's part")
    args = ap.parse_args()
    sim = sim_run(args.objects, args.seeds).figures()
    ours, naive = real_run(args.real_objects, args.real_seeds)
    real, peer = ours.figures(), naive.figures()
    cols = ("cases", "link_recall", "link_precision", "position_err_mm_p50", "position_err_mm_p90", "within_2sd",
            "normal_err_deg_p50", "epsilon_abs_err_p50", "force_closure_agreement", "estimate_ms_p50")
    print(f"{'':28s}" + "".join(f"{c:>14s}" for c in ("sim", "real (ours)", "real (naive)")))
    for c in cols:
        print(f"{c:28s}" + "".join(f"{x[c]:14.3f}" if isinstance(x[c], float) else f"{x[c]:14d}"
                                   for x in (sim, real, peer)))
    print(json.dumps({
        "sim_link_recall": round(sim["link_recall"], 3), "sim_link_precision": round(sim["link_precision"], 3),
        "sim_position_err_mm_p50": round(sim["position_err_mm_p50"], 2),
        "sim_within_2sd": round(sim["within_2sd"], 3),
        "real_link_recall": {"ours": round(real["link_recall"], 3), "peer": round(peer["link_recall"], 3)},
        "real_link_precision": {"ours": round(real["link_precision"], 3), "peer": round(peer["link_precision"], 3)},
        "real_position_err_mm_p50": {"ours": round(real["position_err_mm_p50"], 2),
                                     "peer": round(peer["position_err_mm_p50"], 2)},
        "real_within_2sd": round(real["within_2sd"], 3),
        "epsilon_abs_err_p50": {"sim": round(sim["epsilon_abs_err_p50"], 4),
                                "real": round(real["epsilon_abs_err_p50"], 4)},
        "force_closure_agreement": {"sim": round(sim["force_closure_agreement"], 3),
                                    "real": round(real["force_closure_agreement"], 3)},
        "estimate_ms_p50": {"sim": round(sim["estimate_ms_p50"], 1), "real": round(real["estimate_ms_p50"], 1)},
        "cases": {"sim": sim["cases"], "real": real["cases"]}}))


if __name__ == "__main__":
    main()
