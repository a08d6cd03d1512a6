#!/usr/bin/env python
"""Smooth motion (issue 15, item 7): the scripted grasp before and after, over the same seeds.

Before: the scripted grasp corrected the whole measured error each step
(gain 1, no deadband) and closed the hand within 8 mm of the grasp point,
holding the tool where it was, and each environment step was a rest-to-rest
trapezoid within the step (``blend_steps=False``). After: gain 0.5 with a
deadband, closing within 3 mm and holding the grasp point
(``ScriptParameters``), and steps that blend (a step's move lasts
1.5 steps, the next starting in its deceleration). The two halves of the
change are run alone too, so each one's share shows. (Every configuration
runs today's controller, where a step's move that outlasts its step is
continued by the next one, no longer restarted from its reference at rest;
for "before" that changed nothing measurable: 30 seeds, success 0.97 either
way, episode length 57.3 and 57.2 steps, joint error RMS 1.46 and 1.48 mrad.)

Per configuration, over the same seeds of ``WAMGrasp-v0`` (the box, the
cylinder and the sphere, drawn per episode), interleaved seed by seed:
success, episode length, and the joint error q − q_des at 500 Hz (its RMS,
and its RMS in the 4–6 Hz and 9–11 Hz bands, ``wam_gad.analysis.tracking``;
per episode the largest joint's, then the mean over episodes), and the share
of steps on which an arm action entry reverses its sign (against its last
non-zero value: a deadband's zeros in between do not hide a reversal).

Run: .venv/bin/python scripts/bench_smooth_motion.py [--seeds 100] [--plot out/smooth_motion.png]
(last line: one JSON object)
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import wam_env  # noqa: F401  (registers the environments)
from wam_env.cli import OneLineParser
from wam_env.scripted import ScriptedGrasp, ScriptParameters
from wam_gad.analysis import tracking_error

# the grasp as it was before issue 15: gain 1, no deadband, the hand closed 8 mm from the grasp point, held where the tool was
BEFORE_POLICY = dict(gain=1.0, deadband=0.0, rotation_gain=1.0, rotation_deadband=0.0, grasp_tolerance=0.008,
                     hold_at_grasp_point=False)


@dataclass(frozen=True)
class Config:
    key: str
    label: str
    blend_steps: bool
    policy: dict


CONFIGS = (Config("before", "before (gain 1, rest-to-rest steps)", False, BEFORE_POLICY),
           Config("policy_only", "  gain 0.5 + deadband alone", False, {}),
           Config("blend_only", "  blended steps alone", True, BEFORE_POLICY),
           Config("after", "after (both)", True, {}))


def episode(env, policy, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    policy.reset(info)
    actions, ticks = [], []
    t0 = time.perf_counter()
    while True:
        a = policy(obs, info)
        actions.append(a[:4])
        obs, _, term, trunc, info = env.step(a)
        ticks.append(info["controller_ticks"])
        if term or trunc:
            break
    wall = time.perf_counter() - t0
    cat = {k: np.concatenate([getattr(c, k) for c in ticks]) for k in ("t", "q", "qdes")}
    err = tracking_error(cat)
    A = np.array(actions)
    e = cat["q"] - cat["qdes"]
    return {"object": info["object"], "success": bool(info["is_success"]), "steps": len(A),
            "rms": float(err.rms.max()), "b5": float(err.band(4, 6).max()),
            "b10": float(err.band(9, 11).max()), "b5_joint": err.band(4, 6), "b10_joint": err.band(9, 11),
            "flips": reversals(A), "wall": wall, "error": e}


def reversals(A: np.ndarray) -> float:
    """Share of steps (after the first) on which some entry's sign is the
    opposite of its last non-zero one."""
    last = np.zeros(A.shape[1])
    flips = 0
    for k, a in enumerate(A):
        s = np.sign(a)
        flips += k > 0 and bool(np.any(s * last < 0))
        last = np.where(s != 0, s, last)
    return flips / max(len(A) - 1, 1)


def spectrum(e: np.ndarray, rate: float = 500.0, top: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude (rad) per 0.25 Hz bin up to ``top`` Hz, largest over the joints, of one episode."""
    x = e - e.mean(0)
    F = np.abs(np.fft.rfft(x, axis=0)) * 2 / len(x)
    f = np.fft.rfftfreq(len(x), 1 / rate)
    grid = np.arange(0.25, top, 0.25)
    return grid, np.max([np.interp(grid, f, F[:, j]) for j in range(F.shape[1])], axis=0)


