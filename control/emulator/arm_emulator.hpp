// The WAM's motor pucks and safety module over the MuJoCo arm, compiled
// (issue 15, item 1): the same behaviour as bridge/wam_lab/puck_emulator.py,
// whose docstring is its specification (properties, packed positions and
// torques, groups, wake-up, MODE, the safety module's velocity, torque and
// heartbeat faults, the pendant, idle braking, host pacing, injected faults).
//
// Sans-IO: frames in (`on_frame`, with the times they arrived), frames out
// (the `Transmit` callback), physics advanced to the times the caller gives
// (`advance`). The process around it (main.cpp) owns the bus, the clock, the
// scheduling and the operator's pipe. Times are CLOCK_MONOTONIC seconds.
// No allocation per frame: buffers are sized at construction.
#pragma once

#include <mujoco/mujoco.h>

#include <array>
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "wamctl/wire.hpp"

namespace wamemu {

using wamctl::wire::CanFrame;
inline constexpr int kMaxDof = 7;

// Property id -> index into EmulatorConfig::names, per firmware (-1: no such property).
using PropertyTable = std::array<int16_t, 128>;

struct EmulatorConfig {
  int dof = 4;
  double timestep = 0.0005;       // physics step [s]
  std::vector<double> initial_q;  // [rad], dof
  // transmission (wam.toml): motor = j2mp · joint, counts per revolution, puck torque units per N·m
  std::array<double, kMaxDof * kMaxDof> j2mp{};
  std::array<double, kMaxDof> cts{}, ipnm{};
  // the property vocabulary: canonical names, the wide (32-bit) ones, and each firmware's ids
  std::vector<std::string> names;
  std::vector<bool> wide;
  PropertyTable motor_table{}, safety_table{}, monitor_table{};
  int motor_vers = 162, safety_vers = 162, monitor_vers = 6;
  double wake_time_s = 0.3;
  double heartbeat_timeout_s = 0.1;
  bool zeroed = false, start_awake = false, auto_activate = false, held_until_active = false;
  double max_catch_up_s = 0.002;
  double host_paced_s = 0.0;      // 0: wall-clock physics (EmulatorConfig.host_paced_s None)
  double reply_deadline_s = 0.0;  // 0: answer every request
  int mt_default = 4860;
  double vl1_mps = 1.8, vl2_mps = 2.0;
  int tl1 = 3402, tl2 = 4860;
  std::array<double, kMaxDof> idle_brake{0.060, 0.060, 0.060, 0.060, 0.0090, 0.0090, 0.00086};
  double end_offset = 0.35;  // the 4-DOF endpoint beyond frame 4 along its z [m]
  // The emulated lab's whole scene (the hand, the objects) rather than the arm alone: only the arm's
  // actuators are written, and a held arm is held joint by joint while the rest of the scene moves.
  bool shared_scene = false;
  size_t timing_samples = 20000, torque_log_samples = 200000;
};

// One injected fault (bridge/wam_lab/faults.py names what each promises).
struct Fault {
  enum Kind { kDrop, kDelay, kCorrupt, kStall, kReset, kGlitch, kStuckBrake, kHeartbeat } kind = kDrop;
  double rate = 0, delay_s = 0, factor = 1;
  int burst = 1, puck = 0, counts = 0, replies = 1;
  int direction = 0;  // drops: 0 replies, 1 commands, 2 both
  uint64_t seed = 0;
  std::string text;  // as the operator named it (the Python dataclass's repr), for the events
  // state
  int id = 0, burst_left = 0, glitch_left = 0;
  std::mt19937_64 rng{};
};

struct FaultCounts {
  uint64_t dropped = 0, delayed = 0, corrupted = 0, stalled = 0, glitched = 0;
};

class ArmEmulator {
 public:
  using Transmit = std::function<void(const CanFrame* frames, int count)>;
  // `model` and `data` are the arm's (the first dof joints j1.. and actuators m1..); kept, not owned.
  ArmEmulator(const EmulatorConfig& cfg, mjModel* model, mjData* data, Transmit transmit);

  // A puck's property (by name index) before start(): the initial values are the Python side's
  // (puck_emulator.puck_properties), one source of truth for both emulators.
  void set_props(int node, int name, int32_t value);
  void start(double now);
  // One frame from the host read at `now`, which reached the socket `waited_s` before.
  void on_frame(const CanFrame& f, double now, double waited_s);
  // Nothing read by `now` (a receive timeout): the physics and the safety module go on.
  void on_idle(double now);
  double clock() const;  // CLOCK_MONOTONIC [s]

  // the pendant and the cable
  void pendant_idle();
  void pendant_activate();
  void pendant_estop();
  void unplug_bus();
  void plug_bus();
  // faults: the id for clear_fault (0 for a reset, which happens once); throws std::invalid_argument
  int inject(Fault f);
  void clear_fault(int id);  // throws std::out_of_range for an id not in force
  void clear_faults();

  std::string snapshot_json() const;
  // Why the physics stopped (a diverged scene: it is then frozen), or empty.
  const std::string& error() const { return error_; }
  // (arrival, node, value) per packed torque slot; (arrival, read, replied, stepped, idle) per request
  const std::vector<std::array<double, 3>>& torque_log() const { return torque_log_; }
  size_t torque_log_head() const { return torque_head_; }
  bool torque_log_full() const { return torque_full_; }
  const std::vector<std::array<double, 5>>& timing_log() const { return timing_; }
  size_t timing_head() const { return timing_head_; }
  bool timing_full() const { return timing_full_; }
  void set_idle_since(double t) { idle_since_ = t; }

