#include "wamctl/mocap_sim.hpp"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>

namespace wamctl {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

// R(ε), eq. 3.12, for (x, y, z, w).
Mat3 rotation_from_quat(const Vec4& q) {
  const double x = q[0], y = q[1], z = q[2], w = q[3];
  Mat3 R;
  R << 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
       2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
       2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y);
  return R;
}

// (x, y, z, w) of a rotation matrix, Shepperd's branch choice, w ≥ 0.
Vec4 quat_from_matrix(const Mat3& R) {
  const double tr = R.trace();
  const double cand[4] = {R(0, 0) - R(1, 1) - R(2, 2), -R(0, 0) + R(1, 1) - R(2, 2), -R(0, 0) - R(1, 1) + R(2, 2), tr};
  int i = 0;
  for (int c = 1; c < 4; ++c)
    if (cand[c] > cand[i]) i = c;
  Vec4 q;
  const Vec3 vee(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  if (i == 3) {
    const double e4 = 0.5 * std::sqrt(1.0 + tr);
    q << vee / (4.0 * e4), e4;
  } else {
    const int j = (i + 1) % 3, k = (i + 2) % 3;
    const double ei = 0.5 * std::sqrt(1.0 + cand[i]);
    q[i] = ei;
    q[j] = (R(j, i) + R(i, j)) / (4.0 * ei);
    q[k] = (R(k, i) + R(i, k)) / (4.0 * ei);
    q[3] = vee[i] / (4.0 * ei);
  }
  if (q[3] < 0) q = -q;
  return q;
}

// L(a) b = a ⊗ b (Hamilton product, x y z w).
Eigen::Matrix4d left_product(const Vec4& a) {
  const double x = a[0], y = a[1], z = a[2], w = a[3];
  Eigen::Matrix4d L;
  L << w, -z, y, x,
       z, w, -x, y,
       -y, x, w, z,
       -x, -y, -z, w;
  return L;
}

}  // namespace

bool horn_fit(const double* base, const double* seen, const double* weight, int k, Vec4& q, Vec3& p) {
  double n = 0;
  Vec3 cb = Vec3::Zero(), cs = Vec3::Zero();
  for (int i = 0; i < k; ++i) {
    if (weight[i] == 0.0) continue;
    n += weight[i];
    cb += weight[i] * Vec3(base[3 * i], base[3 * i + 1], base[3 * i + 2]);
    cs += weight[i] * Vec3(seen[3 * i], seen[3 * i + 1], seen[3 * i + 2]);
  }
  if (n < 3) return false;
  cb /= n;
  cs /= n;
  Mat3 S = Mat3::Zero();  // S_ij = Σ a_i b_j
  for (int i = 0; i < k; ++i) {
    if (weight[i] == 0.0) continue;
    const Vec3 a = weight[i] * (Vec3(base[3 * i], base[3 * i + 1], base[3 * i + 2]) - cb);
    const Vec3 b = Vec3(seen[3 * i], seen[3 * i + 1], seen[3 * i + 2]) - cs;
    S += a * b.transpose();
  }
  const double Sxx = S(0, 0), Sxy = S(0, 1), Sxz = S(0, 2), Syx = S(1, 0), Syy = S(1, 1), Syz = S(1, 2),
               Szx = S(2, 0), Szy = S(2, 1), Szz = S(2, 2);
  Eigen::Matrix4d N;
  N << Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx,
       Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz,
       Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy,
       Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> es(N);
  const Eigen::Vector4d wxyz = es.eigenvectors().col(3);  // the largest eigenvalue's
  q << wxyz[1], wxyz[2], wxyz[3], wxyz[0];
  if (q[3] < 0) q = -q;
  p = cs - rotation_from_quat(q) * cb;
  return true;
}

