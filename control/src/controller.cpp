#include "wamctl/controller.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>

#include "wamctl/rotations.hpp"

namespace wamctl {

namespace {

void check_size(const VecN& v, int n, const char* name) {
  if (v.size() != n) throw std::invalid_argument(std::string("controller config: ") + name + " must have " +
                                                 std::to_string(n) + " entries, got " + std::to_string(v.size()));
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) throw std::invalid_argument(std::string("controller config: ") + name + " is not finite");
}

void check_nonneg(const VecN& v, const char* name) {
  for (int i = 0; i < v.size(); ++i)
    if (v[i] < 0) throw std::invalid_argument(std::string("controller config: ") + name + " must be non-negative");
}

using Mat66 = Eigen::Matrix<double, 6, 6>;
constexpr double kAtRestFraction = 0.25;  // of v_max: "nearly still" for begin_planned
constexpr double kInf = std::numeric_limits<double>::infinity();
// Object avoidance: the smallest step between checks of a planned path, as
// joint travel (2 mrad: at most reach_ × 2 mrad ≈ 2.6 mm of any point of the
// arm, well inside the 20 mm margin), and the most checks one command may
// take (each about 3 µs: 4 rad of travel at the smallest step, ~6 ms).
constexpr double kMinCheckTravel = 0.002;  // rad, Σ|Δq|
constexpr int kMaxClearanceChecks = 2000;
constexpr int kMaxPreviewTicks = 5000;    // a Cartesian path's CLIK preview (10 s at 500 Hz: ~3 ms of work)
// A stream's stop for an obstacle: the share of the torque headroom its
// deceleration is planned with, and the ticks before the braking takes hold
// (the velocity estimate and the torque each lag about a tick).
constexpr double kBrakeShare = 0.5;
constexpr double kBrakeLagTicks = 3.0;
constexpr double kDistanceTolerance = 1e-6;  // m: a pair at its start distance does not "come closer"

const char* obstacle_problem(const Obstacle& o) {
  if (!o.center.allFinite() || !o.half.allFinite() || !o.rotation.allFinite()) return "is not finite";
  if ((o.half.array() <= 0).any()) return "needs positive half extents";
  if (!(o.rotation.transpose() * o.rotation).isIdentity(1e-6) || o.rotation.determinant() < 0)
    return "has a rotation that is not one";
  return nullptr;
}

}  // namespace

Controller::Controller(const ArmModel& model, const ControllerConfig& cfg)
    : model_(model), data_(model), cfg_(cfg), n_(model.dof) {
  if (!(cfg.dt > 0) || !std::isfinite(cfg.dt)) throw std::invalid_argument("controller config: dt must be positive");
  if (!(cfg.encoder_jump_factor > 0) || !std::isfinite(cfg.encoder_jump_factor))
    throw std::invalid_argument("controller config: encoder_jump_factor must be positive and finite");
  if (!(cfg.tracking_tolerance >= 0) || !std::isfinite(cfg.tracking_tolerance))
    throw std::invalid_argument("controller config: tracking_tolerance must be >= 0 rad and finite (0: off)");
  const VecN zeros = VecN::Zero(n_);
  auto fill = [&](VecN& v, const char* name, double dflt) {
    if (v.size() == 0) v = VecN::Constant(n_, dflt);
    check_size(v, n_, name);
  };
  fill(cfg_.kp, "kp", 0.0);
  fill(cfg_.ki, "ki", 0.0);
  fill(cfg_.kd, "kd", 0.0);
  fill(cfg_.pid_limit, "pid_limit", 1e9);
  fill(cfg_.integral_limit, "integral_limit", 1e9);
  fill(cfg_.kp_acc, "kp_acc", 900.0);
  fill(cfg_.ki_acc, "ki_acc", 0.0);
  fill(cfg_.kd_acc, "kd_acc", 60.0);
  fill(cfg_.kp_max, "kp_max", 1e9);
  fill(cfg_.ki_max, "ki_max", 1e9);
  fill(cfg_.kd_max, "kd_max", 1e9);
  fill(cfg_.a_max, "a_max", 1e9);
  fill(cfg_.j_max, "j_max", 1e9);
  fill(cfg_.tau_rate_max, "tau_rate_max", 1e9);
  fill(cfg_.fc, "fc", 0.0);
  fill(cfg_.fv, "fv", 0.0);
  for (auto* p : {&cfg_.kp, &cfg_.ki, &cfg_.kd, &cfg_.pid_limit, &cfg_.integral_limit, &cfg_.kp_acc, &cfg_.ki_acc,
                  &cfg_.kd_acc, &cfg_.fc, &cfg_.fv, &cfg_.kp_max, &cfg_.ki_max, &cfg_.kd_max})
    check_nonneg(*p, "gains, limits and friction coefficients");
  for (int j = 0; j < n_; ++j)
    if (cfg_.kp[j] > cfg_.kp_max[j] || cfg_.ki[j] > cfg_.ki_max[j] || cfg_.kd[j] > cfg_.kd_max[j])
      throw std::invalid_argument("controller config: a gain is above its maximum (kp_max, ki_max, kd_max)");
  if (!(cfg_.friction_blend > cfg_.friction_dead_zone) || cfg_.friction_dead_zone < 0)
    throw std::invalid_argument("controller config: need 0 <= friction_dead_zone < friction_blend");
  if (!(cfg_.vl1 > 0 && cfg_.vl2 >= cfg_.vl1)) throw std::invalid_argument("controller config: need 0 < vl1 <= vl2");
  for (int j = 0; j < n_; ++j)
    if (!(cfg_.a_max[j] > 0) || !(cfg_.j_max[j] > 0) || !(cfg_.tau_rate_max[j] > 0))
      throw std::invalid_argument("controller config: a_max, j_max and tau_rate_max must be positive");
  for (double b : {cfg_.tool_v_max, cfg_.tool_a_max, cfg_.tool_j_max, cfg_.tool_w_max, cfg_.tool_alpha_max,
                   cfg_.tool_rot_j_max, cfg_.speed_governor_s})
    if (!(b > 0) || !std::isfinite(b))
      throw std::invalid_argument("controller config: tool bounds and speed_governor_s must be positive and finite");
  if (cfg_.estimator.meas_std.size() == 0) cfg_.estimator.meas_std = VecN::Constant(n_, 1e-4);
  est_ = VelocityEstimator(n_, cfg_.dt, cfg_.estimator);
  law_cmd_ = cfg_.law;
  q_hold_ = integral_ = tau_user_ = q_des_ = qd_des_ = qdd_des_ = qd_des_prev_ = zeros;
  tmp_ = tmp2_ = tau_ff_ = e_ = ed_ = zeros;
  imp_q0_ = imp_k_ = imp_d_ = zeros;
  tau_prev_ = stop_q0_ = stop_v0_ = h_ = qdd_ = zeros;
  a_move_ = cfg_.a_max;
  if (!(cfg_.obstacle_margin >= 0) || !std::isfinite(cfg_.obstacle_margin))
    throw std::invalid_argument("controller config: obstacle_margin must be >= 0 and finite");
  if (cfg_.obstacles.size() > size_t(kMaxObstacles))
    throw std::invalid_argument("controller config: more than " + std::to_string(kMaxObstacles) + " obstacles");
  for (const auto& o : cfg_.obstacles)
    if (const char* why = obstacle_problem(o))
      throw std::invalid_argument("controller config: obstacle '" + o.name + "' " + why);
  placed_ = resolve_capsules(model_, cfg_.capsules);
  // Any point of a capsule lies within reach_ of every joint's axis: the sum
  // of the joint placements along the chain plus the farthest capsule point
  // from its link's joint. So a joint travel Σ|Δq| moves no point by more
  // than reach_ · Σ|Δq| (the planned path's step between checks).
  reach_ += chain_reach(model_);
  double local = 0;
  for (size_t c = 0; c < cfg_.capsules.size(); ++c) {
    const auto& cap = cfg_.capsules[c];
    local = std::max(local, frame_offset(model_, placed_.frames[c]) + std::max(cap.a.norm(), cap.b.norm()) +
                                cap.radius);
  }
  reach_ += local;
  resize_pairs();
  q_rest_ = brake_ = zeros;
  M_ = MatN::Zero(n_, n_);
  ldlt_ = Eigen::LDLT<MatN>(n_);
  out_.q = out_.qd = out_.q_des = out_.qd_des = out_.qdd_des = out_.tau = zeros;
}

