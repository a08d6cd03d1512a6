// Inverse kinematics for the environments' Cartesian actions: damped least
// squares on the tool Jacobian (eq. 2.12), iterated to a target (the
// Jacobian approximation of thesis §2.3.3). The Python module
// wam_env.ik explains the task-priority choice; this is its hot path.
#pragma once

#include "wamctl/controller.hpp"
#include "wamctl/model.hpp"

namespace wamctl {

struct IkConfig {
  double damping = 1e-4;            // λ² of the primary task (m²)
  double secondary_damping = 1e-3;  // λ² of the secondary task
};

// Joint target reaching `target` (tool position, primary task) with joint
// `joint` as close to `value` as the primary task allows (secondary, in its
// null space), from q0, each iterate clipped to [lower, upper]. Writes q and
// returns the remaining position error (m).
double ik_position_joint(const ArmModel& m, ArmData& d, const VecN& q0, const Vec3& target, int joint, double value,
                         int iterations, const IkConfig& cfg, const VecN& lower, const VecN& upper, VecN& q);

// The 4-DOF arm's Cartesian environment action (wam_env.envs.base): a tool
// position change and a change of `joint` (J3, the freedom left once the
// position is set, §2.3.3), solved by ik_position_joint and sent as one
// synchronised joint trapezoid lasting step_s (App. A.2: a third
// accelerating, a third cruising, a third decelerating; the environments'
// step_s is 1.5 steps, so that consecutive steps blend).
struct PositionJointAction {
  Vec3 workspace_lo = Vec3::Constant(-1e9), workspace_hi = Vec3::Constant(1e9);  // m, the tool target is clipped
  double max_step = 0.03;      // m per step at action 1
  double max_rot_step = 0.1;   // rad of `joint` per step at action 1
  int joint = 2;
  int iterations = 2;
  IkConfig ik;
  VecN lower, upper;           // rad, the IK's joint range (limits less a margin)
  VecN v_cap;                  // rad/s per joint
  double a_cap = 40;           // rad/s²
  VecN j_cap;                  // rad/s³ per joint: the controller's j_max (the profile's jerk ramps)
  double step_s = 0.1;         // s, the profile's duration target (the environments: 1.5 steps, blended)
};

// The period T' for a step's "thirds" profile (v = 1.5 d/T', a = 4.5 d/T'²)
// whose S-curve, jerk ramps included, lasts T: m is the largest |Δ_j| / j_j
// (s³); 0 gives T (App. A.2's trapezoid). At least T/2.
double fit_step(double T, double m);

// a: the action's four arm entries (dx, dy, dz, djoint) in [-1, 1]. The
// joint target q and the trapezoid's per-joint limits v, acc.
void plan_position_joint(const ArmModel& m, ArmData& d, const PositionJointAction& act, const VecN& q_ref,
                         const double a[4], VecN& q, VecN& v, VecN& acc);
// plan_position_joint, then ctl.move_joints; returns its status (refusals carry the reason).
Status command_position_joint(Controller& ctl, const ArmModel& m, ArmData& d, const PositionJointAction& act,
                              const VecN& q_ref, const double a[4]);

}  // namespace wamctl
