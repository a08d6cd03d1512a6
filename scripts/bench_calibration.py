"""Camera-to-robot calibration in simulation (thesis §3.2.3) over random true
camera poses: recovered-transform errors and residuals beside the thesis's
1.3 mm / 4 mm, for the thesis's 18-configuration design and the larger
options.

    .venv/bin/python scripts/bench_calibration.py [--poses 20] [--noise-mm 0.5] [--plot PATH]

Noise is Gaussian, σ per axis (so the 3-D RMS marker error is σ√3). The
poses: uniformly random orientation, robot base 0.5-2 m from the camera
origin. Errors are of ``Tcamwam`` = T_base^camera against the truth:
position = its translation (the camera origin in base coordinates, so it
grows with the lever arm of a rotation error), rotation = angle of
R_est R_trueᵀ; also shown, the error at the base origin and the largest
displacement of any point within 1 m of the base (where objects are tracked).

The mean residual cannot fall below the noise: for residual distances of a
least-squares fit with N equations and P unknowns it is about
σ·sqrt(8/π)·sqrt(1 - P/N) (0.745 mm for the thesis design at σ = 0.5 mm);
that floor is printed beside it.

The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from wam_description.dh import DHChain
from wam_env.calibration import design_by_name, random_camera_pose, simulated_source
from wam_env.calibration.procedure import collect, fit
from wam_bridge.tracking.frames import apply_transform, invert_transform
from wam_env.cli import OneLineParser

THESIS_MEAN_MM, THESIS_MAX_MM = 1.3, 4.0
GOALS = {"pos_err_mm_max": 0.5, "rot_err_deg_max": 0.1, "residual_mean_mm": 0.7}
DESIGNS = ("thesis", "extended", "dense")


def workspace_points(radius: float = 1.0, n: int = 9) -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.linspace(-radius, radius, n)] * 3), -1).reshape(-1, 3)
    return g[np.linalg.norm(g, axis=1) <= radius]


def run_design(name: str, truths: list[np.ndarray], sigma_m: float, chain: DHChain, seed0: int):
    design = design_by_name(name, chain.dof)
    ws = workspace_points()
    rows, first = [], None
    t0 = time.perf_counter()
    for k, truth in enumerate(truths):
        src = simulated_source(design, chain, truth, noise_m=sigma_m, seed=seed0 + k)
        caps = collect(src, design, progress=False)
        res = fit(caps, design, chain)
        sol = res.solution
        T = sol.T_base_camera
        E = T @ invert_transform(truth)
        rows.append(dict(
            pos=np.linalg.norm(T[:3, 3] - truth[:3, 3]) * 1e3,
            origin=np.linalg.norm(E[:3, 3]) * 1e3,
            ws=np.max(np.linalg.norm(apply_transform(E, ws) - ws, axis=1)) * 1e3,
            rot=math.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()),
            mean=sol.errmean * 1e3, max=sol.errmax * 1e3, std_p=sol.std_position_m * 1e3,
            n_eq=sol.residual.size, n_par=6 + 3 * design.n_markers))
        if first is None:
            first = (design, res, src)
    secs = time.perf_counter() - t0
    agg = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    floor = sigma_m * 1e3 * math.sqrt(8 / math.pi) * math.sqrt(1 - agg["n_par"][0] / agg["n_eq"][0])
    return design, agg, floor, secs, first


def summary(agg) -> dict:
    return {"pos_err_mm_max": round(float(agg["pos"].max()), 4),
            "rot_err_deg_max": round(float(agg["rot"].max()), 5),
            "residual_mean_mm": {"ours": round(float(agg["mean"].mean()), 4), "thesis": THESIS_MEAN_MM},
            "residual_max_mm": {"ours": round(float(agg["max"].max()), 4), "thesis": THESIS_MAX_MM}}


def print_table(title: str, results) -> None:
    print(f"\n{title}")
    head = (f"{'design':10s}{'configs':>8s}{'markers':>8s}  {'pos max':>8s}{'pos mean':>9s}{'origin':>8s}"
            f"{'ws 1 m':>8s}{'rot max':>9s}{'res mean':>9s}{'floor':>7s}{'res max':>8s}{'time':>7s}")
    print(head)
    print(f"{'':10s}{'':8s}{'':8s}  {'mm':>8s}{'mm':>9s}{'mm':>8s}{'mm':>8s}{'deg':>9s}{'mm':>9s}{'mm':>7s}"
          f"{'mm':>8s}{'s':>7s}")
    for design, agg, floor, secs, _ in results:
        print(f"{design.name:10s}{len(design.configurations()):8d}{design.n_markers:8d}  "
              f"{agg['pos'].max():8.3f}{agg['pos'].mean():9.3f}{agg['origin'].max():8.3f}{agg['ws'].max():8.3f}"
              f"{agg['rot'].max():9.4f}{agg['mean'].mean():9.3f}{floor:7.3f}{agg['max'].max():8.3f}{secs:7.1f}")
    print(f"{'thesis':10s}{18:8d}{5:8d}  {'':8s}{'':9s}{'':8s}{'':8s}{'':9s}{THESIS_MEAN_MM:9.1f}{'':7s}"
          f"{THESIS_MAX_MM:8.1f}   (real robot, Tracking Tools)")
    print(f"{'goal':10s}{'':8s}{'':8s}  {GOALS['pos_err_mm_max']:8.1f}{'':9s}{'':8s}{'':8s}"
          f"{GOALS['rot_err_deg_max']:9.1f}{GOALS['residual_mean_mm']:9.1f}")


def plot_arcs(path: Path, first) -> None:
    """Markers in the base frame: measured (mapped with the fitted transform)
    against the fitted model T_0^k(q) s_i, two views as in thesis Fig. 3.3."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    design, res, src = first
    sol, lab = res.solution, res.labelled
    chain = src.rig.chain
    used = sol.used
    meas = apply_transform(sol.T_base_camera, lab.points[used])
    q = lab.q[used]
    links = np.array(design.marker_links)[lab.marker[used]]
    model = np.array([apply_transform(chain.transform(qq, k), sol.offsets[m])
                      for qq, k, m in zip(q, links, lab.marker[used])])
    fig = plt.figure(figsize=(11, 5))
    for i, (elev, azim) in enumerate([(25, -60), (5, 0)]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        for m in range(design.n_markers):
            sel = lab.marker[used] == m
            color = "k" if design.marker_links[m] > 1 else f"C{m}"
            ax.scatter(*meas[sel].T, s=14, c=color, marker="o",
                       label=f"marker {m + 1} (link {design.marker_links[m]}) measured" if i == 0 else None)
            ax.scatter(*model[sel].T, s=40, facecolors="none", edgecolors=color, marker="s")
        ax.scatter([0], [0], [0], c="r", marker="+", s=80)
        span = np.ptp(np.vstack([meas, model, np.zeros((1, 3))]), axis=0)
        ax.set_box_aspect(np.maximum(span, 0.05))  # metres look like metres on every axis
        ax.set_xlabel("x0 (m)")
        ax.set_ylabel("y0 (m)")
        ax.set_zlabel("z0 (m)")
        ax.view_init(elev, azim)
        ax.set_title(f"view {i + 1}: dots measured, squares fitted T_0^k(q) s_i")
    fig.legend(loc="lower center", ncol=3, fontsize=8)
    fig.suptitle(f"Calibration arcs in the robot base frame ({design.name} design, "
                 f"mean residual {sol.errmean * 1e3:.2f} mm)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--noise-mm", type=float, default=0.5, help="σ per axis (mm)")
    ap.add_argument("--seed", type=int, default=2011)
    ap.add_argument("--plot", type=Path, default=Path(__file__).resolve().parents[1] / "build" / "bench"
                    / "calibration_arcs.png")
    args = ap.parse_args()
    chain = DHChain.load("wam4")
    rng = np.random.default_rng(args.seed)
    truths = [random_camera_pose(rng) for _ in range(args.poses)]
    sigma = args.noise_mm * 1e-3

    main_runs = [run_design(d, truths, sigma, chain, 1000) for d in DESIGNS]
    print_table(f"{args.poses} random camera poses, marker noise σ = {args.noise_mm} mm per axis "
                f"(3-D RMS {args.noise_mm * math.sqrt(3):.2f} mm)", main_runs)
    rms_runs = [run_design(d, truths, sigma / math.sqrt(3), chain, 5000) for d in DESIGNS]
    print_table(f"same poses, 3-D RMS marker error {args.noise_mm} mm (σ = {args.noise_mm / math.sqrt(3):.3f} mm "
                f"per axis)", rms_runs)
    plot_arcs(args.plot, main_runs[0][4])
    print(f"\narc plot (thesis design, first pose): {args.plot}")

    out = summary(main_runs[0][1])
    out["noise_sigma_mm_per_axis"] = args.noise_mm
    out["residual_mean_floor_mm"] = round(main_runs[0][2], 4)
    for design, agg, floor, _, _ in main_runs[1:]:
        out[design.name] = summary(agg) | {"configurations": len(design.configurations()),
                                           "markers": design.n_markers, "residual_mean_floor_mm": round(floor, 4)}
    out["rms3d_0.5mm"] = {design.name: summary(agg) for design, agg, _, _, _ in rms_runs}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