bool Controller::finite(const VecN& v) const { return v.allFinite(); }

Status Controller::refuse(const char* why) {
  // A refused command never moves the arm: it comes to rest from what it
  // was doing (stop()), whatever the command asked.
  if (primed_) stop();
  return {false, why};
}

Status Controller::refuse_bound(const char* what, int joint, double value, double bound, const char* unit) {
  if (joint >= 0) std::snprintf(why_, sizeof why_, "%s J%d %g above its limit %g %s", what, joint + 1, value, bound, unit);
  else std::snprintf(why_, sizeof why_, "%s %g above its limit %g %s", what, value, bound, unit);
  return refuse(why_);
}

bool Controller::streaming() const {
  return mode_ == Mode::kTorque || mode_ == Mode::kGravity || mode_ == Mode::kJointImpedance ||
         mode_ == Mode::kImpedance;
}

void Controller::resize_pairs() {
  const size_t n = cfg_.capsules.size() * (cfg_.obstacles.size() + 1);
  d_now_.assign(n, kInf);
  d_start_.assign(n, kInf);
  d_stream_.assign(n, kInf);
}

int Controller::clearance_violation(const VecN& q, const std::vector<double>* floor, double& slack) {
  slack = kInf;
  if (cfg_.capsules.empty()) return -1;
  place_capsules(model_, data_, cfg_.capsules, q, placed_);
  pair_distances(cfg_.capsules, placed_, cfg_.obstacles, cfg_.table_guard, cfg_.table_z, d_now_.data());
  int first = -1;
  for (size_t i = 0; i < d_now_.size(); ++i) {
    const double limit = floor ? std::min(cfg_.obstacle_margin, (*floor)[i]) : cfg_.obstacle_margin;
    const double s = d_now_[i] - limit;
    slack = std::min(slack, std::max(s, 0.0));
    if (s < -kDistanceTolerance && first < 0) first = int(i);
  }
  return first;
}

void Controller::pair_distances_at(const VecN& q, std::vector<double>& out) {
  double slack;
  clearance_violation(q, nullptr, slack);
  out = d_now_;
}

Status Controller::refuse_clearance(const char* what, int pair) {
  format_clearance(what, pair);
  return refuse(why_);
}

void Controller::format_clearance(const char* what, int pair) {
  const size_t stride = cfg_.obstacles.size() + 1;
  const size_t c = size_t(pair) / stride, o = size_t(pair) % stride;
  const char* other = o == cfg_.obstacles.size() ? "the table" : cfg_.obstacles[o].name.c_str();
  std::snprintf(why_, sizeof why_, "%s: %s would come to %.3f m from %s (clearance %g m)", what,
                cfg_.capsules[c].link.c_str(), d_now_[size_t(pair)], other, cfg_.obstacle_margin);
}

double Controller::clearance(const VecN& q) {
  if (q.size() != n_ || !q.allFinite()) return NAN;
  double slack;
  clearance_violation(q, nullptr, slack);
  double d = kInf;
  for (double x : d_now_) d = std::min(d, x);
  return d;
}

Status Controller::set_obstacles(const std::vector<Obstacle>& obstacles) {
  if (primed_ && (streaming() || stopping() || !trajectory_done()))
    return {false, "obstacles: the arm must hold at rest while its obstacles change (hold first)"};
  if (obstacles.size() > size_t(kMaxObstacles)) {
    std::snprintf(why_, sizeof why_, "obstacles: %zu boxes, at most %d", obstacles.size(), kMaxObstacles);
    return {false, why_};
  }
  for (const auto& o : obstacles)
    if (const char* why = obstacle_problem(o)) {
      std::snprintf(why_, sizeof why_, "obstacles: '%s' %s", o.name.c_str(), why);
      return {false, why_};
    }
  cfg_.obstacles = obstacles;
  resize_pairs();
  return {};
}

// Where a stream would come to rest if stopped now (stop(): from the measured
// state at a_max, one tick from now), checked against the clearance: true,
// with the reason in why_, when that rest point comes closer to an obstacle
// than the margin allows.
// A stream's floor is each pair's distance where the stream began (or the
// margin): re-measured every tick, a slow stream could creep through it.
void Controller::begin_stream() {
  if (cfg_.capsules.empty() || streaming()) return;  // a stream already running keeps its floor
  pair_distances_at(out_.q, d_stream_);
}

bool Controller::stream_near_obstacle(const VecN& q, const VecN& v) {
  double slack;
  clearance_violation(q, nullptr, slack);
  // the floor: the smaller of where the stream began and where it is, so a
  // pair inside the margin may still move apart
  for (size_t i = 0; i < d_now_.size(); ++i) d_start_[i] = std::min(d_now_[i], d_stream_[i]);
  // The deceleration each joint can be given: a share of its torque headroom
  // over gravity and velocity terms, through its own inertia (a_max can be
  // more than a reaching arm's torque gives: J1 reaching out manages about
  // 20 rad/s² of its 40). The rest of the headroom is for the coupling of
  // the joints and the hold's tracking. (M_, h_: this tick's, see tick().)
  double T = 0;
  for (int j = 0; j < n_; ++j) {
    const double a = kBrakeShare * (model_.tau_max[j] - std::abs(h_[j])) / M_(j, j);
    brake_[j] = std::clamp(a, 0.1 * cfg_.a_max[j], cfg_.a_max[j]);
    T = std::max(T, std::abs(v[j]) / brake_[j]);
  }
  q_rest_ = q + (0.5 * T + kBrakeLagTicks * cfg_.dt) * v;
  const int k = clearance_violation(q_rest_, &d_start_, slack);
  if (k < 0) return false;
  format_clearance("stream stopped", k);
  return true;
}

