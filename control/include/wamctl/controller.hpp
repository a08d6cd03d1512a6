// The WAM controller: state in, torques out, one tick at a time (thesis ch. 2).
//
// One Controller serves both hosts: in-process under the simulator (through
// the Python binding) and inside `wamd`. Commands (joint move, Cartesian move,
// hold, torque, ...) are validated when given, outside the tick; a tick does
// no allocation, locking or I/O.
//
// Control laws (ControlLaw):
//   kPidTorque       PID torque controller, eqs. 2.24–2.26, Fig. 2.6 (default,
//                    the thesis's final controller), gains Table B.3
//   kComputedTorque  PID acceleration controller, Fig. 2.5: PID gives q̈, times
//                    M(q), plus the rigid-body terms (RNEA)
//   kImpedance       τ = Jᵀ(Kp e + Kd ė), eq. 2.27, 6-D task space with a
//                    quaternion orientation error
// Joint impedance (Mode::kJointImpedance, UDP mode 2) is a mode, not a law:
//   τ = G(q) + K (q0 − q) − D q̇ (plus friction/Coriolis when enabled), per
//   joint, about an equilibrium q0 that a host may stream every tick.
// Disturbance rejection, each switchable: gravity G(q) (§2.1.2), friction
// B(q̇) (eq. 2.15 shaped as Fig. 2.2: dead zone, linear blend), Coriolis and
// centrifugal C(q, q̇)q̇.
// Frames: base frame 0 (thesis App. B.1.1); tool = frame N+1, palm centre.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Cholesky>

#include "wamctl/clearance.hpp"
#include "wamctl/estimators.hpp"
#include "wamctl/mode.hpp"
#include "wamctl/model.hpp"
#include "wamctl/trajectory.hpp"

