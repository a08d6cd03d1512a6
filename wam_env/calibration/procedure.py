"""The calibration procedure (thesis §3.2.3): capture every configuration of
a design, label the markers, fit ``T_base^camera`` and the marker offsets,
and package the result.

>>> from wam_description.dh import DHChain
>>> from wam_env.calibration import thesis_design, simulated_source, random_camera_pose, run_calibration
>>> import numpy as np
>>> chain, design = DHChain.load("wam4"), thesis_design()
>>> truth = random_camera_pose(np.random.default_rng(0))
>>> cal = run_calibration(simulated_source(design, chain, truth, noise_m=0.0, seed=0),
...                       design, chain, progress=False)
>>> bool(np.allclose(cal.Tcamwam, truth, atol=1e-9))
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from wam_description.dh import DHChain

from .correspondence import CorrespondenceOptions, label_captures, relabel_with_model
from .data import Capture, LabelledData
from .design import CalibrationDesign
from .errors import DegenerateCalibrationError
from .record import Calibration
from .solver import Solution, SolverOptions, solve
from .sources import CalibrationSource


def collect(source: CalibrationSource, design: CalibrationDesign, progress: bool = True) -> list[Capture]:
    """One capture per configuration of the design, with a progress bar."""
    configs = design.configurations()
    out = []
    for sweep, q in tqdm(configs, desc="calibration configurations", unit="config", disable=not progress):
        out.append(source.capture(sweep, q))
    return out


@dataclass(frozen=True)
class FitResult:
    solution: Solution
    labelled: LabelledData
    relabel_passes: int


def fit(captures: list[Capture], design: CalibrationDesign, chain: DHChain,
        correspondence: CorrespondenceOptions = CorrespondenceOptions(),
        solver: SolverOptions = SolverOptions(), max_relabel: int = 3) -> FitResult:
    """Label (rigid constellation), solve, then relabel from the fitted model
    (prediction + optimal assignment) and solve again until the labels settle."""
    if len({c.q.shape for c in captures}) > 1 or (captures and captures[0].q.shape != (chain.dof,)):
        raise DegenerateCalibrationError(f"every capture needs {chain.dof} joint angles")
    n_configs = {i: 0 for i in range(len(design.sweeps))}
    for c in captures:
        n_configs[c.sweep] = n_configs.get(c.sweep, 0) + 1
    for i, sw in enumerate(design.sweeps):
        if 0 < n_configs[i] < 3:
            raise DegenerateCalibrationError(
                f"too few configurations: the joint-{sw.joint} sweep has {n_configs[i]} (an arc needs at least 3; "
                f"the thesis uses 9)")
    labelled = label_captures(captures, design, chain, correspondence)
    sol = solve(labelled, design, chain, solver)
    passes = 0
    for passes in range(1, max_relabel + 1):
        new = relabel_with_model(tuple(captures), design, chain, sol.T_base_camera, sol.offsets,
                                 correspondence.gate_m)
        same = (len(new.marker) == len(labelled.marker) and np.array_equal(new.capture, labelled.capture)
                and np.array_equal(new.marker, labelled.marker) and np.allclose(new.points, labelled.points))
        labelled = new
        if same:
            break
        sol = solve(labelled, design, chain, solver)
    return FitResult(sol, labelled, passes)


def to_record(result: FitResult, design: CalibrationDesign, chain: DHChain, source: str,
              camera_convention: str) -> Calibration:
    sol, lab = result.solution, result.labelled
    caps = lab.captures
    return Calibration(
        Tcamwam=sol.T_base_camera, errmean=sol.errmean, errmax=sol.errmax, residual=sol.residual,
        camera_convention=camera_convention, marker_links=design.marker_links, marker_offsets=sol.offsets,
        euler_zyx=sol.euler_zyx, std_position_m=sol.std_position_m, std_rotation_rad=sol.std_rotation_rad,
        arm=chain.name, design=design.name, source=source,
        q=np.array([c.q for c in caps]), sweep=np.array([c.sweep for c in caps], dtype=int),
        pcam=[c.points for c in caps],
        observations=np.column_stack([lab.capture, lab.marker, sol.used.astype(int)]).astype(int),
        marker_failures=dict(lab.missing),
        extra={"nfev": sol.nfev, "relabel_passes": result.relabel_passes,
               "n_observations_used": int(np.sum(sol.used)),
               "frames_per_capture": [int(c.frames) for c in caps]})


def run_calibration(source: CalibrationSource, design: CalibrationDesign, chain: DHChain, *,
                    progress: bool = True, correspondence: CorrespondenceOptions = CorrespondenceOptions(),
                    solver: SolverOptions = SolverOptions()) -> Calibration:
    """Collect from ``source`` and fit: the whole §3.2.3 procedure."""
    captures = collect(source, design, progress)
    result = fit(captures, design, chain, correspondence, solver)
    return to_record(result, design, chain, source.description, source.camera_convention)
