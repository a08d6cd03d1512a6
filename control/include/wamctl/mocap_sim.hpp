// Simulated motion capture, the compiled half of wam_env.tracking (thesis
// §3.1.2–§3.3): one trackable seen through the cameras over F frames, from
// its true pose to the pose the test bed's code hands on, in the robot base
// frame. The random draws (marker noise, dropouts) come from the caller, so
// the environment's seeded generator decides every episode and this code is
// exactly the numpy reference in tests/mocap_reference.py.
//
// Per frame f and marker i (base markers b_i in the object frame):
//   left   = S R_cᵀ (R_f b_i + p_f − t_c) + noise          camera, left-handed (§3.2.1)
//   raw    = R̂_c S left + t̂_c   (NaN when not seen)        eqs. 3.14, 3.16 with the calibrated T̂
//   fit    = Horn's quaternion fit of S b to the seen left markers (≥ 3), then
//            q_bo = q̂_c ⊗ (−x, −y, z, w)(q_left)          §3.3.2, eq. 3.16
//   held   = frames without a fit keep the last fitted pose (§3.4.2)
//   m_e    = R(q) b_i + p                                  eq. 3.17
//   m_err  = ‖m_e − nearest raw‖ within match_radius       eq. 3.18
#pragma once

#include <cstdint>

#include "wamctl/types.hpp"

namespace wamctl {

constexpr int kMocapMaxMarkers = 64;  // per trackable


struct MocapCamera {
  Mat3 R_true = Mat3::Identity();  // T_base^camera, the truth (right-handed camera frame)
  Vec3 t_true = Vec3::Zero();
  Mat3 R_est = Mat3::Identity();   // its calibrated estimate (§3.2.3)
  Vec3 t_est = Vec3::Zero();
  double match_radius = 0.01;      // m
};

// The pose a trackable holds between fits (§3.4.2).
struct MocapHeld {
  bool valid = false;
  Vec3 p = Vec3::Zero();
  Vec4 q = Vec4(0, 0, 0, 1);  // x y z w
};

// Least-squares rigid transform seen ≈ R base + p (Horn 1987, unit
// quaternions): k markers, weights 0/1. Returns false with fewer than three
// weighted markers. q is (x, y, z, w) with w ≥ 0.
bool horn_fit(const double* base, const double* seen, const double* weight, int k, Vec4& q, Vec3& p);

struct MocapInput {
  int frames = 0;
  int markers = 0;                   // k, 3..kMocapMaxMarkers
  const double* base = nullptr;      // k × 3, object frame
  const double* pose = nullptr;      // F × 12: position, then R row-major (true pose in the base frame)
  const double* noise = nullptr;     // F × k × 3 (m) or null
  const double* u_marker = nullptr;  // F × k uniform draws, a marker is seen when u >= dropout; or null
  double marker_dropout = 0.0;
  const uint8_t* frame_ok = nullptr; // F, camera data arrived; or null (all arrived)
};

struct MocapOutput {
  double* raw = nullptr;       // F × k × 3, base frame, NaN where not seen
  uint8_t* fit = nullptr;      // F: pose fitted this frame
  double* position = nullptr;  // F × 3 (held between fits; NaN before the first)
  double* quat = nullptr;      // F × 4, x y z w
  double* expected = nullptr;  // F × k × 3, eq. 3.17
  double* actual = nullptr;    // F × k × 3, the matched raw marker, NaN when unmatched
  double* dist = nullptr;      // F × k, eq. 3.18, NaN when unmatched
  double* fit_error = nullptr; // F × k, eq. 3.18 in fitted frames only (else NaN)
};

void mocap_observe(const MocapCamera& cam, const MocapInput& in, MocapHeld& held, const MocapOutput& out);

}  // namespace wamctl