void Controller::stop() { stop_with(nullptr); }

void Controller::stop_with(const VecN* brake) {
  if (mode_ == Mode::kHold) return;  // holding, or already coming to rest
  const bool planned = mode_ == Mode::kJoint || mode_ == Mode::kCartesian;
  // a planned move: from its reference (the arm tracks it); a stream: from
  // the arm's measured state, with no stale integral torque
  stop_q0_ = planned ? q_des_ : out_.q;
  stop_v0_ = planned ? qd_des_ : est_.velocity();
  const VecN& a = brake ? *brake : mode_ == Mode::kJoint ? a_move_ : cfg_.a_max;
  if (!planned) integral_.setZero();
  // one duration for every joint, so the arm stops along the tangent of its path
  double T = 0;
  for (int j = 0; j < n_; ++j) T = std::max(T, std::abs(stop_v0_[j]) / a[j]);
  enter_hold(stop_q0_ + 0.5 * T * stop_v0_);
  stop_T_ = T;
  t_stop_ = t_;
}

void Controller::enter_hold(const VecN& q) {
  q_hold_ = q.cwiseMax(model_.q_min).cwiseMin(model_.q_max);
  stop_T_ = 0;
  mode_ = Mode::kHold;
  law_cmd_ = cfg_.law == ControlLaw::kImpedance ? ControlLaw::kPidTorque : cfg_.law;
}

void Controller::latch(uint32_t fault, const VecN& q) {
  if (!(out_.faults & fault)) integral_.setZero();
  out_.faults |= fault;
  enter_hold(q);
}

void Controller::clear_faults() {
  out_.faults = 0;
  fault_why_[0] = '\0';
}

void Controller::reset(const VecN& q) {
  est_.reset(q);
  refused_run_ = 0;
  // a fresh start: the output reads the reset state, and the clock and
  // block count restart (a seeded episode repeats exactly)
  out_.q = out_.q_des = q;
  out_.qd.setZero();
  out_.qd_des.setZero();
  out_.qdd_des.setZero();
  out_.tau.setZero();
  tau_prev_.setZero();
  out_.block = 0;
  block_ = 0;
  t_ = t_move_ = t_stop_ = 0;
  stop_T_ = 0;
  q_des_ = q;
  qd_des_.setZero();
  qdd_des_.setZero();
  qd_des_prev_.setZero();
  integral_.setZero();
  enter_hold(q);
  primed_ = true;
}

const VecN& Controller::rest_target() const {
  switch (mode_) {
    case Mode::kJoint: return joint_traj_.final_target();
    case Mode::kHold: return q_hold_;
    default: return q_des_;
  }
}

bool Controller::trajectory_done() const {
  switch (mode_) {
    case Mode::kJoint: return t_ - t_move_ >= joint_traj_.duration();
    case Mode::kCartesian:
    case Mode::kImpedance: return t_ - t_move_ >= cart_path_.duration();
    default: return true;
  }
}

bool Controller::tool_above_table(const VecN& q) {
  if (!cfg_.table_guard) return true;
  tool_kinematics(model_, data_, q, p_, R_, false);
  return p_.z() >= cfg_.table_z + cfg_.table_margin;
}

Status Controller::move_joints(const VecN* targets, int count, const VecN& v_max, const VecN& a_max, bool blend) {
  if (!primed_) return {false, "no measured position yet: tick once (or reset) before commanding"};
  if (count < 1 || count > kMaxViaPoints) return refuse("joint move: 1 to 16 targets");
  if (v_max.size() != n_ || a_max.size() != n_) return refuse("joint move: v and a need one entry per joint");
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  for (int j = 0; j < n_; ++j) {
    if (!std::isfinite(v_max[j]) || !std::isfinite(a_max[j])) return refuse("joint move: v or a is not finite");
    if (v_max[j] <= 0 || a_max[j] <= 0) return refuse("joint move: velocity and acceleration limits must be positive");
    if (v_max[j] > model_.v_max[j]) return refuse_bound("joint move: velocity of", j, v_max[j], model_.v_max[j], "rad/s");
    if (a_max[j] > cfg_.a_max[j]) return refuse_bound("joint move: acceleration of", j, a_max[j], cfg_.a_max[j], "rad/s²");
  }
  for (int k = 0; k < count; ++k) {
    if (targets[k].size() != n_) return refuse("joint move: a target has the wrong number of joints");
    if (!finite(targets[k])) return refuse("joint move: target is NaN or infinite");
    for (int j = 0; j < n_; ++j)
      if (targets[k][j] < model_.q_min[j] || targets[k][j] > model_.q_max[j])
        return refuse("joint move: target outside the joint limits");
  }
  if (Status m = begin_planned("joint move"); !m.ok) return m;
  // A move given while a joint move runs continues it (JointTrajectory::extend):
  // the reference's velocity and acceleration never jump, and the new move
  // starts as the running one decelerates (blend), superposed with it within
  // the larger of the two moves' speeds and the sum of their accelerations
  // (a joint that reverses takes both; never past a_max), or when it arrives.
  JointTrajectory traj;
  if (mode_ == Mode::kJoint && !trajectory_done()) {
    traj = joint_traj_;
    if (!traj.extend(t_ - t_move_, targets, count, v_max, a_max, cfg_.j_max, blend, cfg_.a_max))
      return refuse("joint move: more segments than a continued move holds");  // (unreachable: kMaxSegments)
  } else {
    traj.start(q_des_, targets, count, v_max, a_max, cfg_.j_max, blend);
  }
  VecN v_path, a_path;  // the path's per-joint limits: a continued move's include the running one's
  traj.limits(v_path, a_path);
  // the planned path (straight in joint space per segment) is checked before
  // it starts: the tool stays above the table, and neither the elbow nor the
  // tool reaches the safety module's fault speed VL2 (a plan that would trip
  // it is no plan). One sample per 5 mrad of the largest joint's travel (the
  // tool, at most about 1.2 m from the shoulder, moves < 6 mm between
  // samples; the table margin is 20 mm), at least the end points, at most 64
  // intervals.
  // (Travel along the whole path from here: a continued one still runs its earlier segments.)
  const double travel = traj.travel_from(0.0);
  const int samples = std::clamp(int(std::ceil(travel / 0.005)), 1, 64);
  VecN q, qd, qdd;
  const double T = traj.duration();
  for (int i = 0; i <= samples; ++i) {
    traj.sample(T * i / samples, q, qd, qdd);
    if (!tool_above_table(q)) return refuse("joint move: the path takes the tool below the table plane");
    double v_elbow = 0, v_tool = 0;
    point_speeds(model_, data_, q, qd, p_, v_elbow, v_tool);
    if (std::max(v_elbow, v_tool) > cfg_.vl2)
      return refuse_bound("joint move: the path takes the elbow or tool to", -1, std::max(v_elbow, v_tool), cfg_.vl2,
                          "m/s (VL2)");
  }
  // Object avoidance: conservative advancement along the path. With slack s
  // (m) to the nearest pair's limit, no point of the arm can use it up before
  // the joints travel s / reach_ (Σ|Δq|), i.e. for s / (reach_ Σ v) seconds.
  if (!cfg_.capsules.empty()) {
    pair_distances_at(q_des_, d_start_);
    double slack;
    const double vsum = v_path.sum();
    int checks = 0;
    for (double t = 0;;) {
      traj.sample(t, q, qd, qdd);
      if (const int k = clearance_violation(q, &d_start_, slack); k >= 0) return refuse_clearance("joint move", k);
      if (t >= T) break;
      if (++checks > kMaxClearanceChecks)
        return refuse("joint move: the path runs too close to an obstacle for too long to be checked");
      t = std::min(T, t + std::max(slack / reach_, kMinCheckTravel) / vsum);
    }
  }
  joint_traj_ = traj;
  a_move_ = a_path;
  t_move_ = t_;
  mode_ = Mode::kJoint;
  law_cmd_ = cfg_.law == ControlLaw::kImpedance ? ControlLaw::kPidTorque : cfg_.law;
  return {};
}