namespace wamctl {

enum class ControlLaw : int { kPidTorque = 0, kComputedTorque = 1, kImpedance = 2 };

// Latched faults (bit flags). Any fault puts the arm in hold.
enum Fault : uint32_t {
  kFaultNone = 0,
  kFaultBadMeasurement = 1u << 0,  // NaN/inf encoder position, or one no joint could have reached
  kFaultJointLimit = 1u << 1,      // measured position past a joint limit
  kFaultVelocity = 1u << 2,        // VL2: elbow or tool speed, or joint speed
  kFaultTable = 1u << 3,           // tool below the table plane (§4.1 "Object Avoidance")
  kFaultTrajectory = 1u << 4,      // a desired pose left the safe set mid-move
  kFaultTracking = 1u << 5,        // a planned move or hold strayed past tracking_tolerance (blocked joint)
};
// Warnings (not latched, recomputed each tick).
enum Warning : uint32_t {
  kWarnNone = 0,
  kWarnVelocity = 1u << 0,         // VL1
  kWarnTorqueSaturated = 1u << 1,  // a joint torque hit its limit
  kWarnSingular = 1u << 2,         // damped least squares active
  kWarnObstacle = 1u << 3,         // a stream was stopped at an obstacle's margin this tick
};

struct ControllerConfig {
  double dt = 0.002;  // s (500 Hz, thesis §2.1)
  ControlLaw law = ControlLaw::kPidTorque;
  // joint PID (eq. 2.24), Table B.3; ki multiplies Σ e·Δt
  VecN kp, ki, kd;
  VecN pid_limit;       // |PID output| per joint, N·m
  VecN integral_limit;  // |ki·Σe·Δt| per joint, N·m (anti-windup clamp)
  // Upper bounds on gains a host may set at run time (set_gains) and on the
  // joint-impedance stiffness (≤ kp_max) and damping (≤ kd_max). Default:
  // unbounded (1e9); wamd configures them.
  VecN kp_max, ki_max, kd_max;
  // computed-torque gains (1/s², 1/s³, 1/s)
  VecN kp_acc, ki_acc, kd_acc;
  // impedance (eq. 2.27): translational N/m, N·s/m; rotational N·m/rad, N·m·s/rad
  Vec6 imp_kp = (Vec6() << 2000, 2000, 2000, 60, 60, 60).finished();
  Vec6 imp_kd = (Vec6() << 60, 60, 60, 2, 2, 2).finished();
  double imp_joint_damping = 0.5;  // N·m·s/rad on every joint (null space of Jᵀ)
  // disturbance rejection
  bool gravity_comp = true;
  bool friction_comp = false;  // the thesis omits it in the final controller (§2.3)
  bool coriolis_comp = false;
  // Inertial feed-forward for the PID torque law: add M(q) q̈_des (RNEA on the
  // desired acceleration), the term the thesis's PID had to supply by error.
  bool inertia_ff = false;
  bool friction_on_desired = true;  // shape B(q̇_des) rather than the noisy estimate
  VecN fc, fv;                // eq. 2.15 coefficients per joint
  double friction_dead_zone = 0.1;  // rad/s (§2.1.3)
  double friction_blend = 0.5;      // rad/s
  EstimatorConfig estimator;
  // Cartesian tracking (§2.3.3): damped least squares and closed-loop
  // inverse kinematics on the desired joint path (removes the drift of
  // eqs. 2.28–2.29's open-loop integration)
  double dls_lambda = 0.02;      // damping at a singularity
  double dls_threshold = 0.005;  // manipulability below which damping ramps in
  double clik_gain = 50.0;       // 1/s
  // Upper bounds on what a command may ask (robot description
  // [controller.limits]); a command above one is refused, naming the bound.
  // Defaults: unbounded (1e9), as for the gain maxima; every host (SimConfig,
  // wamd) sets them from the description.
  VecN a_max;                      // rad/s², joint acceleration of a joint move
  // Jerk: no command names one (the thesis's packets carry v and a), so
  // every planned move (joint, via points, Cartesian, impedance) is an
  // S-curve at these jerks; a stop's brake is exempt (it brakes at once).
  VecN j_max;                      // rad/s³ per joint
  double tool_v_max = 1e9;         // m/s, tool speed of a Cartesian move
  double tool_a_max = 1e9;         // m/s²
  double tool_j_max = 1e9;         // m/s³
  double tool_w_max = 1e9;         // rad/s, tool rotation speed
  double tool_alpha_max = 1e9;     // rad/s²
  double tool_rot_j_max = 1e9;     // rad/s³
  VecN tau_rate_max;               // N·m/s per joint: torque slew in the streaming modes (clamped)
  // Streaming modes (torque, gravity, joint and Cartesian impedance): the
  // torque is filtered so that the acceleration it would give (M⁻¹(τ − h),
  // the arm model) stays within a_max and takes no joint past its speed
  // limit: a speed above model.v_max decays with this time constant. Towards
  // a joint limit the speed is held to what stops before it at a_max/2.
  double speed_governor_s = 0.008;  // s
  // safety
  double vl1 = 1.5, vl2 = 2.0;     // m/s at the elbow and tool (safety module VL1/VL2)
  double joint_speed_factor = 1.5; // fault when |q̇| > factor · v_max
  int speed_fault_ticks = 3;       // consecutive ticks over a speed limit before the fault (debounce)
  // An encoder sample that moved more than factor · v_max · Δt from the last
  // accepted one is not the arm (no WAM joint moves 20 rad/s; a glitched or
  // bit-flipped encoder does): it is refused as a bad measurement and never
  // acted on, so a hold never latches at a glitched pose (issue 15).
  double encoder_jump_factor = 10.0;
  double limit_margin = 0.05;      // rad past a joint limit before a fault
  // A joint of a planned move or hold this far (rad) from its reference is
  // blocked (a stuck brake, a collision): fault and hold where the arm is,
  // so a joint that frees does not lunge at a reference it fell behind
  // (ros2_control's path tolerance). 0: off; the description sets it.
  double tracking_tolerance = 0.0;
  bool table_guard = true;
  double table_z = -0.346;         // m, base frame
  double table_margin = 0.02;      // m
  // Object avoidance (§4.1): the arm's and hand's envelopes (capsules on the
  // model's links), the declared obstacles (boxes), and the clearance every
  // motion keeps from them and, with table_guard, from the table plane. A
  // planned move whose path would come closer is refused before it starts; a
  // stream is stopped where its rest point would come closer. A pair already
  // closer than the margin may move apart, never closer (to within 2.6 mm: a
  // planned path is checked at least every 2 mrad of joint travel). At most
  // kMaxObstacles boxes (the checks run between ticks and in a stream's tick).
  // No capsules: no check.
  std::vector<LinkCapsule> capsules;
  std::vector<Obstacle> obstacles;
  double obstacle_margin = 0.02;   // m
};

inline constexpr int kMaxObstacles = 16;

struct Status {
  bool ok = true;
  const char* message = "";  // static text: valid forever
};

// What one tick produced: the thesis's feedback packet fields and more.
struct TickOutput {
  uint32_t block = 0;  // tick count from 1 (B.4.2)
  double t = 0;
  Mode mode = Mode::kHold;
  VecN q, qd, q_des, qd_des, qdd_des, tau;
  Vec6 w_des = Vec6::Constant(NAN), wd_des = Vec6::Constant(NAN);  // Cartesian only
  uint32_t faults = 0, warnings = 0;
};

class Controller {
 public:
  // Throws std::invalid_argument naming the bad configuration field.
  Controller(const ArmModel& model, const ControllerConfig& cfg);

