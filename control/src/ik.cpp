#include "wamctl/ik.hpp"

#include <algorithm>

namespace wamctl {

namespace {
using Mat3N = Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, kMaxDof>;
using MatN3 = Eigen::Matrix<double, Eigen::Dynamic, 3, 0, kMaxDof, 3>;
}  // namespace

double ik_position_joint(const ArmModel& m, ArmData& d, const VecN& q0, const Vec3& target, int joint, double value,
                         int iterations, const IkConfig& cfg, const VecN& lower, const VecN& upper, VecN& q) {
  const int n = m.dof;
  q = q0.cwiseMax(lower).cwiseMin(upper);
  Vec3 p;
  Mat3 R;
  for (int it = 0; it < iterations; ++it) {
    tool_kinematics(m, d, q, p, R, true);
    const Vec3 e1 = target - p;
    const Mat3N J1 = d.J.topRows<3>();
    const Mat3 A = J1 * J1.transpose() + cfg.damping * Mat3::Identity();
    // J1⁺ = J1ᵀ (J1 J1ᵀ + λ² I)⁻¹
    const MatN3 J1p = (A.ldlt().solve(J1)).transpose();
    const VecN dq1 = J1p * e1;
    const MatN N = MatN::Identity(n, n) - J1p * J1;
    const VecN jn = N.row(joint).transpose();  // the joint's row of the null-space projector
    const VecN dq2 = jn * ((value - q[joint] - dq1[joint]) / (jn.squaredNorm() + cfg.secondary_damping));
    q = (q + dq1 + N * dq2).cwiseMax(lower).cwiseMin(upper);
  }
  tool_kinematics(m, d, q, p, R, false);
  return (target - p).norm();
}

double fit_step(double T, double m) {
  // the S-curve of v = 1.5 d/T', a = 4.5 d/T'² lasts T' + Tj with Tj = a/j = 4.5 m/T'²
  // Newton on f(T') = T' + c/T'² - T from T (f is increasing there while T'³ > 2c)
  const double c = 4.5 * m;
  double Tp = T;
  for (int i = 0; i < 8; ++i) {
    const double slope = 1 - 2 * c / (Tp * Tp * Tp);
    if (!(slope > 0)) break;
    Tp = std::max(0.5 * T, Tp - (Tp + c / (Tp * Tp) - T) / slope);
  }
  return Tp;
}

void plan_position_joint(const ArmModel& m, ArmData& d, const PositionJointAction& act, const VecN& q_ref,
                         const double a[4], VecN& q, VecN& v, VecN& acc) {
  Vec3 p;
  Mat3 R;
  tool_kinematics(m, d, q_ref, p, R, false);
  const Vec3 target = (p + act.max_step * Vec3(a[0], a[1], a[2])).cwiseMax(act.workspace_lo).cwiseMin(act.workspace_hi);
  const int j = act.joint;
  const double value = std::clamp(q_ref[j] + a[3] * act.max_rot_step, act.lower[j], act.upper[j]);
  ik_position_joint(m, d, q_ref, target, j, value, act.iterations, act.ik, act.lower, act.upper, q);
  const VecN dist = (q - q_ref).cwiseAbs();
  double ramp = 0;  // s³: the largest |Δq_j| / j_j
  for (int k = 0; k < dist.size() && act.j_cap.size() == dist.size(); ++k)
    ramp = std::max(ramp, dist[k] / act.j_cap[k]);
  const double T = fit_step(act.step_s, ramp);
  v = (1.5 / T * dist).cwiseMax(1e-3).cwiseMin(act.v_cap);
  acc = (4.5 / (T * T) * dist).cwiseMax(1e-2).cwiseMin(act.a_cap);
}

Status command_position_joint(Controller& ctl, const ArmModel& m, ArmData& d, const PositionJointAction& act,
                              const VecN& q_ref, const double a[4]) {
  VecN q, v, acc;
  plan_position_joint(m, d, act, q_ref, a, q, v, acc);
  return ctl.move_joints(&q, 1, v, acc, true);
}

}  // namespace wamctl