def plot(path: str, spectra: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c in CONFIGS:
        f, amps = spectra[c.key]
        ax.semilogy(f, 1e3 * np.mean(amps, axis=0), label=c.label.strip(),
                    lw=2.2 if c.key in ("before", "after") else 1.0)
    for x in (5, 10):
        ax.axvline(x, color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("joint error amplitude (mrad)")
    ax.set_title("Scripted grasp: joint error q − q_des by frequency\n(the largest joint's, mean over episodes)",
                 fontsize=10)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"plot: {path}")


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100, help="episodes per configuration (seeds 0..N-1)")
    ap.add_argument("--plot", default=None, help="write the joint error's spectrum before and after to this PNG")
    args = ap.parse_args()
    envs = {b: gym.make("WAMGrasp-v0", blend_steps=b) for b in (False, True)}
    policies = {c.key: ScriptedGrasp(envs[c.blend_steps], ScriptParameters(**c.policy)) for c in CONFIGS}
    res: dict[str, list[dict]] = {c.key: [] for c in CONFIGS}
    spectra: dict[str, tuple] = {c.key: (None, []) for c in CONFIGS}
    for seed in range(args.seeds):          # interleaved: a noisy machine slows every configuration alike
        for c in CONFIGS:
            r = episode(envs[c.blend_steps], policies[c.key], seed)
            f, amp = spectrum(r.pop("error"))
            spectra[c.key] = (f, spectra[c.key][1] + [amp])
            res[c.key].append(r)
        if (seed + 1) % 10 == 0:
            print(f"  {seed + 1}/{args.seeds} seeds", flush=True)

    def mean(key: str, field: str) -> float:
        return float(np.mean([r[field] for r in res[key]]))

    objects = sorted({r["object"] for r in res["before"]})
    print(f"\n{'':38s}{'success':>9s}{'steps':>8s}{'rms':>8s}{'5 Hz':>8s}{'10 Hz':>8s}{'flips':>8s}"
          + "".join(f"{o[:8]:>9s}" for o in objects))
    print(f"{'':38s}{'':>9s}{'':>8s}{'mrad':>8s}{'mrad':>8s}{'mrad':>8s}{'/step':>8s}")
    for c in CONFIGS:
        per_obj = [np.mean([r["success"] for r in res[c.key] if r["object"] == o]) for o in objects]
        print(f"{c.label:38s}{mean(c.key, 'success'):>9.2f}{mean(c.key, 'steps'):>8.1f}"
              f"{1e3 * mean(c.key, 'rms'):>8.3f}{1e3 * mean(c.key, 'b5'):>8.3f}{1e3 * mean(c.key, 'b10'):>8.3f}"
              f"{mean(c.key, 'flips'):>8.2f}" + "".join(f"{p:>9.2f}" for p in per_obj))
    print("\nper joint, mean over episodes (mrad)   J1..J4 at 5 Hz           J1..J4 at 10 Hz")
    for c in ("before", "after"):
        b5 = 1e3 * np.mean([r["b5_joint"] for r in res[c]], axis=0)
        b10 = 1e3 * np.mean([r["b10_joint"] for r in res[c]], axis=0)
        print(f"  {c:36s}" + " ".join(f"{x:5.3f}" for x in b5) + "    " + " ".join(f"{x:5.3f}" for x in b10))
    print(f"(wall per episode: {np.mean([r['wall'] for k in res for r in res[k]]):.2f} s; "
          f"{args.seeds} seeds per configuration, {len(objects)} objects drawn per episode)")
    if args.plot:
        plot(args.plot, spectra)

    def figures(key: str) -> dict:
        return {"success": round(mean(key, "success"), 3), "episode_steps": round(mean(key, "steps"), 1),
                "joint_error_rms_mrad": round(1e3 * mean(key, "rms"), 3),
                "joint_error_5hz_mrad": round(1e3 * mean(key, "b5"), 3),
                "joint_error_10hz_mrad": round(1e3 * mean(key, "b10"), 3),
                "action_sign_flips_per_step": round(mean(key, "flips"), 3)}

    out = {name: {"before": figures("before")[name], "after": figures("after")[name]}
           for name in figures("before")}
    out["ablation"] = {"policy_only": figures("policy_only"), "blend_only": figures("blend_only")}
    out["seeds"] = args.seeds
    print(json.dumps(out))


if __name__ == "__main__":
    main()
