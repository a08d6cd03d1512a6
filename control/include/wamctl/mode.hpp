// The control modes, defined once: the controller's modes (what a tick runs)
// and the UDP protocol's mode ids (bits 0-2 of the arm-command id, thesis
// B.4.1), with the one table between them. The binding exports both enums
// and both directions (wamctl.Mode, wamctl.WireMode, wamctl.wire_mode,
// wamctl.mode_of_wire); the Python codecs, wamd and the records use them.
#pragma once

#include <cstdint>

namespace wamctl {

// What the controller runs on a tick. kImpedance is the Cartesian impedance
// of eq. 2.27; kJointImpedance the joint-space spring-damper (UDP mode 2).
enum class Mode : int {
  kJoint = 0, kCartesian = 1, kImpedance = 2, kTorque = 3, kHold = 4, kGravity = 5, kJointImpedance = 6
};

// The arm command's mode id (B.4.1: 0 joint and 1 Cartesian are the
// thesis's; 2-6 use the free ids it leaves "for impedance control, low-level
// torque mode, etc."). 7 is not a mode.
enum class WireMode : uint8_t {
  kJoint = 0, kCartesian = 1, kJointImpedance = 2, kTorque = 3, kHold = 4, kGravity = 5, kViaPoint = 6
};
inline constexpr int kWireModeCount = 7;

// The controller mode a command of this wire id puts the arm in: a via point
// queues a joint move.
constexpr Mode mode_of_wire(WireMode w) {
  switch (w) {
    case WireMode::kJoint:
    case WireMode::kViaPoint: return Mode::kJoint;
    case WireMode::kCartesian: return Mode::kCartesian;
    case WireMode::kJointImpedance: return Mode::kJointImpedance;
    case WireMode::kTorque: return Mode::kTorque;
    case WireMode::kHold: return Mode::kHold;
    case WireMode::kGravity: return Mode::kGravity;
  }
  return Mode::kHold;
}

// The wire id wamd reports (rich feedback) for a controller mode. Cartesian
// impedance is not commanded over UDP; it reports as Cartesian.
constexpr WireMode wire_mode(Mode m) {
  switch (m) {
    case Mode::kJoint: return WireMode::kJoint;
    case Mode::kCartesian:
    case Mode::kImpedance: return WireMode::kCartesian;
    case Mode::kJointImpedance: return WireMode::kJointImpedance;
    case Mode::kTorque: return WireMode::kTorque;
    case Mode::kHold: return WireMode::kHold;
    case Mode::kGravity: return WireMode::kGravity;
  }
  return WireMode::kHold;
}

}  // namespace wamctl
