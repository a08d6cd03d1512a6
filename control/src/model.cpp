#include "wamctl/model.hpp"

#include <stdexcept>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/parsers/urdf.hpp>

namespace wamctl {

ArmModel ArmModel::from_urdf_xml(const std::string& xml) {
  ArmModel m;
  try {
    pinocchio::urdf::buildModelFromXML(xml, m.pin);
  } catch (const std::exception& e) {
    throw std::invalid_argument(std::string("cannot build the arm model from the URDF: ") + e.what());
  }
  m.dof = m.pin.nv;
  if (m.dof < 1 || m.dof > kMaxDof || m.pin.nq != m.pin.nv)
    throw std::invalid_argument("the URDF must describe a 1.." + std::to_string(kMaxDof) +
                                "-joint revolute arm (got nq=" + std::to_string(m.pin.nq) + ")");
  if (!m.pin.existFrame("tool")) throw std::invalid_argument("the URDF has no 'tool' frame (frame N+1)");
  m.tool_frame = m.pin.getFrameId("tool");
  const char* elbow = m.pin.existFrame("frame3") ? "frame3" : "tool";
  m.elbow_frame = m.pin.getFrameId(elbow);
  m.q_min = m.pin.lowerPositionLimit;
  m.q_max = m.pin.upperPositionLimit;
  m.v_max = m.pin.velocityLimit;
  m.tau_max = m.pin.effortLimit;
  return m;
}

ArmData::ArmData(const ArmModel& model) : pin(model.pin), J(6, model.dof) { J.setZero(); }

const VecN& gravity(const ArmModel& m, ArmData& d, const VecN& q, VecN& out) {
  out = pinocchio::computeGeneralizedGravity(m.pin, d.pin, q);
  return out;
}

void inverse_dynamics(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, const VecN& a, VecN& out) {
  out = pinocchio::rnea(m.pin, d.pin, q, v, a);
}

void nonlinear_effects(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, VecN& out) {
  out = pinocchio::nonLinearEffects(m.pin, d.pin, q, v);
}

void mass_matrix(const ArmModel& m, ArmData& d, const VecN& q, MatN& out) {
  pinocchio::crba(m.pin, d.pin, q, pinocchio::Convention::WORLD);
  d.pin.M.triangularView<Eigen::StrictlyLower>() = d.pin.M.transpose().triangularView<Eigen::StrictlyLower>();
  out = d.pin.M;
}

void tool_kinematics(const ArmModel& m, ArmData& d, const VecN& q, Vec3& p, Mat3& R, bool jacobian) {
  if (jacobian) {
    pinocchio::computeJointJacobians(m.pin, d.pin, q);  // also runs forward kinematics
  } else {
    pinocchio::forwardKinematics(m.pin, d.pin, q);
  }
  const auto& oMf = pinocchio::updateFramePlacement(m.pin, d.pin, m.tool_frame);
  p = oMf.translation();
  R = oMf.rotation();
  if (jacobian) {
    d.J.setZero();
    pinocchio::getFrameJacobian(m.pin, d.pin, m.tool_frame, pinocchio::LOCAL_WORLD_ALIGNED, d.J);
  }
}

void point_speeds(const ArmModel& m, ArmData& d, const VecN& q, const VecN& v, Vec3& tool_position, double& elbow,
                  double& tool) {
  pinocchio::forwardKinematics(m.pin, d.pin, q, v);
  const auto& oMt = pinocchio::updateFramePlacement(m.pin, d.pin, m.tool_frame);
  tool_position = oMt.translation();
  pinocchio::updateFramePlacement(m.pin, d.pin, m.elbow_frame);
  elbow = pinocchio::getFrameVelocity(m.pin, d.pin, m.elbow_frame, pinocchio::LOCAL_WORLD_ALIGNED).linear().norm();
  tool = pinocchio::getFrameVelocity(m.pin, d.pin, m.tool_frame, pinocchio::LOCAL_WORLD_ALIGNED).linear().norm();
}

}  // namespace wamctl
