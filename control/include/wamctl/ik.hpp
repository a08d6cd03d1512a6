// Inverse kinematics for the environments' Cartesian actions: damped least
// squares on the tool Jacobian (eq. 2.12), iterated to a target (the
// Jacobian approximation of thesis §2.3.3). The Python module
// wam_env.ik explains the task-priority choice; this is its hot path.
#pragma once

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

}  // namespace wamctl