Status Controller::move_cartesian(const Vec3& position, const Vec3& axis_angle, int axis, double v_lin, double a_lin,
                                  double v_rot, double a_rot) {
  if (!primed_) return {false, "no measured position yet: tick once (or reset) before commanding"};
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  if (!position.allFinite() || !axis_angle.allFinite()) return refuse("Cartesian move: target is NaN or infinite");
  for (double x : {v_lin, a_lin, v_rot, a_rot}) {
    if (!std::isfinite(x)) return refuse("Cartesian move: v or a is not finite");
    if (x <= 0) return refuse("Cartesian move: velocity and acceleration must be positive");
  }
  if (Status b = check_tool_bounds("Cartesian move", v_lin, a_lin, v_rot, a_rot); !b.ok) return b;
  if (axis < -1 || axis > 2) return refuse("Cartesian move: position axis must be 0 (x), 1 (y), 2 (z) or -1 (all)");
  if (axis == -1 && n_ < 6) return refuse("Cartesian move: an arm with fewer than 6 joints controls one position axis");
  if (axis_angle.norm() > M_PI + 1e-9) return refuse("Cartesian move: axis-angle magnitude above pi");
  if (Status m = begin_planned("Cartesian move"); !m.ok) return m;
  tool_kinematics(model_, data_, q_des_, p_, R_, false);
  Vec3 target = p_;
  if (axis < 0) target = position; else target[axis] = position[axis];
  if (cfg_.table_guard && target.z() < cfg_.table_z + cfg_.table_margin)
    return refuse("Cartesian move: target below the table plane");
  if (target.norm() > 1.2) return refuse("Cartesian move: target out of reach");
  cart_path_.start(p_, Quat(R_), target, Quat(from_axis_angle(axis_angle)), v_lin, a_lin, cfg_.tool_j_max, v_rot, a_rot,
                   cfg_.tool_rot_j_max);
  cart_axis_ = axis;
  if (!cfg_.capsules.empty()) {
    if (Status c = preview_cartesian("Cartesian move"); !c.ok) return c;
  }
  t_move_ = t_;
  mode_ = Mode::kCartesian;
  law_cmd_ = cfg_.law == ControlLaw::kImpedance ? ControlLaw::kPidTorque : cfg_.law;
  return {};
}

Status Controller::move_impedance(const Vec3& position, const Vec3& axis_angle, double v_lin, double a_lin,
                                  double v_rot, double a_rot) {
  if (!primed_) return {false, "no measured position yet: tick once (or reset) before commanding"};
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  if (!position.allFinite() || !axis_angle.allFinite()) return refuse("impedance move: target is NaN or infinite");
  for (double x : {v_lin, a_lin, v_rot, a_rot})
    if (!std::isfinite(x) || x <= 0) return refuse("impedance move: velocity and acceleration must be positive");
  if (Status b = check_tool_bounds("impedance move", v_lin, a_lin, v_rot, a_rot); !b.ok) return b;
  if (cfg_.table_guard && position.z() < cfg_.table_z + cfg_.table_margin)
    return refuse("impedance move: target below the table plane");
  if (position.norm() > 1.2) return refuse("impedance move: target out of reach");
  tool_kinematics(model_, data_, out_.q, p_, R_, false);
  cart_path_.start(p_, Quat(R_), position, Quat(from_axis_angle(axis_angle)), v_lin, a_lin, cfg_.tool_j_max, v_rot,
                   a_rot, cfg_.tool_rot_j_max);
  q_des_ = out_.q;
  t_move_ = t_;
  begin_stream();
  mode_ = Mode::kImpedance;
  law_cmd_ = ControlLaw::kImpedance;
  return {};
}

// The joint path of a Cartesian move is what CLIK makes of its line at each
// tick, a function of the reference alone: run it ahead (as the ticks will)
// and check its clearance, conservatively advancing by the joints' travel.
Status Controller::preview_cartesian(const char* what) {
  const double T = cart_path_.duration();
  if (T / cfg_.dt > kMaxPreviewTicks)
    return refuse("Cartesian move: too long to be checked (more than 5000 ticks, 10 s at 500 Hz); split it");
  preview_q_ = q_des_;
  preview_qd_ = qd_des_;
  const uint32_t warnings = out_.warnings;
  pair_distances_at(q_des_, d_start_);
  double slack;
  double travel = 0, next = 0;
  int bad = -1;
  for (int k = 1;; ++k) {
    const double t = k * cfg_.dt;
    cartesian_reference(t);
    travel += qd_des_.cwiseAbs().sum() * cfg_.dt;
    // past T the path stands still but CLIK still closes its error: on
    // until the reference settles (at most 0.5 s more)
    const bool last = t >= T && (qd_des_.cwiseAbs().sum() * cfg_.dt < 1e-6 || t >= T + 0.5);
    if (travel >= next || last) {
      if ((bad = clearance_violation(q_des_, &d_start_, slack)) >= 0) break;
      next = travel + std::max(slack / reach_, kMinCheckTravel);
    }
    if (last) break;
  }
  q_des_ = preview_q_;
  qd_des_ = preview_qd_;
  out_.warnings = warnings;
  if (bad >= 0) return refuse_clearance(what, bad);
  return {};
}

