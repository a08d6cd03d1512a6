#include "wamctl/trajectory.hpp"

#include <algorithm>
#include <cmath>

namespace wamctl {

namespace {
double sgn(double x) { return (x > 0) - (x < 0); }
}  // namespace

// App. A.2, term by term.
Trapezoid::Trapezoid(double x0, double xf, double v_max, double a_max) : x0_(x0), xf_(xf) {
  const double dx = xf - x0;
  if (dx == 0.0 || v_max <= 0 || a_max <= 0) return;  // tf = 0: already there
  a_ = a_max * sgn(dx);
  const double v = v_max * sgn(dx);
  t1_ = v / a_;
  double x_ramp = 0.5 * a_ * t1_ * t1_;
  if (std::abs(2 * x_ramp) < std::abs(dx)) {
    tmid_ = (dx - 2 * x_ramp) / v;
    vmid_ = v;
  } else {  // triangular: never reaches v_max
    x_ramp = dx / 2;
    t1_ = std::sqrt(2 * x_ramp / a_);
    tmid_ = 0;
    vmid_ = a_ * t1_;
  }
  t2_ = t1_ + tmid_;
  tf_ = 2 * t1_ + tmid_;
  x1_ = x0 + x_ramp;
  x2_ = x1_ + tmid_ * vmid_;
}

ProfileSample Trapezoid::at(double t) const {
  if (tf_ == 0.0 || t >= tf_) return {xf_, 0, 0};
  if (t <= 0) return {x0_, 0, 0};
  if (t <= t1_) return {x0_ + 0.5 * a_ * t * t, a_ * t, a_};
  if (t < t2_) return {x1_ + vmid_ * (t - t1_), vmid_, 0};
  const double s = t - t2_;
  return {x2_ + vmid_ * s - 0.5 * a_ * s * s, vmid_ - a_ * s, -a_};
}

void JointTrajectory::start(const VecN& q0, const VecN* targets, int count, const VecN& v_max,
                            const VecN& a_max, bool blend) {
  count_ = 0;
  q0_ = q0;
  VecN from = q0;
  double t = 0;
  for (int k = 0; k < count && k < kMaxViaPoints; ++k) {
    const VecN delta = targets[k] - from;
    // normalised limits: s' ≤ v_j/|Δ_j|, s'' ≤ a_j/|Δ_j| for every moving joint
    double vs = 1e300, as = 1e300;
    for (int j = 0; j < delta.size(); ++j) {
      const double d = std::abs(delta[j]);
      if (d < 1e-15) continue;
      vs = std::min(vs, v_max[j] / d);
      as = std::min(as, a_max[j] / d);
    }
    q_start_[count_] = from;
    q_end_[count_] = targets[k];
    seg_[count_] = (vs < 1e300) ? Trapezoid(0.0, 1.0, vs, as) : Trapezoid();
    if (count_ > 0 && blend) {
      const Trapezoid& prev = seg_[count_ - 1];
      const double overlap = std::min(prev.t1(), seg_[count_].t1());
      t = t_start_[count_ - 1] + prev.duration() - overlap;
    } else if (count_ > 0) {
      t = t_start_[count_ - 1] + seg_[count_ - 1].duration();
    }
    t_start_[count_] = t;
    from = targets[k];
    ++count_;
  }
}

void JointTrajectory::sample(double t, VecN& q, VecN& qd, VecN& qdd) const {
  q = q0_;
  qd.setZero(q0_.size());
  qdd.setZero(q0_.size());
  for (int k = 0; k < count_; ++k) {
    const ProfileSample s = seg_[k].at(t - t_start_[k]);
    const auto delta = q_end_[k] - q_start_[k];
    // superposition: every segment contributes its displacement so far
    q.noalias() += s.x * delta;
    qd.noalias() += s.v * delta;
    qdd.noalias() += s.a * delta;
  }
}

void CartesianPath::start(const Vec3& p0, const Quat& r0, const Vec3& p1, const Quat& r1, double v_lin,
                          double a_lin, double v_rot, double a_rot) {
  p0_ = p0;
  p1_ = p1;
  r0_ = r0.normalized();
  r1_ = r1.normalized();
  if (r0_.dot(r1_) < 0) r1_.coeffs() = -r1_.coeffs();  // shortest arc
  const Vec3 d = p1 - p0;
  L_ = d.norm();
  dir_ = L_ > 0 ? Vec3(d / L_) : Vec3::Zero();
  Eigen::AngleAxisd rel(r1_ * r0_.conjugate());
  angle_ = rel.angle();
  axis_ = angle_ > 1e-12 ? rel.axis() : Vec3::UnitZ();
  lin_ = Trapezoid(0, L_, v_lin, a_lin);
  rot_ = Trapezoid(0, angle_, v_rot, a_rot);
  T_ = std::max(lin_.duration(), rot_.duration());
  // stretch the faster profile to the common duration: scale v and a by (τ/T)
  // and (τ/T)², which keeps its shape and makes it end at T
  if (lin_.duration() > 0 && lin_.duration() < T_) {
    const double k = lin_.duration() / T_;
    lin_ = Trapezoid(0, L_, v_lin * k, a_lin * k * k);
  }
  if (rot_.duration() > 0 && rot_.duration() < T_) {
    const double k = rot_.duration() / T_;
    rot_ = Trapezoid(0, angle_, v_rot * k, a_rot * k * k);
  }
}

void CartesianPath::sample(double t, Vec3& p, Quat& r, Vec3& v, Vec3& w) const {
  const ProfileSample sl = lin_.at(t);
  const ProfileSample sr = rot_.at(t);
  p = p0_ + sl.x * dir_;
  v = sl.v * dir_;
  // slerp at constant axis: r(t) = exp(θ(t)·axis) r0, ω = θ̇·axis (base frame)
  r = Quat(Eigen::AngleAxisd(sr.x, axis_)) * r0_;
  w = sr.v * axis_;
}

}  // namespace wamctl