  // ---- commands ----
  // Each is validated when given. A refused one (Status.ok false, a reason
  // naming the bound) stops the arm: see stop(). The reason's text lives
  // until the next refusal.
  // Joint move through `count` targets (1 = a single move), trapezoidal,
  // synchronised; v_max, a_max per joint (rad/s, rad/s²). Given while a
  // joint move runs, it continues that move (JointTrajectory::extend): with
  // `blend` it starts during the running move's deceleration, as far as the
  // bounds allow (consecutive steps of an environment flow into one motion);
  // without, when the running move arrives. A hold() stops a move.
  Status move_joints(const VecN* targets, int count, const VecN& v_max, const VecN& a_max, bool blend = true);
  // Cartesian straight line (§2.3.3): tool position target (m, base frame)
  // and orientation target as axis-angle K·θ (B.4.1). `axis` 0/1/2 selects
  // the controlled position coordinate (x/y/z) on an arm with fewer than six
  // joints (the thesis's position mask); -1 = all three (needs ≥ 6 joints).
  Status move_cartesian(const Vec3& position, const Vec3& axis_angle, int axis, double v_lin, double a_lin,
                        double v_rot, double a_rot);
  // Impedance control (eq. 2.27) along the same Cartesian path.
  Status move_impedance(const Vec3& position, const Vec3& axis_angle, double v_lin, double a_lin, double v_rot,
                        double a_rot);
  // Bring the arm to rest, then hold there (what hold() and every refusal
  // do). A planned move decelerates along its reference path (the joint-space
  // tangent at this tick) at the move's own acceleration; a streaming mode
  // (torque, gravity, impedance) decelerates from the measured position and
  // velocity at a_max, so an arm at rest holds where it is, not at a
  // reference or an equilibrium. An arm already holding keeps its hold.
  void stop();
  Status hold();                       // stop(), from a host's command
  Status gravity_mode();               // gravity (and friction) compensation only
  Status set_torque(const VecN& tau);  // direct torque (plus gravity when enabled)
  // Joint impedance about q0 (rad) with stiffness K (N·m/rad) and damping D
  // (N·m·s/rad) per joint: τ = G(q) + K (q0 − q) − D q̇. Refused unless q0 is
  // inside the joint limits with the tool above the table, K and D finite,
  // ≥ 0 and within kp_max / kd_max. Cheap enough to call every tick (a
  // streamed reference): no allocation.
  Status set_joint_impedance(const VecN& q0, const VecN& K, const VecN& D);
  // Joint PID gains of eq. 2.24 (the PID torque law), in effect from the next
  // tick. Refused unless finite, ≥ 0 and within kp_max/ki_max/kd_max; the
  // integral term already accumulated (a torque) is kept.
  Status set_gains(const VecN& kp, const VecN& ki, const VecN& kd);
  Status set_law(ControlLaw law);
  // Replace the declared obstacles (outside the tick: it allocates). Refused,
  // leaving the old set, unless every box is finite with positive half
  // extents and an orthonormal rotation, and unless the arm holds or its
  // planned move has ended (a new obstacle must not appear across a path
  // already checked, or in front of a stream).
  Status set_obstacles(const std::vector<Obstacle>& obstacles);
  // The smallest signed distance (m) from the arm's and hand's capsules to an
  // obstacle or the table at q (+inf with no capsules). Not for the tick.
  double clearance(const VecN& q);
  void clear_faults();
  // Re-initialise at a measured position (the estimator and hold target).
  void reset(const VecN& q);