void mocap_observe(const MocapCamera& cam, const MocapInput& in, MocapHeld& held, const MocapOutput& out) {
  const int F = in.frames, k = in.markers;
  const Mat3 Z = Vec3(1, 1, -1).asDiagonal();
  const Mat3 A_left = Z * cam.R_true.transpose();  // left = S R_cᵀ (x − t_c)
  const Mat3 A_pos = cam.R_est * Z;                // base = R̂_c S left + t̂_c
  const Eigen::Matrix4d M_quat = left_product(quat_from_matrix(cam.R_est)) * Vec4(-1, -1, 1, 1).asDiagonal();
  // marker bases: object frame, and z-reversed for the left-handed fit
  double base_l[3 * kMocapMaxMarkers], left[3 * kMocapMaxMarkers], weight[kMocapMaxMarkers];
  const int kk = k < kMocapMaxMarkers ? k : kMocapMaxMarkers;  // the binding refuses more
  for (int i = 0; i < kk; ++i) {
    base_l[3 * i] = in.base[3 * i];
    base_l[3 * i + 1] = in.base[3 * i + 1];
    base_l[3 * i + 2] = -in.base[3 * i + 2];
  }
  for (int f = 0; f < F; ++f) {
    const double* ps = in.pose + 12 * f;
    const Vec3 p_f(ps[0], ps[1], ps[2]);
    Mat3 R_f;
    R_f << ps[3], ps[4], ps[5], ps[6], ps[7], ps[8], ps[9], ps[10], ps[11];
    const bool frame_ok = !in.frame_ok || in.frame_ok[f];
    int n_seen = 0;
    for (int i = 0; i < kk; ++i) {
      const Vec3 b(in.base[3 * i], in.base[3 * i + 1], in.base[3 * i + 2]);
      Vec3 l = A_left * (R_f * b + p_f - cam.t_true);
      if (in.noise) l += Vec3(in.noise + 3 * (f * k + i));
      const bool seen = frame_ok && (!in.u_marker || in.u_marker[f * k + i] >= in.marker_dropout);
      weight[i] = seen ? 1.0 : 0.0;
      n_seen += seen;
      for (int a = 0; a < 3; ++a) left[3 * i + a] = seen ? l[a] : 0.0;
      double* r = out.raw + 3 * (f * k + i);
      if (seen) {
        const Vec3 m = A_pos * l + cam.t_est;
        r[0] = m[0], r[1] = m[1], r[2] = m[2];
      } else {
        r[0] = r[1] = r[2] = kNaN;
      }
    }
    Vec4 q_l;
    Vec3 p_l;
    const bool fit = n_seen >= 3 && horn_fit(base_l, left, weight, kk, q_l, p_l);
    out.fit[f] = fit;
    if (fit) {
      Vec4 q_bo = M_quat * q_l;
      if (q_bo[3] < 0) q_bo = -q_bo;
      held.valid = true;
      held.p = A_pos * p_l + cam.t_est;
      held.q = q_bo;
    }
    double* po = out.position + 3 * f;
    double* qo = out.quat + 4 * f;
    for (int a = 0; a < 3; ++a) po[a] = held.valid ? held.p[a] : kNaN;
    for (int a = 0; a < 4; ++a) qo[a] = held.valid ? held.q[a] : kNaN;
    // eqs. 3.17-3.18: each expected marker against its nearest raw marker
    const Mat3 Rq = held.valid ? rotation_from_quat(held.q) : Mat3::Constant(kNaN);
    const Vec3 pq = held.valid ? held.p : Vec3::Constant(kNaN);
    for (int i = 0; i < kk; ++i) {
      const Vec3 me = Rq * Vec3(in.base[3 * i], in.base[3 * i + 1], in.base[3 * i + 2]) + pq;
      double* e = out.expected + 3 * (f * k + i);
      e[0] = me[0], e[1] = me[1], e[2] = me[2];
      int best = 0;
      double dbest = kInf;
      for (int j = 0; j < kk; ++j) {
        const double* r = out.raw + 3 * (f * k + j);
        const double dx = me[0] - r[0], dy = me[1] - r[1], dz = me[2] - r[2];
        double dj = std::sqrt(dx * dx + dy * dy + dz * dz);
        if (std::isnan(dj)) dj = kInf;
        if (dj < dbest) dbest = dj, best = j;
      }
      const bool matched = dbest <= cam.match_radius;
      double* act = out.actual + 3 * (f * k + i);
      const double* r = out.raw + 3 * (f * k + best);
      for (int a = 0; a < 3; ++a) act[a] = matched ? r[a] : kNaN;
      out.dist[f * k + i] = matched ? dbest : kNaN;
      out.fit_error[f * k + i] = matched && fit ? dbest : kNaN;
    }
  }
}

}  // namespace wamctl
