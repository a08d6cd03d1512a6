"""The thesis's own formulas as independent reference implementations.

Nothing here uses Pinocchio or MuJoCo: these are the equations and MATLAB
listings of Behmer (2011) written out in NumPy, so that the Pinocchio model
(``wam_env.kinematics``) and the MuJoCo model can be checked against the text
(scripts/check_model.py, tests/control/test_dynamics.py). The robot's numbers still
come from the description (``wam_description.load``).

- D-H forward kinematics: eq. 2.2 multiplied along Table B.1 (App. C.1's ``Tb``).
- The Jacobian as eq. 2.12 constructs it.
- Gravity: the closed form of App. B.1.3 (C1..C6, λ, β, γ) for the 4-DOF arm,
  and App. C.1's definition h_i = Σ_j g m_j ∂z_cj/∂q_i for any arm.
- Maximum joint inertia: App. C.2's ``calc_jmax`` exactly as listed, and the
  same calculation done correctly; the gains of eqs. 2.32, 2.33.

Findings (each is shown by a test, and printed by scripts/check_model.py):

1. The sign of G. App. C.1 defines h_i = Σ_j g·m_j·∂z_j/∂q_i = ∂V/∂q_i, the
   torque the motors must apply to HOLD the arm (the compensation torque), not
   the torque the gravity load exerts. B.1.3's closed form is that same h and
   Pinocchio's ``computeGeneralizedGravity``, sign for sign.
2. App. C.2's listing applies the parallel-axis theorem (eq. 2.35) to
   ``Df``, the inertia about frame k's ORIGIN, shifting it by the position of
   that origin. The theorem holds only from the centre of mass: the correct
   shift is from the COM by the COM's position in frame j-1. It also rotates
   the thesis's products-of-inertia matrix (D2) as if it were the inertia
   tensor. :func:`max_inertia_c2` reproduces the listing (``method="listing"``)
   and does it right (``method="corrected"``); the corrected value equals
   Pinocchio's M_jj at the same configuration with the same hand inertia.
3. App. C.2's listing calls ``cos(t(k))`` although it sets ``q = qs(link,:)``
   and never defines ``t``; ``t = q`` is the evident intent and is used here.
4. App. C.2 (like C.1) prints link 2's COM x as +0.2230 mm; Table B.2 and
   §B.1.2's M2 say -0.2230 (wam.toml D1). The listing is reproduced with its
   own +0.2230; everything else uses the description's -0.2230.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wam_description import Robot

# --------------------------------------------------------------------------
# Forward kinematics (eq. 2.2, Table B.1, App. C.1)


def dh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """T_{k-1}^k of eq. 2.2 (standard D-H: Rz(θ) Tz(d) Tx(a) Rx(α)), written
    entry by entry as printed."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([
        [ct, -ca * st, sa * st, a * ct],
        [st, ca * ct, -sa * ct, a * st],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def _joint_angles(robot: Robot, q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (robot.dof,):
        raise ValueError(f"q must have shape ({robot.dof},) for {robot.arm}, got {q.shape}")
    return np.append(q, 0.0)  # the tool row of Table B.1 has q = 0


def dh_frames(robot: Robot, q) -> np.ndarray:
    """(n+2, 4, 4): T_0^i for i = 0 (identity) .. n+1 (tool), App. C.1's
    ``Tb(:,:,i) = Tb(:,:,i-1) * T(:,:,i)``."""
    theta = _joint_angles(robot, q)
    frames = [np.eye(4)]
    for (a, d, alpha), t in zip(robot.dh, theta):
        frames.append(frames[-1] @ dh_transform(a, d, alpha, t))
    return np.array(frames)


def dh_fk(robot: Robot, q) -> np.ndarray:
    """T_base^tool (4x4), the product of eq. 2.2 over Table B.1's rows."""
    return dh_frames(robot, q)[-1]


def jacobian_eq212(robot: Robot, q) -> np.ndarray:
    """The 6xn Jacobian as eq. 2.12 builds it: column i's top half is
    ∂p_tool/∂q_i, which for a revolute joint about z_{i-1} through o_{i-1} is
    z_{i-1} × (p_tool - o_{i-1}); its bottom half is (R_0^{i-1})_z, the z axis
    of frame i-1 (App. C.1's ``V``)."""
    T = dh_frames(robot, q)
    p = T[-1][:3, 3]
    n = robot.dof
    J = np.zeros((6, n))
    for i in range(n):
        z, o = T[i][:3, 2], T[i][:3, 3]
        J[:3, i] = np.cross(z, p - o)
        J[3:, i] = z
    return J


# --------------------------------------------------------------------------
# Gravity (App. B.1.3, App. C.1)


def _payload(robot: Robot) -> tuple[float, np.ndarray]:
    """The hand as the thesis's link 5: mass and COM in frame n+1 (App. C.1,
    ``m_act(5) = 0, if no hand``)."""
    if robot.with_hand:
        return robot.hand.mass, np.asarray(robot.hand.com, dtype=float)
    return 0.0, np.zeros(3)


def gravity_coefficients(robot: Robot) -> np.ndarray:
    """C1..C6 of App. B.1.3 (N·m) from the masses, COMs (frame-own, m) and
    D-H a, d of the 4-DOF arm, with the hand as link 5 (m5, c5, d5)."""
    if robot.dof != 4:
        raise ValueError(f"the closed form of App. B.1.3 is for the 4-DOF arm, not {robot.arm}")
    g = robot.gravity
    m2, m3, m4 = (robot.links[i].mass for i in (1, 2, 3))
    c2, c3, c4 = (robot.links[i].com for i in (1, 2, 3))
    a3, a4 = robot.links[2].a, robot.links[3].a
    d3 = robot.links[2].d
    d5 = robot.tool_d
    m5, c5 = _payload(robot)
    return g * np.array([
        m4 * c4[2] + m5 * d5 + m5 * c5[2],                     # C1
        m4 * a4 + m4 * c4[0] + m5 * a4 + m5 * c5[0],           # C2
        m3 * c3[2] + m4 * c4[1] + m5 * c5[1],                  # C3
        m3 * a3 + m3 * c3[0] + m4 * a3 + m5 * a3,              # C4
        m2 * c2[2] + m3 * d3 - m3 * c3[1] + m4 * d3 + m5 * d3,  # C5
        m2 * c2[0],                                            # C6
    ])


def gravity_regressors(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(λ1..λ6, β1..β4, γ1..γ2) of App. B.1.3: the rows of eq. 2.14's A."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        raise ValueError(f"q must have shape (4,), got {q.shape}")
    _, s2, s3, s4 = np.sin(q)
    _, c2, c3, c4 = np.cos(q)
    lam = np.array([-c4 * s2 - c2 * c3 * s4, s2 * s4 - c2 * c3 * c4, c2 * s3, -c2 * c3, -s2, -c2])
    beta = np.array([s2 * s3 * s4, c4 * s2 * s3, c3 * s2, s2 * s3])
    gamma = np.array([-c3 * c4 * s2 - c2 * s4, c3 * s2 * s4 - c2 * c4])
    return lam, beta, gamma


def gravity_closed_form(robot: Robot, q) -> np.ndarray:
    """G(q) of eq. B.1 (= eq. 2.13): G1 = 0, G2 = Σ C_k λ_k, G3 = Σ C_k β_k,
    G4 = Σ C_k γ_k (N·m). The torque that holds the arm (see finding 1)."""
    C = gravity_coefficients(robot)
    lam, beta, gamma = gravity_regressors(q)
    return np.array([0.0, C @ lam, C[:4] @ beta, C[:2] @ gamma])


def gravity_c1(robot: Robot, q) -> np.ndarray:
    """h_i = Σ_{j ≥ i} g m_j ∂z_{c_j}/∂q_i, App. C.1's gravity load, for any
    arm: link j's COM c_j in the base frame, the hand (mass m_{n+1}, COM in
    frame n+1) included. ∂c_j/∂q_i = z_{i-1} × (c_j - o_{i-1}) for j ≥ i."""
    T = dh_frames(robot, q)
    n = robot.dof
    m_hand, c_hand = _payload(robot)
    masses = [L.mass for L in robot.links] + [m_hand]
    coms = [T[j + 1][:3, :3] @ L.com + T[j + 1][:3, 3] for j, L in enumerate(robot.links)]
    coms.append(T[n + 1][:3, :3] @ c_hand + T[n + 1][:3, 3])
    h = np.zeros(n)
    for i in range(n):
        z, o = T[i][:3, 2], T[i][:3, 3]
        for j in range(i, n + 1):
            h[i] += robot.gravity * masses[j] * np.cross(z, coms[j] - o)[2]
    return h


# --------------------------------------------------------------------------
# Inertia (eqs. 2.34-2.36, §B.1.2, App. C.2) and gains (eqs. 2.32, 2.33)


def parallel_axis_thesis(D: np.ndarray, m: float, p) -> np.ndarray:
    """Eq. 2.35's right half as App. C.2's ``parallelAxisTheorem``:
    D + m [[y²+z², xy, xz], [xy, x²+z², yz], [xz, yz, x²+y²]].

    The + on the off-diagonals is right for the thesis's matrices, whose
    off-diagonals are products of inertia +∫xy dm (wam.toml D2), and only when
    ``D`` is about the centre of mass and p is the COM's position.
    """
    x, y, z = np.asarray(p, dtype=float)
    return np.asarray(D, dtype=float) + m * np.array([
        [y * y + z * z, x * y, x * z],
        [x * y, x * x + z * z, y * z],
        [x * z, y * z, x * x + y * y],
    ])


def link_inertias_about_frame(robot: Robot) -> np.ndarray:
    """(n, 3, 3) kg·m²: §B.1.2's M_i^(i), each link's inertia about its own
    frame's origin in the thesis's convention (products of inertia), from the
    COM inertias of App. C.2 by eq. 2.35 (App. C.2's ``Df``)."""
    return np.array([parallel_axis_thesis(L.inertia_com_thesis, L.mass, L.com) for L in robot.links])


def _tensor_shift(I_com: np.ndarray, m: float, r: np.ndarray) -> np.ndarray:
    """Parallel-axis theorem for the inertia tensor: about a point at -r from the COM."""
    return I_com + m * (float(r @ r) * np.eye(3) - np.outer(r, r))


#: App. C.2's ``qs``: the configurations of maximum inertia for joints 1..4,
#: "determined by inspection" (§2.4.2); the 5th column is the tool row's q = 0.
THESIS_C2_CONFIGS = np.array([
    [0.0, -1.57, 0.0, 0.0, 0.0],
    [0.0, -1.57, 0.0, 0.0, 0.0],
    [0.0, -1.57, 0.0, 1.57, 0.0],
    [0.0, -1.57, 0.0, 0.0, 0.0],
])


@dataclass(frozen=True)
class C2Inputs:
    """The numbers App. C.2's ``calc_jmax`` works on, for bodies 1..n+1
    (n links, then the hand as link n+1 on the tool row of Table B.1).

    ``inertia_com`` is in the thesis's convention (products of inertia, D2),
    kg·m², about each body's COM in its own frame; the hand's is the thesis's
    sphere estimate ``diag(0.006)``.
    """

    dh: np.ndarray  # (n+1, 3): a, d, alpha
    mass: np.ndarray  # (n+1,)
    com: np.ndarray  # (n+1, 3) m, in each body's own frame
    inertia_com: np.ndarray  # (n+1, 3, 3)

    @classmethod
    def from_robot(cls, robot: Robot, *, as_listing: bool = False) -> "C2Inputs":
        """The description's numbers. ``as_listing=True`` uses link 2's COM x
        as App. C.2 prints it (+|x2|, 0.2230 mm) instead of Table B.2's
        -0.2230 (D1); every other number of the listing equals the
        description's (tests/control/test_dynamics.py)."""
        m_hand, c_hand = _payload(robot)
        com = np.array([L.com for L in robot.links] + [c_hand])
        if as_listing:
            if robot.dof < 2:
                raise ValueError("the listing's link 2 needs at least two links")
            com[1, 0] = abs(com[1, 0])
        hand_I = robot.hand.inertia_diag * np.eye(3)
        return cls(
            dh=robot.dh.copy(),
            mass=np.array([L.mass for L in robot.links] + [m_hand]),
            com=com,
            inertia_com=np.array([L.inertia_com_thesis for L in robot.links] + [hand_I]),
        )


def max_inertia_c2(inputs: C2Inputs, qs: np.ndarray = THESIS_C2_CONFIGS, *,
                   method: str = "listing") -> np.ndarray:
    """M_tot^{j-1} (eq. 2.36), the inertia about z_{j-1} of links j..n+1 at
    configuration ``qs[j-1]``, for each joint j (kg·m²).

    method="listing": App. C.2's ``calc_jmax`` line by line: ``Df`` = eq. 2.35
    about each frame origin; for k = j..n+1, TT = T_{j-1}^k,
    Dl = R Df Rᵀ, then eq. 2.35 again with TT's translation (frame k's origin);
    M = Σ Dl, entry (3,3).

    method="corrected": the same sum done right: each COM inertia tensor
    (products negated, D2) rotated into frame j-1 and shifted from the COM by
    the COM's position in frame j-1; entry (3,3).
    """
    if method not in ("listing", "corrected"):
        raise ValueError(f"method must be 'listing' or 'corrected', got {method!r}")
    n = len(inputs.mass) - 1
    qs = np.asarray(qs, dtype=float)
    if qs.ndim != 2 or qs.shape[1] not in (n, n + 1):
        raise ValueError(f"qs must have shape (joints, {n}) or (joints, {n + 1}), got {qs.shape}")
    if qs.shape[1] == n:
        qs = np.hstack([qs, np.zeros((qs.shape[0], 1))])
    Df = [parallel_axis_thesis(inputs.inertia_com[k], inputs.mass[k], inputs.com[k]) for k in range(n + 1)]
    jmax = np.zeros(qs.shape[0])
    for link in range(qs.shape[0]):  # joint link+1 turns about z of frame `link`
        t = qs[link]  # finding 3: the listing's undefined t is q
        TT = np.eye(4)
        J = np.zeros((3, 3))
        for k in range(link, n + 1):
            a, d, alpha = inputs.dh[k]
            TT = TT @ dh_transform(a, d, alpha, t[k])
            R, p = TT[:3, :3], TT[:3, 3]
            if method == "listing":
                Dl = parallel_axis_thesis(R @ Df[k] @ R.T, inputs.mass[k], p)
            else:
                I_com = -inputs.inertia_com[k]
                np.fill_diagonal(I_com, np.diag(inputs.inertia_com[k]))
                Dl = _tensor_shift(R @ I_com @ R.T, inputs.mass[k], R @ inputs.com[k] + p)
            J += Dl
        jmax[link] = J[2, 2]
    return jmax


@dataclass(frozen=True)
class InertiaGains:
    """PD gains for critical damping at one natural frequency (eqs. 2.32, 2.33)."""

    wn: float  # rad/s, the same for every joint
    kp: np.ndarray  # N·m/rad
    kd: np.ndarray  # N·m·s/rad


def gains_from_inertia(M, kp1: float) -> InertiaGains:
    """Kp = M ω_n² (eq. 2.32), Kd = √(4 M Kp) = 2√(M Kp) (eq. 2.33), with ω_n
    equal for all joints and fixed by joint 1's Kp (§2.4.2, App. C.2
    ``getGains``): ω_n = √(Kp1 / M1)."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 1 or np.any(M <= 0):
        raise ValueError(f"M must be a vector of positive inertias, got {M!r}")
    if kp1 <= 0:
        raise ValueError(f"kp1 must be positive, got {kp1!r}")
    wn = math.sqrt(kp1 / M[0])
    kp = M * wn * wn
    return InertiaGains(wn=wn, kp=kp, kd=2.0 * np.sqrt(M * kp))


__all__ = [
    "dh_transform", "dh_frames", "dh_fk", "jacobian_eq212",
    "gravity_coefficients", "gravity_regressors", "gravity_closed_form", "gravity_c1",
    "parallel_axis_thesis", "link_inertias_about_frame", "THESIS_C2_CONFIGS", "C2Inputs",
    "max_inertia_c2", "InertiaGains", "gains_from_inertia",
]