Status Controller::check_tool_bounds(const char* what, double v_lin, double a_lin, double v_rot, double a_rot) {
  std::snprintf(why_, sizeof why_, "%s:", what);
  const size_t k = std::strlen(why_);
  char* w = why_ + k;
  const size_t room = sizeof why_ - k;
  if (v_lin > cfg_.tool_v_max) std::snprintf(w, room, " tool speed %g above its limit %g m/s", v_lin, cfg_.tool_v_max);
  else if (a_lin > cfg_.tool_a_max) std::snprintf(w, room, " tool acceleration %g above its limit %g m/s²", a_lin, cfg_.tool_a_max);
  else if (v_rot > cfg_.tool_w_max) std::snprintf(w, room, " rotation speed %g above its limit %g rad/s", v_rot, cfg_.tool_w_max);
  else if (a_rot > cfg_.tool_alpha_max)
    std::snprintf(w, room, " rotation acceleration %g above its limit %g rad/s²", a_rot, cfg_.tool_alpha_max);
  else return {};
  return refuse(why_);
}

// A planned move starts from the reference, or after a stream from where the
// arm is (a stream's reference is no path: an impedance's equilibrium), with
// no stale integral. Its profile starts at rest (App. A.2), so after a stream
// or in a hold (a stop's ramp, or a fault latched while the arm moved) the
// move is refused (the refusal stops the arm) until the arm is nearly still.
// A later refusal of the same move stops a stream's arm from the same
// measured state, so handing over first changes nothing then.
Status Controller::begin_planned(const char* what) {
  if (mode_ == Mode::kJoint || mode_ == Mode::kCartesian) return {};  // a move follows a move's reference
  const VecN& v = est_.velocity();
  for (int j = 0; j < n_; ++j)
    if (std::abs(v[j]) > kAtRestFraction * model_.v_max[j]) {
      std::snprintf(why_, sizeof why_, "%s: J%d still moves at %.3g rad/s (a move starts at rest, below %.3g): "
                    "hold first", what, j + 1, std::abs(v[j]), kAtRestFraction * model_.v_max[j]);
      return refuse(why_);
    }
  if (!streaming()) return {};
  q_des_ = out_.q;
  integral_.setZero();
  return {};
}

Status Controller::hold() {
  if (!primed_) return {false, "no measured position yet"};
  stop();
  return {};
}

Status Controller::gravity_mode() {
  if (!primed_) return {false, "no measured position yet"};
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  begin_stream();
  mode_ = Mode::kGravity;
  return {};
}

Status Controller::set_torque(const VecN& tau) {
  if (!primed_) return {false, "no measured position yet"};
  if (tau.size() != n_ || !finite(tau)) return refuse("torque command: wrong size, NaN or infinite");
  for (int j = 0; j < n_; ++j)
    if (std::abs(tau[j]) > model_.tau_max[j]) return refuse("torque command: above the joint's torque limit");
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  tau_user_ = tau;
  begin_stream();
  mode_ = Mode::kTorque;
  return {};
}

Status Controller::set_joint_impedance(const VecN& q0, const VecN& K, const VecN& D) {
  if (!primed_) return {false, "no measured position yet"};
  if (q0.size() != n_ || K.size() != n_ || D.size() != n_)
    return refuse("joint impedance: q0, K and D need one entry per joint");
  if (!finite(q0) || !finite(K) || !finite(D)) return refuse("joint impedance: q0, K or D is NaN or infinite");
  if (out_.faults) return refuse("a fault is latched: clear_faults() first");
  for (int j = 0; j < n_; ++j) {
    if (K[j] < 0 || D[j] < 0) return refuse("joint impedance: stiffness and damping must be >= 0");
    if (K[j] > cfg_.kp_max[j]) return refuse("joint impedance: stiffness above the configured maximum (kp_max)");
    if (D[j] > cfg_.kd_max[j]) return refuse("joint impedance: damping above the configured maximum (kd_max)");
    if (q0[j] < model_.q_min[j] || q0[j] > model_.q_max[j])
      return refuse("joint impedance: q0 outside the joint limits");
  }
  if (!tool_above_table(q0)) return refuse("joint impedance: q0 puts the tool below the table plane");
  if (!cfg_.capsules.empty()) {
    pair_distances_at(out_.q, d_start_);
    double slack;
    if (const int k = clearance_violation(q0, &d_start_, slack); k >= 0) return refuse_clearance("joint impedance: q0", k);
  }
  imp_q0_ = q0;
  imp_k_ = K;
  imp_d_ = D;
  begin_stream();
  mode_ = Mode::kJointImpedance;
  return {};
}

Status Controller::set_gains(const VecN& kp, const VecN& ki, const VecN& kd) {
  if (kp.size() != n_ || ki.size() != n_ || kd.size() != n_)
    return {false, "gains: kp, ki and kd need one entry per joint"};
  if (!finite(kp) || !finite(ki) || !finite(kd)) return {false, "gains: a gain is NaN or infinite"};
  for (int j = 0; j < n_; ++j) {
    if (kp[j] < 0 || ki[j] < 0 || kd[j] < 0) return {false, "gains: a gain is negative"};
    if (kp[j] > cfg_.kp_max[j] || ki[j] > cfg_.ki_max[j] || kd[j] > cfg_.kd_max[j])
      return {false, "gains: a gain is above its configured maximum"};
  }
  // a refused gain set leaves the arm as it was (unlike a refused motion
  // command, it does not change what the arm is doing)
  cfg_.kp = kp;
  cfg_.ki = ki;
  cfg_.kd = kd;
  return {};
}

Status Controller::set_law(ControlLaw law) {
  if (law != ControlLaw::kPidTorque && law != ControlLaw::kComputedTorque && law != ControlLaw::kImpedance)
    return {false, "unknown control law"};
  cfg_.law = law;
  if (mode_ != Mode::kImpedance) law_cmd_ = law == ControlLaw::kImpedance ? ControlLaw::kPidTorque : law;
  return {};
}

// Eq. 2.15 shaped as Fig. 2.2 / §2.1.3: zero in the dead zone, a linear blend
// up to `blend`, then fc·sgn(v) + fv·v.
void Controller::friction(const VecN& v, VecN& out) const {
  const double dz = cfg_.friction_dead_zone, bl = cfg_.friction_blend;
  for (int j = 0; j < n_; ++j) {
    const double s = std::abs(v[j]);
    const double full = cfg_.fc[j] + cfg_.fv[j] * std::max(s, bl);
    double mag = 0;
    if (s >= bl) mag = cfg_.fc[j] + cfg_.fv[j] * s;
    else if (s > dz) mag = full * (s - dz) / (bl - dz);
    out[j] = v[j] >= 0 ? mag : -mag;
  }
}

