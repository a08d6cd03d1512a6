// One step of the simulated test bed in C++: the control ticks of an
// environment step cut into motion-capture frames, the BarrettHand's
// set-point loop at each frame (thesis §2.6), and the true pose of the
// object in play sampled at each frame (§3.1.2: the cameras' 100 Hz). The
// environment calls this once per step, so the Python side does only the
// per-step work (action, observation, reward).
#pragma once

#include <array>
#include <cstdint>

#include "wamctl/sim_plant.hpp"

namespace wamctl {

// The hand's four servos (F1, F2, F3 inner-link motors, spread) as the BH8
// firmware moves them (§2.6): each set point ramps to its target at the
// motor's speed; a closing finger whose set point runs `stall_lag` ahead of
// the finger (blocked by the object) has stalled: its move ends and it holds
// there, squeezing with at most kp·lag, until a new target is commanded.
struct HandServo {
  int act0 = -1;                        // first of the four consecutive actuators f1 f2 f3 spread
  std::array<int, 3> finger_qpos{};     // qpos addresses of the fingers' inner joints
  std::array<double, 4> rate{};         // rad/s per servo
  double stall_lag = 0.1;               // rad
  std::array<double, 4> target{};       // rad, the commanded set points
  std::array<bool, 3> stalled{};        // a finger's move ended on contact
};

// Whether any servo has somewhere to go (else the loop can rest).
bool hand_moving(const HandServo& h, const mjData* d);
// One pass of the hand's loop over `dt` seconds; returns whether a set point moved.
bool hand_tick(HandServo& h, mjData* d, double dt);

// Run `frames` frames of `ticks_per_frame` control ticks: at the start of
// each frame the hand servo advances by one frame period (when `hand` is not
// null and still moving); at the end of each frame the object's free-joint
// pose (qpos[object_qpos .. +7]) is written to `poses` (frames × 12:
// position, then the rotation matrix row-major) when object_qpos >= 0. The log gets one row per
// tick. Returns the number of whole frames run (fewer when the simulation
// diverged; the log then holds the ticks up to the divergence, `ticks_run`).
int run_frames(Controller& ctl, SimPlant& plant, int ticks_per_frame, int frames, double frame_dt, HandServo* hand,
               int object_qpos, RunLog* log, double* poses, int* ticks_run);

}  // namespace wamctl
