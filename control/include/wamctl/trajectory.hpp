// Trajectory generation (thesis §2.3).
//
// Trapezoid: the trapezoidal profile of App. A.2 (including the triangular
// case and negative moves). JointTrajectory: all joints on one normalised
// trapezoid so they arrive together, optionally through via points blended
// without stopping (§4.1 "Trapezoidal Profile Blends"). CartesianPath: a
// straight line for the tool position and a slerp for its orientation
// (§2.3.3 with unit quaternions instead of per-step axis-angle).
#pragma once

#include <array>

#include "wamctl/types.hpp"

namespace wamctl {

struct ProfileSample {
  double x = 0, v = 0, a = 0;
};

// App. A.2. Positive `a_max`, `v_max`; the sign comes from xf - x0.
class Trapezoid {
 public:
  Trapezoid() = default;
  Trapezoid(double x0, double xf, double v_max, double a_max);
  ProfileSample at(double t) const;
  double duration() const { return tf_; }
  bool triangular() const { return tmid_ == 0.0; }
  double t1() const { return t1_; }
  double peak_velocity() const { return vmid_; }

 private:
  double x0_ = 0, xf_ = 0, a_ = 0, vmid_ = 0;
  double t1_ = 0, t2_ = 0, tf_ = 0, tmid_ = 0, x1_ = 0, x2_ = 0;
};

inline constexpr int kMaxViaPoints = 16;

// A joint-space move through up to kMaxViaPoints targets. Each segment is the
// minimal-time normalised trapezoid s(t) ∈ [0, 1] that keeps every joint
// within its own v and a (v_max/|Δq_j| and a_max/|Δq_j| bound s' and s''), so
// all joints start and arrive together. With blending, segment k+1 starts
// while segment k decelerates (overlap = min(decel k, accel k+1)); the
// velocities superpose, so the arm passes the via point without stopping and
// still ends exactly on the last target.
class JointTrajectory {
 public:
  JointTrajectory() = default;
  // targets: `count` rows of dof; returns false (and leaves it empty) when a
  // segment has zero length on every joint.
  void start(const VecN& q0, const VecN* targets, int count, const VecN& v_max, const VecN& a_max, bool blend);
  void sample(double t, VecN& q, VecN& qd, VecN& qdd) const;
  double duration() const { return count_ ? t_start_[count_ - 1] + seg_[count_ - 1].duration() : 0.0; }
  const VecN& final_target() const { return q_end_[count_ - 1]; }
  int segments() const { return count_; }

 private:
  int count_ = 0;
  VecN q0_;
  std::array<VecN, kMaxViaPoints> q_start_{}, q_end_{};
  std::array<Trapezoid, kMaxViaPoints> seg_{};
  std::array<double, kMaxViaPoints> t_start_{};
};

// Tool path for Cartesian moves: position along a straight line and
// orientation by slerp, each on its own trapezoid, both stretched to the
// longer duration so they end together.
class CartesianPath {
 public:
  void start(const Vec3& p0, const Quat& r0, const Vec3& p1, const Quat& r1,
             double v_lin, double a_lin, double v_rot, double a_rot);
  // Desired pose and twist (linear m/s, angular rad/s, both in the base frame).
  void sample(double t, Vec3& p, Quat& r, Vec3& v, Vec3& w) const;
  double duration() const { return T_; }
  const Vec3& target_position() const { return p1_; }
  const Quat& target_rotation() const { return r1_; }

 private:
  Vec3 p0_ = Vec3::Zero(), p1_ = Vec3::Zero(), axis_ = Vec3::UnitZ(), dir_ = Vec3::Zero();
  Quat r0_ = Quat::Identity(), r1_ = Quat::Identity();
  double L_ = 0, angle_ = 0, T_ = 0;
  Trapezoid lin_, rot_;
};

}  // namespace wamctl