// Cartesian reference (§2.3.3) with closed-loop inverse kinematics on the
// desired joint path: ν = ν_d + K·e(pose_d, FK(q_des)), q̇_des = DLS(J_sel) ν_sel,
// q_des += q̇_des Δt (eq. 2.29).
void Controller::cartesian_reference(double t) {
  Quat r_d;
  cart_path_.sample(t, p_d_, r_d, v_d_, w_d_);
  r_d_ = r_d;
  tool_kinematics(model_, data_, q_des_, p_, R_, true);
  Vec6 nu;
  nu.head<3>() = v_d_ + cfg_.clik_gain * (p_d_ - p_);
  nu.tail<3>() = w_d_ + cfg_.clik_gain * orientation_error(r_d, Quat(R_));
  // rows: the selected position axis (or all three) and the three orientations
  int rows[6];
  int m = 0;
  if (cart_axis_ < 0) { rows[m++] = 0; rows[m++] = 1; rows[m++] = 2; }
  else rows[m++] = cart_axis_;
  rows[m++] = 3; rows[m++] = 4; rows[m++] = 5;
  Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, kMaxDof> A(m, n_);
  Vec6 b = Vec6::Zero();
  for (int i = 0; i < m; ++i) { A.row(i) = data_.J.row(rows[i]); b[i] = nu[rows[i]]; }
  Mat66 AAt = Mat66::Identity();
  AAt.topLeftCorner(m, m).noalias() = A * A.transpose();
  Eigen::LDLT<Mat66> ldlt(AAt);
  double det = 1;
  for (int i = 0; i < m; ++i) det *= ldlt.vectorD()[i];
  const double w = std::sqrt(std::max(det, 0.0));
  double lambda2 = 0;
  if (w < cfg_.dls_threshold) {
    const double f = 1.0 - w / cfg_.dls_threshold;
    lambda2 = cfg_.dls_lambda * cfg_.dls_lambda * f * f;
    out_.warnings |= kWarnSingular;
  }
  AAt.topLeftCorner(m, m).diagonal().array() += lambda2;
  ldlt.compute(AAt);
  const Vec6 y = ldlt.solve(b);
  qd_des_.noalias() = A.transpose() * y.head(m);
  // within the joints' speed limits by construction: near a singularity the
  // damped solution may still ask for more; scaling the whole vector keeps
  // its direction (the path), and CLIK makes up the lag
  double over = 1.0;
  for (int j = 0; j < n_; ++j) over = std::max(over, std::abs(qd_des_[j]) / model_.v_max[j]);
  if (over > 1.0) qd_des_ /= over;
  q_des_ += qd_des_ * cfg_.dt;
  q_des_ = q_des_.cwiseMax(model_.q_min).cwiseMin(model_.q_max);
  // the thesis's 4-value wdes/wddes: selected position + orientation axis-angle
  out_.w_des.head<3>() = p_d_;
  out_.w_des.tail<3>() = axis_angle(r_d.toRotationMatrix());
  out_.wd_des.head<3>() = v_d_;
  out_.wd_des.tail<3>() = w_d_;
}

// The torque a streaming mode asks is the host's; the motion it would give is
// bounded here, so every accepted stream stays within the arm's limits: with
// h = C(q, q̇) q̇ + G(q), the acceleration q̈ = M⁻¹(τ − h) is clamped per joint
// to ±a_max and to (±v_max − q̇)/T_g (a speed past its limit decays with
// T_g), and τ = M q̈ + h gives the clamped acceleration back. Friction, which
// the model leaves out, only slows the arm further.
void Controller::govern_streaming_torque(const VecN& q, const VecN& v, VecN& tau) {
  ldlt_.compute(M_);  // M_, h_: this tick's, see tick()
  qdd_ = ldlt_.solve(tau - h_);
  bool clamped = false;
  const double Tg = cfg_.speed_governor_s;
  for (int j = 0; j < n_; ++j) {
    // the barrier sits two ticks of full acceleration below v_max: the
    // velocity estimate and the torque each lag the arm by about a tick
    const double vl = std::max(0.5 * model_.v_max[j], model_.v_max[j] - 2.0 * cfg_.a_max[j] * cfg_.dt);
    // and towards a joint limit no faster than the arm can stop before it,
    // v² ≤ 2 (a_max/2) d (half: a reaching arm may not manage all of a_max)
    const double up = std::sqrt(cfg_.a_max[j] * std::max(model_.q_max[j] - q[j], 0.0));
    const double down = std::sqrt(cfg_.a_max[j] * std::max(q[j] - model_.q_min[j], 0.0));
    const double hi = std::min(cfg_.a_max[j], (std::min(vl, up) - v[j]) / Tg);
    const double lo = std::max(-cfg_.a_max[j], (-std::min(vl, down) - v[j]) / Tg);
    const double a = std::clamp(std::min(std::max(qdd_[j], lo), hi), -cfg_.a_max[j], cfg_.a_max[j]);
    if (a != qdd_[j]) {
      qdd_[j] = a;
      clamped = true;
    }
  }
  if (clamped) tau.noalias() = M_ * qdd_ + h_;
}

double Controller::encoder_jump_bound(int j, double elapsed_s) const {
  const double dt = std::isfinite(elapsed_s) ? std::max(elapsed_s, cfg_.dt) : cfg_.dt;
  return cfg_.encoder_jump_factor * model_.v_max[j] * dt;
}

int Controller::implausible_joint(const VecN& q, double elapsed_s) const {
  if (!primed_ || q.size() != n_) return -1;
  for (int j = 0; j < n_; ++j)
    if (std::abs(q[j] - out_.q[j]) > encoder_jump_bound(j, elapsed_s)) return j;
  return -1;
}

const VecN& Controller::tick_after_gap(const VecN& q, double elapsed_s) {
  gap_ = true;
  gap_elapsed_ = std::isfinite(elapsed_s) && elapsed_s > 0 ? elapsed_s : 0.0;
  const VecN& tau = tick(q);
  gap_ = false;
  gap_elapsed_ = 0;
  return tau;
}

