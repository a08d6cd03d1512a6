// The arm model from the description's URDF, in a translation unit of its
// own: the URDF parser's headers are the slow part of building the model code.
#include <stdexcept>
#include <string>

#include <pinocchio/parsers/urdf.hpp>

#include "wamctl/model.hpp"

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

}  // namespace wamctl
