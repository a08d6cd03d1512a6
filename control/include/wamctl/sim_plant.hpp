// The simulated WAM: MuJoCo's arm under the controller, with the
// disturbances a real WAM has (thesis §2.1, B.5.2), each switchable:
//   friction       joint Coulomb (MuJoCo frictionloss) and viscous (damping)
//                  friction of the size the thesis reports (wam.toml)
//   encoders       positions quantised to motor encoder counts through the
//                  cable transmission (motor = j2mp · joint, CTS counts/rev)
//   torques        joint torques quantised to puck units (IPNM per motor N·m,
//                  14-bit, ±8191) through the transmission (motor = j2mpᵀ⁻¹ · joint)
//   latency        the torque computed at tick k is applied at tick k+1
// Physics runs `substeps` MuJoCo steps per control tick (2 kHz physics under
// a 500 Hz controller by default). The plant borrows the mjModel/mjData that
// Python's `mujoco` owns (same libmujoco), so rendering and the environment
// see the same state; a whole run of ticks happens without returning to
// Python.
#pragma once

#include <cstdint>

#include <mujoco/mujoco.h>

#include "wamctl/controller.hpp"

namespace wamctl {

struct Transmission {
  MatN j2mp;        // motor angle = j2mp · joint angle
  VecN counts;      // encoder counts per motor revolution
  VecN ipnm;        // puck torque units per motor N·m
  double puck_max = 8191;
};

struct PlantConfig {
  int substeps = 4;
  bool friction = true;
  bool encoder_quantization = true;
  bool torque_quantization = true;
  bool latency = true;
};

// Full-rate record of a run: every array has `capacity` rows (of n, 6 or 1).
struct RunLog {
  int capacity = 0;
  int n = 0;
  double* t = nullptr;
  double* q = nullptr;        // true joint position (simulator)
  double* qd = nullptr;       // true joint velocity
  double* q_meas = nullptr;   // encoder position seen by the controller
  double* qd_est = nullptr;   // controller's velocity estimate
  double* q_des = nullptr;
  double* qd_des = nullptr;
  double* qdd_des = nullptr;
  double* tau = nullptr;      // torque applied to the plant this tick
  double* w_des = nullptr;    // 6: desired tool position + axis-angle (NaN outside Cartesian)
  double* wd_des = nullptr;   // 6
  double* tool = nullptr;     // 6: true tool position + axis-angle
  int32_t* mode = nullptr;
  uint32_t* faults = nullptr;
  uint32_t* block = nullptr;
};

class SimPlant {
 public:
  SimPlant(mjModel* m, mjData* d, int dof, const Transmission& tr, const PlantConfig& cfg, int tool_site);

  void set_config(const PlantConfig& cfg);
  const PlantConfig& config() const { return cfg_; }
  // Encoder reading of the joint positions (quantised when enabled).
  void measure(VecN& q) const;
  // Command joint torques; with latency they reach the motors next tick.
  void command(const VecN& tau);
  // Advance one control tick (substeps physics steps). False when MuJoCo
  // reports a divergence (bad qpos/qvel/qacc warnings; MuJoCo has then reset
  // the state): the caller ends the episode.
  bool step();
  // Joint resolution (rad) of the encoders, per joint.
  VecN joint_resolution() const;
  int dof() const { return n_; }
  const VecN& applied() const { return applied_; }

  mjModel* model() { return m_; }
  mjData* data() { return d_; }
  int tool_site() const { return tool_site_; }

 private:
  mjModel* m_;
  mjData* d_;
  int n_;
  Transmission tr_;
  MatN m2jp_, j2mp_T_inv_, j2mp_T_;
  PlantConfig cfg_;
  int tool_site_;
  VecN damping0_, friction0_, pending_, applied_;
};

// Run `ticks` control ticks: measure -> controller.tick -> plant.command ->
// plant.step, recording into `log` rows [offset, offset + ticks). Returns the
// number of ticks run (fewer when the simulation diverged).
int run(Controller& ctl, SimPlant& plant, int ticks, RunLog* log, int offset = 0);

}  // namespace wamctl
