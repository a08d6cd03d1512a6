#include "wamctl/ik.hpp"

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

}  // namespace wamctl
