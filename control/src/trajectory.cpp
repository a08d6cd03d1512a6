#include "wamctl/trajectory.hpp"

#include <algorithm>
#include <cmath>

namespace wamctl {

namespace {
double sgn(double x) { return (x > 0) - (x < 0); }
}  // namespace

// B&M §3.4 with v0 = v1 = 0: the acceleration phase reaches a_max when
// v_max·j_max >= a_max² (else its jerk ramps meet); without room to cruise
// (Tv < 0) the peak speed drops below v_max, and the peak acceleration too
// when h < 2 a_max³/j_max². In every case alim = j·Tj, vlim = alim (Ta − Tj).
SCurve::SCurve(double x0, double xf, double v_max, double a_max, double j_max) : x0_(x0) {
  const double h = std::abs(xf - x0);
  if (h == 0.0 || !(v_max > 0) || !(a_max > 0) || !(j_max > 0)) return;  // T = 0: already there
  h_ = h;
  sign_ = sgn(xf - x0);
  j_ = j_max;
  if (v_max * j_max >= a_max * a_max) {
    Tj_ = a_max / j_max;
    Ta_ = Tj_ + v_max / a_max;
  } else {
    Tj_ = std::sqrt(v_max / j_max);
    Ta_ = 2 * Tj_;
  }
  Tv_ = h / v_max - Ta_;
  if (Tv_ <= 0) {
    Tv_ = 0;
    if (h >= 2 * a_max * a_max * a_max / (j_max * j_max)) {
      Tj_ = a_max / j_max;
      Ta_ = 0.5 * Tj_ + std::sqrt(0.25 * Tj_ * Tj_ + h / a_max);
    } else {
      Tj_ = std::cbrt(h / (2 * j_max));
      Ta_ = 2 * Tj_;
    }
  }
  alim_ = Tj_ > 0 ? j_max * Tj_ : a_max;  // (j = +inf: Tj = 0, App. A.2's a)
  vlim_ = alim_ * (Ta_ - Tj_);
  T_ = 2 * Ta_ + Tv_;
}

ProfileSample SCurve::accelerating(double t) const {
  if (t < Tj_) return {j_ * t * t * t / 6, 0.5 * j_ * t * t, j_ * t, j_};
  if (t < Ta_ - Tj_)
    return {alim_ / 6 * (3 * t * t - 3 * Tj_ * t + Tj_ * Tj_), alim_ * (t - 0.5 * Tj_), alim_, 0};
  if (Tj_ == 0.0) return {0.5 * vlim_ * Ta_, vlim_, 0, 0};
  const double u = Ta_ - t;
  return {0.5 * vlim_ * Ta_ - vlim_ * u + j_ * u * u * u / 6, vlim_ - 0.5 * j_ * u * u, j_ * u, -j_};
}

ProfileSample SCurve::at(double t) const {
  if (T_ == 0.0 || t >= T_) return {x0_ + sign_ * h_, 0, 0, 0};
  if (t <= 0) return {x0_, 0, 0, 0};
  ProfileSample s;
  if (t <= Ta_) {
    s = accelerating(t);
  } else if (t <= Ta_ + Tv_) {
    s = {0.5 * vlim_ * Ta_ + vlim_ * (t - Ta_), vlim_, 0, 0};
  } else {  // the mirror image of the acceleration phase
    const ProfileSample m = accelerating(T_ - t);
    s = {h_ - m.x, m.v, -m.a, m.j};
  }
  return {x0_ + sign_ * s.x, sign_ * s.v, sign_ * s.a, sign_ * s.j};
}

void JointTrajectory::start(const VecN& q0, const VecN* targets, int count, const VecN& v_max,
                            const VecN& a_max, const VecN& j_max, bool blend) {
  count_ = 0;
  q0_ = q0;
  append(targets, std::min(count, kMaxViaPoints), v_max, a_max, j_max, blend, v_max, a_max);
}

bool JointTrajectory::extend(double t, const VecN* targets, int count, const VecN& v_max, const VecN& a_max,
                             const VecN& j_max, bool blend, const VecN& a_cap) {
  int done = 0, started = count_;
  while (done < count_ && t_start_[done] + seg_[done].duration() <= t) ++done;
  while (started > done && t_start_[started - 1] >= t) --started;  // segments not moving yet are replaced
  if (count < 0 || count > kMaxViaPoints || started - done + count > kMaxSegments) return false;
  for (int k = 0; k < done; ++k) q0_ += q_end_[k] - q_start_[k];  // a finished segment's whole displacement
  count_ = started;
  for (int k = done; k < count_; ++k) {
    q_start_[k - done] = q_start_[k];
    q_end_[k - done] = q_end_[k];
    v_lim_[k - done] = v_lim_[k];
    a_lim_[k - done] = a_lim_[k];
    seg_[k - done] = seg_[k];
    t_start_[k - done] = t_start_[k] - t;  // (the running ones' are < 0)
  }
  count_ -= done;
  VecN v_bound = v_max, a_bound = a_max;
  if (count_ > 0) {
    VecN v_run, a_run;
    limits(v_run, a_run);
    v_bound = v_bound.cwiseMax(v_run);
    a_bound = (a_bound + a_run).cwiseMin(a_cap);
  }
  append(targets, count, v_max, a_max, j_max, blend, v_bound, a_bound);
  return true;
}

double JointTrajectory::travel_from(double t) const {
  double travel = 0;
  for (int k = 0; k < count_; ++k)
    travel += (q_end_[k] - q_start_[k]).cwiseAbs().maxCoeff() * (1.0 - seg_[k].at(t - t_start_[k]).x);
  return travel;
}

void JointTrajectory::limits(VecN& v_max, VecN& a_max) const {
  v_max.setZero(q0_.size());
  a_max.setZero(q0_.size());
  for (int k = 0; k < count_; ++k) {
    v_max = v_max.cwiseMax(v_lim_[k]);
    a_max = a_max.cwiseMax(a_lim_[k]);
  }
}

void JointTrajectory::append(const VecN* targets, int count, const VecN& v_max, const VecN& a_max,
                             const VecN& j_max, bool blend, const VecN& v_first, const VecN& a_first) {
  for (int i = 0; i < count; ++i) {
    const int k = count_;
    const VecN& from = k == 0 ? q0_ : q_end_[k - 1];
    const VecN delta = targets[i] - from;
    // normalised limits: ds/dt ≤ v_j/|Δ_j|, d²s/dt² ≤ a_j/|Δ_j|, d³s/dt³ ≤ j_j/|Δ_j| for every moving joint
    double vs = 0, as = 1e300, js = HUGE_VAL;  // (vs = 0: a zero-length segment, T = 0)
    for (int j = 0; j < delta.size(); ++j) {
      const double d = std::abs(delta[j]);
      if (d < 1e-15) continue;
      vs = vs == 0 ? v_max[j] / d : std::min(vs, v_max[j] / d);
      as = std::min(as, a_max[j] / d);
      js = std::min(js, j_max[j] / d);
    }
    q_start_[k] = from;
    q_end_[k] = targets[i];
    v_lim_[k] = v_max;
    a_lim_[k] = a_max;
    seg_[k] = SCurve(0.0, 1.0, vs, as, js);
    // (after extend() re-timed it, the last running segment ends after 0, its new time of "now")
    const double end_prev = k == 0 ? 0.0 : t_start_[k - 1] + seg_[k - 1].duration();
    t_start_[k] = end_prev;
    ++count_;
    if (k == 0 || !blend) continue;
    // the overlap with the previous segment: the largest that keeps the bounds, and not before now
    const VecN& vb = i == 0 ? v_first : v_max;
    const VecN& ab = i == 0 ? a_first : a_max;
    auto fits = [&](double overlap) {
      t_start_[k] = end_prev - overlap;
      return peak_ratio(t_start_[k], end_prev, vb, ab, j_max) <= 1.0 + 1e-9;
    };
    double lo = 0, hi = std::max(0.0, std::min({seg_[k - 1].accel_time(), seg_[k].accel_time(), end_prev}));
    if (!fits(hi)) {
      for (int it = 0; it < 40 && hi - lo > 1e-7; ++it) (fits(0.5 * (lo + hi)) ? lo : hi) = 0.5 * (lo + hi);
      fits(lo);
    }
  }
}

void JointTrajectory::sample(double t, VecN& q, VecN& qd, VecN& qdd, VecN* qddd) const {
  q = q0_;
  qd.setZero(q0_.size());
  qdd.setZero(q0_.size());
  if (qddd) qddd->setZero(q0_.size());
  for (int k = 0; k < count_; ++k) {
    const ProfileSample s = seg_[k].at(t - t_start_[k]);
    const auto delta = q_end_[k] - q_start_[k];
    // superposition: every segment contributes its displacement so far
    q.noalias() += s.x * delta;
    qd.noalias() += s.v * delta;
    qdd.noalias() += s.a * delta;
    if (qddd) qddd->noalias() += s.j * delta;
  }
}

// Between consecutive phase boundaries of all segments the jerk is constant,
// the acceleration linear and the velocity quadratic: their peaks are at an
// interval's ends or, for the velocity, where the acceleration crosses zero.
// Everything is read at the interval's midpoint (a phase boundary may be a
// step of the acceleration when j = +inf).
double JointTrajectory::peak_ratio(double t0, double t1, const VecN& v_max, const VecN& a_max,
                                   const VecN& j_max) const {
  std::array<double, 8 * kMaxSegments + 2> cuts{};
  int n = 0;
  cuts[n++] = t0;
  cuts[n++] = t1;
  for (int k = 0; k < count_; ++k) {
    const SCurve& s = seg_[k];
    const double ts = t_start_[k], Ta = s.accel_time(), Tj = s.jerk_time(), T = s.duration();
    for (double c : {0.0, Tj, Ta - Tj, Ta, T - Ta, T - Ta + Tj, T - Tj, T})
      if (ts + c > t0 && ts + c < t1) cuts[n++] = ts + c;
  }
  std::sort(cuts.begin(), cuts.begin() + n);
  double r = 0;
  VecN q, v, a, jk;
  for (int i = 0; i + 1 < n; ++i) {
    const double h = cuts[i + 1] - cuts[i];
    if (!(h > 1e-12)) continue;
    sample(cuts[i] + 0.5 * h, q, v, a, &jk);
    for (int j = 0; j < v.size(); ++j) {
      // about the midpoint: a(u) = a + jk·u, v(u) = v + a·u + jk·u²/2 for |u| <= h/2
      double vpeak = std::max(std::abs(v[j] - 0.5 * h * a[j] + 0.125 * h * h * jk[j]),
                              std::abs(v[j] + 0.5 * h * a[j] + 0.125 * h * h * jk[j]));
      if (jk[j] != 0.0) {
        const double u = -a[j] / jk[j];
        if (std::abs(u) < 0.5 * h) vpeak = std::max(vpeak, std::abs(v[j] + a[j] * u + 0.5 * jk[j] * u * u));
      }
      r = std::max({r, vpeak / v_max[j], (std::abs(a[j]) + 0.5 * h * std::abs(jk[j])) / a_max[j],
                    std::abs(jk[j]) / j_max[j]});
    }
  }
  return r;
}

void CartesianPath::start(const Vec3& p0, const Quat& r0, const Vec3& p1, const Quat& r1, double v_lin,
                          double a_lin, double j_lin, double v_rot, double a_rot, double j_rot) {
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
  lin_ = SCurve(0, L_, v_lin, a_lin, j_lin);
  rot_ = SCurve(0, angle_, v_rot, a_rot, j_rot);
  T_ = std::max(lin_.duration(), rot_.duration());
  // stretch the faster profile to the common duration: scale v, a and j by
  // (τ/T), (τ/T)² and (τ/T)³, which keeps its shape and makes it end at T
  if (lin_.duration() > 0 && lin_.duration() < T_) {
    const double k = lin_.duration() / T_;
    lin_ = SCurve(0, L_, v_lin * k, a_lin * k * k, j_lin * k * k * k);
  }
  if (rot_.duration() > 0 && rot_.duration() < T_) {
    const double k = rot_.duration() / T_;
    rot_ = SCurve(0, angle_, v_rot * k, a_rot * k * k, j_rot * k * k * k);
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
