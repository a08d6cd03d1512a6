// The arm model from the description's URDF, in a translation unit of its
// own: the URDF parser's headers are the slow part of building the model code.
#include <stdexcept>
#include <string>
#include <utility>

#include <pinocchio/parsers/urdf.hpp>

#include "wamctl/model.hpp"

namespace wamctl {

ArmModel ArmModel::from_urdf_xml(const std::string& xml) {
  ArmModel m;
  pinocchio::Model pin;
  try {
    pinocchio::urdf::buildModelFromXML(xml, pin);
  } catch (const std::exception& e) {
    throw std::invalid_argument(std::string("cannot build the arm model from the URDF: ") + e.what());
  }
  m.dof = pin.nv;
  if (m.dof < 1 || m.dof > kMaxDof || pin.nq != pin.nv)
    throw std::invalid_argument("the URDF must describe a 1.." + std::to_string(kMaxDof) +
                                "-joint revolute arm (got nq=" + std::to_string(pin.nq) + ")");
  if (!pin.existFrame("tool")) throw std::invalid_argument("the URDF has no 'tool' frame (frame N+1)");
  m.tool_frame = pin.getFrameId("tool");
  const char* elbow = pin.existFrame("frame3") ? "frame3" : "tool";
  m.elbow_frame = pin.getFrameId(elbow);
  m.q_min = pin.lowerPositionLimit;
  m.q_max = pin.upperPositionLimit;
  m.v_max = pin.velocityLimit;
  m.tau_max = pin.effortLimit;
  m.pin = std::make_shared<const pinocchio::Model>(std::move(pin));
  return m;
}

}  // namespace wamctl