const VecN& Controller::tick(const VecN& q) {
  out_.warnings = 0;
  ++block_;
  t_ += cfg_.dt;
  bool good = q.size() == n_ && finite(q);
  if (!primed_) {
    if (!good) {  // nothing to hold yet: no torque
      out_.tau.setZero();
      out_.faults |= kFaultBadMeasurement;
      return out_.tau;
    }
    reset(q);
  }
  // after a gap the interval is unknown here: the host checked it (implausible_joint)
  const int jumped = good && !gap_ ? implausible_joint(q, cfg_.dt) : -1;
  if (good && jumped < 0) {
    out_.q = q;
    // differenced over the time since the last accepted sample: the host's
    // after a gap, (refused + 1) ticks after refused samples; unknown: rebase
    if (gap_) {
      if (gap_elapsed_ > 0) est_.update(q, gap_elapsed_);
      else est_.rebase(q);
    } else if (refused_run_ > 0) {
      est_.update(q, (refused_run_ + 1) * cfg_.dt);
    } else {
      est_.update(q);
    }
    refused_run_ = 0;
  } else {
    ++refused_run_;  // samples refused since the last accepted one
    if (!(out_.faults & kFaultBadMeasurement)) {
      if (jumped >= 0)
        std::snprintf(fault_why_, sizeof fault_why_, "bad measurement: J%d moved %.4f rad in one tick, at most %.4f "
                      "is physical", jumped + 1, q[jumped] - out_.q[jumped], encoder_jump_bound(jumped, cfg_.dt));
      else
        std::snprintf(fault_why_, sizeof fault_why_, "bad measurement: a joint position is not finite");
    }
    latch(kFaultBadMeasurement, q_des_);  // keep the last good measurement
  }
  const VecN& qm = out_.q;
  const VecN& v = est_.velocity();
  out_.qd = v;

  // ---- safety checks on the measurement (before computing a command) ----
  bool over = false;
  int fast_joint = -1;
  for (int j = 0; j < n_; ++j) {
    if (qm[j] < model_.q_min[j] - cfg_.limit_margin || qm[j] > model_.q_max[j] + cfg_.limit_margin) {
      if (!(out_.faults & kFaultJointLimit))
        std::snprintf(fault_why_, sizeof fault_why_, "joint limit: J%d at %.4f rad, outside [%.4f, %.4f]", j + 1,
                      qm[j], model_.q_min[j], model_.q_max[j]);
      latch(kFaultJointLimit, qm);
      break;
    }
    if (std::abs(v[j]) > cfg_.joint_speed_factor * model_.v_max[j]) {
      over = true;
      if (fast_joint < 0) fast_joint = j;
    }
  }
  double v_elbow = 0, v_tool = 0;
  point_speeds(model_, data_, qm, v, p_, v_elbow, v_tool);
  const double vmax_pt = std::max(v_elbow, v_tool);
  if (vmax_pt > cfg_.vl2) over = true;
  else if (vmax_pt > cfg_.vl1) out_.warnings |= kWarnVelocity;
  // a speed fault needs `speed_fault_ticks` consecutive samples: one noisy
  // encoder difference is not an arm moving too fast
  over_speed_ = over ? over_speed_ + 1 : 0;
  if (over_speed_ >= cfg_.speed_fault_ticks) {
    if (!(out_.faults & kFaultVelocity)) {
      if (fast_joint >= 0)
        std::snprintf(fault_why_, sizeof fault_why_, "velocity: J%d at %.3f rad/s for %d ticks, limit %.3f",
                      fast_joint + 1, v[fast_joint], over_speed_, cfg_.joint_speed_factor * model_.v_max[fast_joint]);
      else
        std::snprintf(fault_why_, sizeof fault_why_, "velocity: %s at %.3f m/s for %d ticks, above VL2 %.3f",
                      v_tool >= v_elbow ? "tool" : "elbow", vmax_pt, over_speed_, cfg_.vl2);
    }
    latch(kFaultVelocity, qm);
  }
  if (cfg_.table_guard && p_.z() < cfg_.table_z + 0.5 * cfg_.table_margin && !(out_.faults & kFaultTable)) {
    std::snprintf(fault_why_, sizeof fault_why_, "table: the tool at z = %.4f m, the table's guard at %.4f m",
                  p_.z(), cfg_.table_z + 0.5 * cfg_.table_margin);
    latch(kFaultTable, qm);
  }

  // ---- a stream's arm model at this tick, for its obstacle stop and its governor ----
  // M(q) and h = C(q, q̇) q̇ + G(q), computed once
  if (streaming()) {
    mass_matrix(model_, data_, qm, M_);
    nonlinear_effects(model_, data_, qm, v, h_);
  }

  // ---- object avoidance of a stream: stop before the rest point comes too close ----
  if (streaming() && !cfg_.capsules.empty() && stream_near_obstacle(qm, v)) {
    ++obstacle_stops_;
    out_.warnings |= kWarnObstacle;
    stop_with(&brake_);
  }

  // ---- reference for this tick ----
  const double tm = t_ - t_move_;
  out_.w_des.setConstant(NAN);
  out_.wd_des.setConstant(NAN);
  switch (mode_) {
    case Mode::kJoint:
      joint_traj_.sample(tm, q_des_, qd_des_, qdd_des_);
      break;
    case Mode::kCartesian:
      cartesian_reference(tm);
      // p_ is FK(q_des) of this tick, before the integration step: one tick
      // (a few mm at most) behind, well inside the table margin
      if (cfg_.table_guard && p_.z() < cfg_.table_z + cfg_.table_margin) {
        if (!(out_.faults & kFaultTrajectory))
          std::snprintf(fault_why_, sizeof fault_why_, "trajectory: the Cartesian path's tool at z = %.4f m, within "
                        "the table's margin %.4f m", p_.z(), cfg_.table_z + cfg_.table_margin);
        latch(kFaultTrajectory, qm);
      }
      // q̈_des of the Cartesian path: differenced q̇_des, never across a gap
      // (a low-pass here lagged the inertial feed-forward enough to stop the
      // 7-DOF reach short of its goal)
      if (mode_ == Mode::kCartesian && !gap_) qdd_des_ = (qd_des_ - qd_des_prev_) / cfg_.dt;
      break;
    case Mode::kImpedance: {
      Quat r_d;
      cart_path_.sample(tm, p_d_, r_d, v_d_, w_d_);
      r_d_ = r_d;
      out_.w_des.head<3>() = p_d_;
      out_.w_des.tail<3>() = axis_angle(r_d.toRotationMatrix());
      out_.wd_des.head<3>() = v_d_;
      out_.wd_des.tail<3>() = w_d_;
      q_des_ = qm;
      qd_des_.setZero();
      qdd_des_.setZero();
      break;
    }
    case Mode::kJointImpedance:
      q_des_ = imp_q0_;
      qd_des_.setZero();
      qdd_des_.setZero();
      break;
    case Mode::kHold:
      if (stopping()) {  // the stop ramp of stop()
        const double s = t_ - t_stop_, T = stop_T_;
        q_des_ = (stop_q0_ + stop_v0_ * (s - 0.5 * s * s / T)).cwiseMax(model_.q_min).cwiseMin(model_.q_max);
        qd_des_ = stop_v0_ * (1.0 - s / T);
        qdd_des_ = -stop_v0_ / T;
      } else {
        q_des_ = q_hold_;
        qd_des_.setZero();
        qdd_des_.setZero();
      }
      break;
    case Mode::kGravity:
    case Mode::kTorque:
      q_des_ = qm;
      qd_des_.setZero();
      qdd_des_.setZero();
      break;
  }
  qd_des_prev_ = qd_des_;
  if (mode_ == Mode::kHold && !stopping()) q_des_ = q_hold_;  // a fault latched in this tick's reference

  // ---- path tolerance: a planned move or hold that a joint cannot follow ----
  // Once: the fault's hold stays where the arm was (re-latching it at each
  // crossing would let a load the hold cannot carry walk it down in steps).
  if (cfg_.tracking_tolerance > 0 && !(out_.faults & kFaultTracking) &&
      (mode_ == Mode::kJoint || mode_ == Mode::kCartesian || mode_ == Mode::kHold)) {
    for (int j = 0; j < n_; ++j) {
      if (std::abs(q_des_[j] - qm[j]) <= cfg_.tracking_tolerance) continue;
      std::snprintf(fault_why_, sizeof fault_why_, "tracking: J%d is %.4f rad from its reference, beyond %.4f "
                    "(blocked, or in a collision)", j + 1, qm[j] - q_des_[j], cfg_.tracking_tolerance);
      latch(kFaultTracking, qm);
      q_des_ = q_hold_;
      qd_des_.setZero();
      qdd_des_.setZero();
      break;
    }
  }

  // ---- disturbance rejection (feed-forward) ----
  // One RNEA gives every model term at once: RNEA(q, v, a) = M a + C v + G,
  // with v = q̇ when Coriolis compensation is on (else 0) and a = q̈_des when
  // the inertial feed-forward is on (else 0); gravity is removed when off.
  const bool use_rnea = law_cmd_ == ControlLaw::kComputedTorque && (mode_ == Mode::kJoint || mode_ == Mode::kCartesian ||
                                                                      mode_ == Mode::kHold);
  tau_ff_.setZero();
  if (!use_rnea) {
    const bool ff = cfg_.inertia_ff && (mode_ == Mode::kJoint || mode_ == Mode::kCartesian || stopping());
    if (cfg_.coriolis_comp || ff) {
      if (cfg_.coriolis_comp) tmp2_ = v; else tmp2_.setZero(n_);
      if (ff) tmp_ = qdd_des_; else tmp_.setZero(n_);
      inverse_dynamics(model_, data_, qm, tmp2_, tmp_, tau_ff_);
      if (!cfg_.gravity_comp) tau_ff_ -= gravity(model_, data_, qm, tmp_);
    } else if (cfg_.gravity_comp) {
      gravity(model_, data_, qm, tau_ff_);
    }
  }
  if (cfg_.friction_comp) {
    if (cfg_.friction_on_desired && (mode_ == Mode::kJoint || mode_ == Mode::kCartesian || stopping())) {
      // On the noise-free desired velocity the dead zone (there for the noisy
      // estimate, §2.1.3) is not needed: eq. 2.15 with a narrow smooth sign.
      for (int j = 0; j < n_; ++j)
        tmp_[j] = cfg_.fc[j] * std::tanh(qd_des_[j] / 0.01) + cfg_.fv[j] * qd_des_[j];
    } else {
      friction(v, tmp_);
    }
    tau_ff_ += tmp_;
  }

  // ---- control law ----
  VecN& tau = out_.tau;
  if (mode_ == Mode::kGravity) {
    tau = tau_ff_;
  } else if (mode_ == Mode::kTorque) {
    tau = tau_ff_ + tau_user_;
  } else if (mode_ == Mode::kJointImpedance) {
    // UDP mode 2: τ = G(q) + K (q0 − q) − D q̇ (G and the other enabled
    // feed-forward terms are in tau_ff_)
    for (int j = 0; j < n_; ++j) tau[j] = tau_ff_[j] + imp_k_[j] * (imp_q0_[j] - qm[j]) - imp_d_[j] * v[j];
  } else if (law_cmd_ == ControlLaw::kImpedance && mode_ == Mode::kImpedance) {
    // eq. 2.27: τ = Jᵀ (Kp e + Kd ė), e = pose error, ė = ν_d - J q̇
    tool_kinematics(model_, data_, qm, p_, R_, true);
    Vec6 e, ed;
    e.head<3>() = p_d_ - p_;
    e.tail<3>() = orientation_error(r_d_, Quat(R_));
    Vec6 nu_d;
    nu_d << v_d_, w_d_;
    ed = nu_d - data_.J * v;
    const Vec6 f = cfg_.imp_kp.cwiseProduct(e) + cfg_.imp_kd.cwiseProduct(ed);
    tau.noalias() = data_.J.transpose() * f;
    tau -= cfg_.imp_joint_damping * v;
    tau += tau_ff_;
  } else {
    // eqs. 2.25, 2.26: e = q - q_des, ė = q̇ - q̇_des
    e_ = qm - q_des_;
    ed_ = v - qd_des_;
    if (law_cmd_ == ControlLaw::kComputedTorque) {
      // Fig. 2.5: q̈_cmd = q̈_des - (Kp e + Kd ė + Ki Σe Δt); τ = RNEA(q, q̇, q̈_cmd)
      integral_ += cfg_.ki_acc.cwiseProduct(e_) * cfg_.dt;
      tmp_ = qdd_des_ - cfg_.kp_acc.cwiseProduct(e_) - cfg_.kd_acc.cwiseProduct(ed_) - integral_;
      tmp2_ = cfg_.coriolis_comp ? v : VecN::Zero(n_);
      inverse_dynamics(model_, data_, qm, tmp2_, tmp_, tau);
      if (!cfg_.gravity_comp) tau -= gravity(model_, data_, qm, tmp2_);
      tau += tau_ff_;
    } else {
      // eq. 2.24 with conditional integration (anti-windup): the integrator
      // only accumulates while the output is not saturated, and is clamped.
      const VecN p_term = cfg_.kp.cwiseProduct(e_) + cfg_.kd.cwiseProduct(ed_);
      for (int j = 0; j < n_; ++j) {
        const double next = integral_[j] + cfg_.ki[j] * e_[j] * cfg_.dt;
        const double lim = cfg_.integral_limit[j];
        const double u = p_term[j] + next;
        if (std::abs(u) < cfg_.pid_limit[j] || std::abs(next) < std::abs(integral_[j]))
          integral_[j] = std::clamp(next, -lim, lim);
        double pid = -(p_term[j] + integral_[j]);
        pid = std::clamp(pid, -cfg_.pid_limit[j], cfg_.pid_limit[j]);
        tau[j] = pid + tau_ff_[j];
      }
    }
  }
  // ---- the streaming modes' bounds: torque rate, then acceleration and speed ----
  // The slew bounds what a stream asks; the governor comes after it, so
  // braking at a speed limit is never delayed by the slew. A stop (from a
  // stream too) brakes with its full torque: its ramp decelerates from the
  // first tick, and a slewed hand-over (~75 N·m on J2 at 1000 N·m/s) would
  // outlast the ramp and leave the arm past its hold point, faster than its
  // limit (the property test's finding, seeds 0-23).
  if (streaming()) {
    for (int j = 0; j < n_; ++j) {
      const double step = cfg_.tau_rate_max[j] * cfg_.dt;
      tau[j] = std::clamp(tau[j], tau_prev_[j] - step, tau_prev_[j] + step);
    }
  }
  if (streaming()) govern_streaming_torque(qm, v, tau);
  // ---- torque saturation (per joint) ----
  for (int j = 0; j < n_; ++j) {
    const double lim = model_.tau_max[j];
    if (std::abs(tau[j]) > lim) {
      tau[j] = std::clamp(tau[j], -lim, lim);
      out_.warnings |= kWarnTorqueSaturated;
    }
  }
  tau_prev_ = tau;
  out_.block = block_;
  out_.t = t_;
  out_.mode = mode_;
  out_.q_des = q_des_;
  out_.qd_des = qd_des_;
  out_.qdd_des = qdd_des_;
  return tau;
}

}  // namespace wamctl