 private:
  struct Puck {
    int node = 0;
    std::vector<int32_t> props;  // by name index
    int stat = 0;
    double wake_at = -1;  // < 0: not waking
    int32_t torque_cmd = 0;
    bool safety = false;
    const PropertyTable* awake = nullptr;
  };
  const PropertyTable& table(const Puck& p) const { return p.stat == wamctl::wire::kStatReady ? *p.awake : cfg_.monitor_table; }
  bool in_group(const Puck& p, int group) const;
  int name_index(const char* name) const;
  int32_t& prop(Puck& p, int name) { return p.props[size_t(name)]; }
  int32_t prop(const Puck& p, int name) const { return p.props[size_t(name)]; }
  Puck& safety() { return pucks_[size_t(dof_)]; }
  const Puck& safety() const { return pucks_[size_t(dof_)]; }

  bool is_position_request(const CanFrame& f) const;
  bool too_late(double socket_t) const;
  bool answer_position_request(const CanFrame& f, double arrival, double socket_t);
  void on_message(const CanFrame& f, double now);
  void on_packed_torques(const CanFrame& f, int ntargets);
  void on_get(Puck& p, int prop_id, int name, bool position_group, double now);
  void on_set(Puck& p, int name, int32_t value, double now);
  int32_t value(Puck& p, int name, double now);
  void reset_puck(Puck& p, const std::string& why);

  bool advance(double now);
  double paced(double now);
  bool powered(const Puck& p) const;
  void apply_torques();
  void update_brakes();
  void wake_pucks(double now);
  void counts(double now, std::array<double, kMaxDof>& out) const;
  void read_out(std::array<double, kMaxDof>& c);
  void supervise(double now, bool moved, double bus_now);
  double point_speed(int body, const mjtNum* point);

  void send(const CanFrame& f);
  void transmit(CanFrame* frames, int count);
  void put(const CanFrame* frames, int count);
  void flush_delayed(double now);
  bool drops(int direction);
  double delay();
  bool corrupts();
  bool stalled(int node) const;
  bool heartbeat_lost() const;
  bool faults_active() const { return !faults_.empty(); }

  void software_safety_mode(int32_t value);
  void set_safety_mode(int mode, const std::string& why);
  void fault(int field, const std::string& why);
  int32_t pen() const;
  void event(const std::string& text);

  enum Field { kVelocity, kTorque, kVoltage, kHeartbeatField, kOther, kFields };

  EmulatorConfig cfg_;
  mjModel* m_;
  mjData* d_;
  Transmit transmit_;
  int dof_;
  std::array<int, kMaxDof> qadr_{}, vadr_{};
  std::array<double, kMaxDof * kMaxDof> j2pp_{};
  std::array<double, kMaxDof> offset_{}, base_damping_{}, joint_torque_{}, applied_units_{};
  std::array<double, kMaxDof * kMaxDof> brake_D_{}, brake_explicit_{};
  bool brake_explicit_any_ = false;
  std::array<int8_t, kMaxDof> braked_{};
  bool braked_known_ = false;
  std::array<double, kMaxDof> stuck_{};
  int elbow_body_, elbow_point_body_, end_body_, frame4_;
  std::vector<mjtNum> jacp_;
  std::vector<Puck> pucks_;  // motor pucks 1..dof, then the safety module
  // name indices used per frame
  int iP_, iTORQ_, iMODE_, iSTAT_, iMT_, iGRPA_, iGRPB_, iGRPC_, iPIDX_, iVL1_, iVL2_, iTL1_, iTL2_, iIFAULT_, iPEN_,
      iVERS_;
  int p_id_ = -1;  // P's id on the motor firmware

  double t0_ = -1, t_state_ = -1;
  int64_t steps_ = 0, lag_steps_ = 0;
  bool held_, armed_auto_activate_;
  uint64_t position_requests_ = 0, late_requests_ = 0, frames_rx_ = 0, frames_tx_ = 0, malformed_ = 0;
  uint64_t host_pauses_ = 0, frames_dropped_unplugged_ = 0;
  double last_position_request_ = -1, answered_at_ = -1, heartbeat_heard_ = -1;
  bool pausing_ = false, bus_connected_ = true;
  double rx_wire_ = 0, idle_since_ = 0;
  double elbow_speed_ = 0, end_speed_ = 0;
  bool speeds_known_ = false;
  std::array<int, kFields> pen_state_{};
  std::array<bool, kFields> latched_{};
  bool sample_taken_ = false;
  std::array<double, kMaxDof> sample_{};
  std::vector<CanFrame> outbox_;
  bool batching_ = false;
  struct Delayed {
    double due;
    std::array<CanFrame, 16> frames;
    int count;
  };
  std::vector<Delayed> delayed_;  // FIFO (due times are non-decreasing per delay value)
  std::vector<Fault> faults_;
  int next_fault_id_ = 1;
  FaultCounts fault_counts_;
  std::vector<std::string> events_;
  std::string error_;
  int bad_warnings_ = 0;  // MuJoCo's bad qpos/qvel/qacc warnings seen
  std::vector<std::array<double, 3>> torque_log_;
  size_t torque_head_ = 0;
  bool torque_full_ = false;
  std::vector<std::array<double, 5>> timing_;
  size_t timing_head_ = 0;
  bool timing_full_ = false;
};

}  // namespace wamemu
