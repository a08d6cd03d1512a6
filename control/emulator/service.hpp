// The compiled emulator as a service: its configuration (key = value text,
// written by bridge/wam_lab/compiled_emulator.py), the CAN bus it serves, the
// loop that feeds the bus's frames to the ArmEmulator on a SCHED_FIFO thread
// where permitted, and the operator's calls (one text line in, one out). Run
// by wamemu (its own process, main.cpp) and by the wamctl.emulator binding
// (a thread in the emulated lab's process, on the lab's shared scene).
#pragma once

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "../wamd/can_bus.hpp"
#include "arm_emulator.hpp"

namespace wamemu {

struct Options {
  std::map<std::string, std::string> kv;
  static Options parse(const std::string& text);  // key = value lines; '#' comments
  const std::string& need(const std::string& k) const;
  std::string get(const std::string& k, const std::string& dflt) const;
  double num(const std::string& k, double dflt) const;
  bool flag(const std::string& k, bool dflt) const;
};

class EmulatorService {
 public:
  // `model`/`data`: the arm's (standalone: wamemu's own) or the lab's whole scene (shared_scene = 1);
  // kept, not owned. Opens the bus named by `can`. Throws std::runtime_error / std::invalid_argument.
  EmulatorService(const Options& opt, mjModel* model, mjData* data);

  // Serves the bus until `stop`: on the calling thread, which it makes SCHED_FIFO at `priority` where
  // permitted (realtime = try); `on_ready(realtime)` once serving.
  void run(const std::atomic<bool>& stop, const std::function<void(bool)>& on_ready);
  // One operator call (wamemu --help lists them): "ok ..." or "error KIND: reason". Not "stop".
  std::string call(const std::string& line);
  // The scene's lock: every reader and writer of the shared MjData holds it (the loop does while it
  // handles a frame and steps the physics).
  std::recursive_mutex& mutex() { return mu_; }
  bool realtime() const { return realtime_; }
  bool busy_poll() const { return busy_poll_; }

 private:
  Options opt_;
  std::unique_ptr<wamd::CanBus> bus_;
  std::unique_ptr<ArmEmulator> emu_;
  std::recursive_mutex mu_;
  double poll_s_ = 0.001;   // physics advances at least this often (s)
  bool busy_poll_ = false;  // wait for frames in 1 µs polls (config busy_poll; Python's EmulatorConfig)
  bool realtime_ = false;
};

}  // namespace wamemu