  // ---- the control tick: encoder positions in, joint torques out ----
  const VecN& tick(const VecN& q_measured);
  // A tick after a gap (the previous deadline was missed, or its encoder
  // replies did not arrive). elapsed_s: the time (s) since the last accepted
  // sample was taken, where the host knows it (wamd: between the position
  // requests); the estimator differences over it. 0 (unknown): it does not
  // difference across the gap, which over the nominal Δt would read a late
  // sample as a velocity spike, and keeps its last estimate.
  const VecN& tick_after_gap(const VecN& q_measured, double elapsed_s = 0);
  // The first joint (0-based) whose sample q_measured moved implausibly far
  // from the last accepted measurement over elapsed_s (s, at least one tick):
  // more than encoder_jump_factor · v_max · elapsed_s; -1 if none (or not yet
  // primed). tick() refuses such a sample itself; a host that knows the time
  // since its last accepted sample (wamd, across missed replies) asks first.
  int implausible_joint(const VecN& q_measured, double elapsed_s) const;
  // The largest move (rad) of joint j (0-based) a sample may show over
  // elapsed_s (at least one tick): encoder_jump_factor · v_max[j] · elapsed_s.
  double encoder_jump_bound(int j, double elapsed_s) const;

  const TickOutput& output() const { return out_; }
  const ControllerConfig& config() const { return cfg_; }
  ControllerConfig& mutable_config() { return cfg_; }
  Mode mode() const { return mode_; }
  uint32_t faults() const { return out_.faults; }
  bool trajectory_done() const;
  // The joint angles (rad) the reference comes to rest at if no other command
  // comes: a joint move's last target, a hold's rest point; in the other
  // modes this tick's reference. A step planned from here adds to the running
  // move instead of to where its reference has got to (a blended step).
  const VecN& rest_target() const;
  bool stopping() const { return mode_ == Mode::kHold && stop_T_ > 0 && t_ - t_stop_ < stop_T_; }
  // A streaming mode (torque, gravity, joint or Cartesian impedance): the host's
  // stream is the reference, bounded by the governor and the torque slew.
  bool streaming() const;
  const ArmModel& model() const { return model_; }
  // Streams stopped at an obstacle's margin since construction.
  uint32_t obstacle_stops() const { return obstacle_stops_; }
  // The reason of the last refusal or obstacle stop (valid until the next).
  const char* last_reason() const { return why_; }
  // Why the last fault latched ("velocity: J2 at 3.1 rad/s for 3 ticks, limit
  // 2.4"), empty before the first; kept until clear_faults().
  const char* last_fault() const { return fault_why_; }

