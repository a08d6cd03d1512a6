#include "wamctl/model.hpp"

#include <stdexcept>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

namespace wamctl {

ArmData::ArmData(const ArmModel& model) : pin(std::make_unique<pinocchio::Data>(*model.pin)), J(6, model.dof) {
  J.setZero();
}
ArmData::ArmData(const ArmData& other) : pin(std::make_unique<pinocchio::Data>(*other.pin)), J(other.J) {}
ArmData& ArmData::operator=(const ArmData& other) {
  if (this != &other) {
    pin = std::make_unique<pinocchio::Data>(*other.pin);
    J = other.J;
  }
  return *this;
}
ArmData::ArmData(ArmData&&) noexcept = default;
ArmData& ArmData::operator=(ArmData&&) noexcept = default;
ArmData::~ArmData() = default;

double chain_reach(const ArmModel& m) {
  double reach = 0;
  for (pinocchio::JointIndex i = 2; i < pinocchio::JointIndex(m.pin->njoints); ++i)
    reach += m.pin->jointPlacements[i].translation().norm();
  return reach;
}

double frame_offset(const ArmModel& m, pinocchio::FrameIndex frame) {
  return m.pin->frames[frame].placement.translation().norm();
}

bool find_frame(const ArmModel& m, const std::string& name, pinocchio::FrameIndex& frame) {
  if (!m.pin->existFrame(name)) return false;
  frame = m.pin->getFrameId(name);
  return true;
}

void forward_kinematics(const ArmModel& m, ArmData& d, const VecN& q) {
  pinocchio::forwardKinematics(*m.pin, *d.pin, PinVec(q));
}

void frame_pose(const ArmModel& m, ArmData& d, pinocchio::FrameIndex frame, Mat3& R, Vec3& p) {
  const auto& oMf = pinocchio::updateFramePlacement(*m.pin, *d.pin, frame);
  R = oMf.rotation();
  p = oMf.translation();
}

const VecN& gravity(const ArmModel& m, ArmData& d, const VecN& q, VecN& out) {
  out = pinocchio::computeGeneralizedGravity(*m.pin, *d.pin, PinVec(q));
  return out;
}

void inverse_dynamics(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, const VecN& a, VecN& out) {
  out = pinocchio::rnea(*m.pin, *d.pin, PinVec(q), PinVec(v), PinVec(a));
}

void nonlinear_effects(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, VecN& out) {
  out = pinocchio::nonLinearEffects(*m.pin, *d.pin, PinVec(q), PinVec(v));
}

void mass_matrix(const ArmModel& m, ArmData& d, const VecN& q, MatN& out) {
  pinocchio::crba(*m.pin, *d.pin, PinVec(q), pinocchio::Convention::WORLD);
  d.pin->M.triangularView<Eigen::StrictlyLower>() = d.pin->M.transpose().triangularView<Eigen::StrictlyLower>();
  out = d.pin->M;
}

void tool_kinematics(const ArmModel& m, ArmData& d, const VecN& q, Vec3& p, Mat3& R, bool jacobian) {
  if (jacobian) {
    pinocchio::computeJointJacobians(*m.pin, *d.pin, PinVec(q));  // also runs forward kinematics
  } else {
    pinocchio::forwardKinematics(*m.pin, *d.pin, PinVec(q));
  }
  const auto& oMf = pinocchio::updateFramePlacement(*m.pin, *d.pin, m.tool_frame);
  p = oMf.translation();
  R = oMf.rotation();
  if (jacobian) {
    d.J.setZero();
    pinocchio::getFrameJacobian(*m.pin, *d.pin, m.tool_frame, pinocchio::LOCAL_WORLD_ALIGNED, d.J);
  }
}

void point_speeds(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, Vec3& tool_position, double& elbow,
                  double& tool) {
  pinocchio::forwardKinematics(*m.pin, *d.pin, PinVec(q), PinVec(v));
  const auto& oMt = pinocchio::updateFramePlacement(*m.pin, *d.pin, m.tool_frame);
  tool_position = oMt.translation();
  pinocchio::updateFramePlacement(*m.pin, *d.pin, m.elbow_frame);
  elbow = pinocchio::getFrameVelocity(*m.pin, *d.pin, m.elbow_frame, pinocchio::LOCAL_WORLD_ALIGNED).linear().norm();
  tool = pinocchio::getFrameVelocity(*m.pin, *d.pin, m.tool_frame, pinocchio::LOCAL_WORLD_ALIGNED).linear().norm();
}

}  // namespace wamctl
