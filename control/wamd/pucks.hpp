// The host side of the Barrett puck protocol (barrett_protocol.md §2-8;
// thesis B.2.2), as wamd runs it: enumerate, check firmware, the thesis's
// initialisation order (VL1, VL2, STAT, MT), zero at home, then every tick
// one position request to group 4 and packed torques to groups 1/2.
// Python twin: bridge/wam_bridge/puck_host.py.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "can_bus.hpp"
#include "wamctl/types.hpp"

namespace wamd {

// Property name -> id for one puck kind and firmware version, read from the
// CSV that ships with wam_bridge (libbarrett's property_list.cpp).
class PropertyTables {
 public:
  void load(const std::string& csv_path);  // throws std::runtime_error
  // -1 when the property is not supported by that firmware.
  int id(const std::string& kind, int vers, const std::string& name) const;

 private:
  struct Column {
    std::string kind;
    int lo, hi;
  };
  std::vector<Column> columns_;
  std::map<std::string, std::vector<int>> ids_;
};

struct PuckConfig {
  int dof = 4;
  int motor_vers_min = 61, safety_vers_min = 61;
  double vl1_mps = 1.5, vl2_mps = 2.0;
  int max_torque = 4000;       // MT (thesis B.2.2)
  double wake_time_s = 1.0;    // LB Puck::wake
  double reply_timeout_s = 0.05;
  wamctl::MatN j2mp;           // motor = j2mp · joint
  wamctl::VecN home;
};

class PuckHost {
 public:
  PuckHost(CanBus& bus, const PropertyTables& tables, const PuckConfig& cfg);
  // The whole start-up. Throws std::runtime_error naming the failing puck.
  // Also the re-initialisation after a lost bus or an E-stop (same order;
  // pucks that are still awake are not woken again, so it takes a few ms).
  void start(bool zero_if_needed);
  bool zeroed_at_start() const { return zeroed_now_; }

  // ---- per tick (no allocation) ----
  void request_positions();
  // Collects replies until all pucks answered or the deadline (µs from now)
  // passes, then those already queued; also picks up safety-module MODE
  // replies. True when complete.
  bool collect_positions(int budget_us, wamctl::VecN& q);
  void send_torques(const wamctl::VecN& tau);
  void send_zero_torques();
  void poll_safety_mode();      // GET MODE to the safety module; the reply arrives later
  // SET MODE = IDLE on the safety module: software may lower the mode (never
  // raise it), and an idled arm's motors brake (WAM manual D1001 §7.5).
  void request_idle();
  int safety_mode() const { return safety_mode_; }  // -1 unknown, 0 E-stop, 1 idle, 2 active
  int motor_vers() const { return motor_vers_; }
  int safety_vers() const { return safety_vers_; }

 private:
  int get(int node, int prop, double timeout_s);
  void set(uint32_t to, int prop, int32_t value, int width = 32);
  void handle_async(const CanFrame& f);

  CanBus& bus_;
  const PropertyTables& tables_;
  PuckConfig cfg_;
  int n_;
  int motor_vers_ = 0, safety_vers_ = 0;
  int p_id_ = 48, torq_id_ = 42, mode_id_ = 8;
  int safety_mode_ = -1;
  bool zeroed_now_ = false;
  wamctl::MatN p2jp_, j2pt_;  // counts -> joint rad; joint N·m -> puck units
  wamctl::VecN counts_;
  int got_mask_ = 0;
};

}  // namespace wamd