 private:
  Status refuse(const char* why);
  // A refusal whose reason names a joint and a bound: "<what> J<j+1> <value> above <bound> <unit>".
  Status refuse_bound(const char* what, int joint, double value, double bound, const char* unit);
  Status check_tool_bounds(const char* what, double v_lin, double a_lin, double v_rot, double a_rot);
  Status begin_planned(const char* what);
  // Object avoidance: distances of every (capsule, obstacle) pair at q into
  // d_now_; the first pair closer than the margin and closer than `floor`
  // (that pair's distance where the motion starts; nullptr: the margin only),
  // or -1. `slack` gets the smallest distance to a pair's limit.
  int clearance_violation(const VecN& q, const std::vector<double>* floor, double& slack);
  Status refuse_clearance(const char* what, int pair);
  void format_clearance(const char* what, int pair);
  void resize_pairs();
  // Every pair's distance at q into `out` (a floor for clearance_violation;
  // same size as d_now_: no allocation).
  void pair_distances_at(const VecN& q, std::vector<double>& out);
  // Reads M_ and h_, which tick() computes once per streaming tick (as for
  // govern_streaming_torque).
  bool stream_near_obstacle(const VecN& q, const VecN& v);
  void begin_stream();  // a command entering a streaming mode: its clearance floor
  Status preview_cartesian(const char* what);
  // stop() with a deceleration per joint (rad/s²) instead of the move's or
  // a_max: an obstacle's stop of a stream.
  void stop_with(const VecN* brake);
  void govern_streaming_torque(const VecN& q, const VecN& v, VecN& tau);
  void enter_hold(const VecN& q);
  void latch(uint32_t fault, const VecN& q);
  bool finite(const VecN& v) const;
  bool tool_above_table(const VecN& q);
  void friction(const VecN& v, VecN& out) const;
  void cartesian_reference(double t);

  const ArmModel& model_;
  ArmData data_;
  ControllerConfig cfg_;
  VelocityEstimator est_;
  int n_;
  Mode mode_ = Mode::kHold;
  ControlLaw law_cmd_ = ControlLaw::kPidTorque;
  bool primed_ = false;
  double t_ = 0, t_move_ = 0;
  uint32_t block_ = 0;
  JointTrajectory joint_traj_;
  CartesianPath cart_path_;
  int cart_axis_ = -1;
  VecN q_hold_, integral_, tau_user_, tau_prev_;
  // the stop ramp (stop()): q(τ) = q0 + v0 τ − ½ (v0/T) τ², τ = t − t_stop_ ∈ [0, T]
  VecN stop_q0_, stop_v0_;
  VecN a_move_;  // rad/s²: the running joint move's a_max (per joint, the largest of its segments')
  double t_stop_ = 0, stop_T_ = 0;
  MatN M_;
  Eigen::LDLT<MatN> ldlt_;
  VecN h_, qdd_;
  char why_[200] = {};
  char fault_why_[160] = {};
  PlacedCapsules placed_;
  std::vector<double> d_now_, d_start_, d_stream_;  // d_stream_: where the stream began
  VecN q_rest_, brake_, preview_q_, preview_qd_;  // stream_near_obstacle, preview_cartesian
  double reach_ = 0;  // m: bound on any capsule point's distance from any joint axis
  uint32_t obstacle_stops_ = 0;
  VecN imp_q0_, imp_k_, imp_d_;  // joint impedance (Mode::kJointImpedance)
  VecN q_des_, qd_des_, qdd_des_, qd_des_prev_;
  VecN tmp_, tmp2_, tau_ff_, e_, ed_;
  bool gap_ = false;
  int refused_run_ = 0;    // samples refused since the last accepted one
  double gap_elapsed_ = 0;  // tick_after_gap's elapsed_s, for this tick
  int over_speed_ = 0;
  Vec3 p_, p_d_, v_d_, w_d_;
  Mat3 R_;
  Quat r_d_;
  TickOutput out_;
};

}  // namespace wamctl
