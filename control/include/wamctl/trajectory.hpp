// Trajectory generation (thesis §2.3).
//
// SCurve: a rest-to-rest move with bounded jerk (the double-S profile of
// Biagiotti & Melchiorri, "Trajectory Planning for Automatic Machines and
// Robots", 2008, §3.4), which with an unbounded jerk is App. A.2's trapezoid
// (including the triangular case and negative moves). JointTrajectory: all joints on
// one normalised profile so they arrive together, optionally through via
// points blended without stopping (§4.1 "Trapezoidal Profile Blends").
// CartesianPath: a straight line for the tool position and a slerp for its
// orientation (§2.3.3 with unit quaternions instead of per-step axis-angle).
#pragma once

#include <array>

#include "wamctl/types.hpp"

namespace wamctl {

struct ProfileSample {
  double x = 0, v = 0, a = 0, j = 0;  // position, velocity, acceleration, jerk
};

// A rest-to-rest move from x0 to xf within |v| <= v_max, |a| <= a_max and
// |jerk| <= j_max (all positive; j_max = +inf gives App. A.2's trapezoid
// exactly). Seven phases: jerk +j, 0, -j (accelerate, for Ta), cruise (Tv),
// then the mirror image (decelerate, Ta); T = 2 Ta + Tv. Scaling (v, a, j) by
// (k, k², k³) stretches the same shape to T/k.
class SCurve {
 public:
  SCurve() = default;
  SCurve(double x0, double xf, double v_max, double a_max, double j_max);
  ProfileSample at(double t) const;
  double duration() const { return T_; }
  double accel_time() const { return Ta_; }  // s, Ta: the length of the acceleration (and deceleration) phase
  double jerk_time() const { return Tj_; }   // s, Tj: each of its jerk ramps
  double cruise_time() const { return Tv_; }
  double peak_velocity() const { return vlim_; }
  double peak_acceleration() const { return alim_; }

 private:
  ProfileSample accelerating(double t) const;  // 0 <= t <= Ta, from x0 at rest, unsigned
  double x0_ = 0, h_ = 0, sign_ = 1, j_ = 0, alim_ = 0, vlim_ = 0;
  double Tj_ = 0, Ta_ = 0, Tv_ = 0, T_ = 0;
};

inline constexpr int kMaxViaPoints = 16;
// Segments a trajectory holds: a command's kMaxViaPoints and the (at most
// two, overlapping) segments of a running move it continues (extend()).
inline constexpr int kMaxSegments = kMaxViaPoints + 2;

// A joint-space move through up to kMaxViaPoints targets. Each segment is the
// minimal-time normalised S-curve s(t) ∈ [0, 1] that keeps every joint
// within its own v, a and jerk (v_max/|Δq_j|, a_max/|Δq_j|, j_max/|Δq_j| bound
// s', s'' and s'''), so all joints start and arrive together. With blending,
// segment k+1 starts while segment k decelerates (overlap = min(decel k,
// accel k+1)); the motions superpose, so the arm passes the via point without
// stopping and still ends exactly on the last target. Superposed segments
// can add up (a joint reversing at a via point brakes in one and accelerates
// in the other): each via point's overlap is the largest (by bisection, down
// to none: a stop there) whose exact peaks of speed, acceleration and jerk
// keep every joint within its bounds. Overlaps never meet (each is at most
// the next segment's acceleration phase), so at most two segments move at once.
class JointTrajectory {
 public:
  JointTrajectory() = default;
  // targets: `count` rows of dof. v_max, a_max, j_max: rad/s, rad/s², rad/s³
  // per joint (j_max may be +inf: App. A.2's trapezoids).
  void start(const VecN& q0, const VecN* targets, int count, const VecN& v_max, const VecN& a_max,
             const VecN& j_max, bool blend);
  // Continue this trajectory at its time t (s) through `count` more targets,
  // re-timed so that t becomes 0: segments finished by t are folded into its
  // start, the running ones kept (so q, q̇ and q̈ are continuous at t), and
  // those not begun yet are replaced by the new targets. The first new
  // segment starts as the last running one decelerates: with `blend`, the
  // largest overlap (at most that deceleration, never before t) whose
  // superposed peaks keep every joint within the larger of the running and
  // the new segments' v_max, the sum of their a_max (a joint that reverses
  // takes both) but at most a_cap, and j_max; without, when it arrives. The
  // new targets' own via points blend as in start(). False, and nothing
  // changed, when `count` is more than kMaxViaPoints or the kept and the new
  // segments more than kMaxSegments.
  bool extend(double t, const VecN* targets, int count, const VecN& v_max, const VecN& a_max, const VecN& j_max,
              bool blend, const VecN& a_cap);
  // q, q̇, q̈ at t (and the jerk q⃛, when asked for)
  void sample(double t, VecN& q, VecN& qd, VecN& qdd, VecN* qddd = nullptr) const;
  double duration() const { return count_ ? t_start_[count_ - 1] + seg_[count_ - 1].duration() : 0.0; }
  const VecN& final_target() const { return q_end_[count_ - 1]; }
  int segments() const { return count_; }
  int dof() const { return int(q0_.size()); }  // 0 before start()
  // The largest joint's travel (rad) left from t on: Σ over the segments of
  // max_j |Δ_j| × the share of the segment still to run.
  double travel_from(double t) const;
  // Per joint, the largest v_max and a_max of the segments' moves (rad/s, rad/s²).
  void limits(VecN& v_max, VecN& a_max) const;
  // The exact peaks over [t0, t1] of |q̇_j|/v_j, |q̈_j|/a_j and |q⃛_j|/j_j,
  // largest over the joints and the three (<= 1 everywhere after start()).
  double peak_ratio(double t0, double t1, const VecN& v_max, const VecN& a_max, const VecN& j_max) const;

 private:
  // Appends `count` segments after the last; the first one's overlap is
  // checked against (v_first, a_first), the others' against (v_max, a_max).
  void append(const VecN* targets, int count, const VecN& v_max, const VecN& a_max, const VecN& j_max, bool blend,
              const VecN& v_first, const VecN& a_first);
  int count_ = 0;
  VecN q0_;
  std::array<VecN, kMaxSegments> q_start_{}, q_end_{};
  std::array<VecN, kMaxSegments> v_lim_{}, a_lim_{};  // each segment's move's v_max, a_max
  std::array<SCurve, kMaxSegments> seg_{};
  std::array<double, kMaxSegments> t_start_{};
};

// Tool path for Cartesian moves: position along a straight line and
// orientation by slerp, each on its own S-curve (m/s, m/s², m/s³ and rad/s,
// rad/s², rad/s³; the jerks may be +inf), both stretched to the longer
// duration so they end together.
class CartesianPath {
 public:
  void start(const Vec3& p0, const Quat& r0, const Vec3& p1, const Quat& r1, double v_lin, double a_lin,
             double j_lin, double v_rot, double a_rot, double j_rot);
  // Desired pose and twist (linear m/s, angular rad/s, both in the base frame).
  void sample(double t, Vec3& p, Quat& r, Vec3& v, Vec3& w) const;
  double duration() const { return T_; }
  const Vec3& target_position() const { return p1_; }
  const Quat& target_rotation() const { return r1_; }

 private:
  Vec3 p0_ = Vec3::Zero(), p1_ = Vec3::Zero(), axis_ = Vec3::UnitZ(), dir_ = Vec3::Zero();
  Quat r0_ = Quat::Identity(), r1_ = Quat::Identity();
  double L_ = 0, angle_ = 0, T_ = 0;
  SCurve lin_, rot_;
};

}  // namespace wamctl
