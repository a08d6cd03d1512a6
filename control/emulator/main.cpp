// wamemu: the compiled WAM puck emulator (issue 15, item 1), a process of its
// own. It serves the arm's pucks and safety module (arm_emulator.hpp) on a CAN
// transport (cannelloni over UDP, or SocketCAN) with the MuJoCo arm of the
// given MJCF, on a SCHED_FIFO thread where permitted, and takes the operator's
// calls (pendant, cable, faults, snapshots) as lines on stdin, one reply line
// each on stdout. Its configuration is a key = value file written by the
// Python side (bridge/wam_lab/compiled_emulator.py), which owns the figures.
#include <sched.h>
#include <sys/mman.h>

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <ctime>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "service.hpp"

using wamemu::ArmEmulator;
using wamemu::EmulatorConfig;
using wamemu::Fault;

namespace {

const char* kHelp =
    "usage: wamemu --config FILE\n"
    "       wamemu --probe SECONDS [--rate HZ] [--priority P]   (how late this machine wakes a SCHED_FIFO thread,\n"
    "                                              as JSON; defaults 500 Hz, priority 40: the emulator's)\n"
    "  The compiled puck emulator of the Barrett WAM (issue 15). FILE is key = value lines\n"
    "  (bridge/wam_lab/compiled_emulator.py writes it): can (cannelloni:LOCAL_HOST:LOCAL_PORT:PEER_HOST:PEER_PORT\n"
    "  or socketcan:IFACE), mjcf (the arm's model), the transmission, the property tables and the\n"
    "  emulator's settings (puck_emulator.EmulatorConfig), realtime (try [default] or off), priority\n"
    "  (SCHED_FIFO, default 40: below wamd's 50, as the Python emulator's process), busy_poll (0\n"
    "  [default]: wait asleep; 1: in 1 µs polls, as a real puck answers at once, costing a processor).\n"
    "  stdin takes one command per line, each answered by one line on stdout (ok ... | error ...):\n"
    "    snapshot | pendant idle|activate|estop | bus unplug|plug | inject KIND key=value... text=TEXT\n"
    "    | clear ID | clear_all | dump_torques PATH | dump_timing PATH | stop\n";

// The machine's own part of the CAN misses (issue 15, item 4): a bare SCHED_FIFO thread (the
// emulator's and wamd's scheduling) woken at each tick of `rate` for `seconds`; how late it woke.
// A tick woken later than 3/4 of a period is one wamd misses whatever the emulator does (its
// replies may take until then), so that share is the floor under any emulator's misses here.
int probe(double seconds, double rate, int priority) {
  sched_param sp{};
  sp.sched_priority = priority;
  const bool rt = sched_setscheduler(0, SCHED_FIFO, &sp) == 0 && mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
  const long period_ns = long(1e9 / rate);
  const long ticks = long(seconds * rate);
  std::vector<double> late_ms(size_t(std::max(ticks, 1L)));
  timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (long k = 0; k < ticks; ++k) {
    next.tv_nsec += period_ns;
    while (next.tv_nsec >= 1000000000L) next.tv_nsec -= 1000000000L, ++next.tv_sec;
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
    timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    late_ms[size_t(k)] = 1e3 * double(now.tv_sec - next.tv_sec) + 1e-6 * double(now.tv_nsec - next.tv_nsec);
  }
  std::vector<double> sorted = late_ms;
  std::sort(sorted.begin(), sorted.end());
  const double budget_ms = 0.75e3 / rate;
  long over = 0;
  for (double l : late_ms) over += l > budget_ms;
  auto pct = [&](double q) { return sorted[size_t(q * double(sorted.size() - 1))]; };
  std::printf("{\"rate_hz\": %.0f, \"ticks\": %ld, \"realtime\": %s, \"late_ms_p50\": %.3f, \"late_ms_p99\": %.3f, "
              "\"late_ms_max\": %.3f, \"budget_ms\": %.3f, \"over_budget\": %ld, \"over_budget_pct\": %.4f}\n",
              rate, ticks, rt ? "true" : "false", pct(0.5), pct(0.99), sorted.back(), budget_ms, over,
              100.0 * double(over) / double(std::max(ticks, 1L)));
  return 0;
}

std::string read_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot read the configuration " + path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

}  // namespace

int main(int argc, char** argv) {
  std::string config_path;
  double probe_s = 0, probe_rate = 500;
  int probe_priority = 40;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    }
    if (a == "--config" && i + 1 < argc) config_path = argv[++i];
    else if (a == "--probe" && i + 1 < argc) probe_s = std::atof(argv[++i]);
    else if (a == "--rate" && i + 1 < argc) probe_rate = std::atof(argv[++i]);
    else if (a == "--priority" && i + 1 < argc) probe_priority = std::atoi(argv[++i]);
    else {
      std::fprintf(stderr, "wamemu: unknown argument '%s'; expected --config FILE or --probe SECONDS [--rate HZ] "
                           "[--priority P] (see --help)\n",
                   a.c_str());
      return 2;
    }
  }
  if (probe_s > 0) {
    if (!(probe_rate > 0 && probe_rate <= 10000)) {
      std::fprintf(stderr, "wamemu: --rate must be in (0, 10000] Hz, got %g\n", probe_rate);
      return 2;
    }
    if (!(probe_priority >= 1 && probe_priority <= 99)) {
      std::fprintf(stderr, "wamemu: --priority must be in [1, 99] (SCHED_FIFO), got %d\n", probe_priority);
      return 2;
    }
    return probe(probe_s, probe_rate, probe_priority);
  }
  if (config_path.empty()) {
    std::fprintf(stderr, "wamemu: --config FILE is required (see --help)\n");
    return 2;
  }
  mjModel* model = nullptr;
  mjData* data = nullptr;
  std::unique_ptr<wamemu::EmulatorService> service;
  try {
    const wamemu::Options opt = wamemu::Options::parse(read_file(config_path));
    char err[1000] = "";
    model = mj_loadXML(opt.need("mjcf").c_str(), nullptr, err, sizeof err);
    if (!model) throw std::runtime_error("cannot load the model " + opt.need("mjcf") + ": " + err);
    // the arm alone: contacts could only be self-contacts, and the collision envelopes overlap at
    // home where the real arm rests on its rubber stops (as the Python emulator's)
    if (!opt.flag("contacts", false)) model->opt.disableflags |= mjDSBL_CONTACT;
    data = mj_makeData(model);
    service = std::make_unique<wamemu::EmulatorService>(opt, model, data);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "wamemu: %s\n", e.what());
    return 2;
  }
  std::atomic<bool> stop{false};
  // the operator's pipe, on a thread of normal priority (started before the loop takes SCHED_FIFO)
  std::thread control([&] {
    std::string line;
    while (!stop && std::getline(std::cin, line)) {
      const bool last = line.rfind("stop", 0) == 0;
      const std::string reply = last ? "ok" : service->call(line);
      std::fputs((reply + "\n").c_str(), stdout);
      std::fflush(stdout);
      if (last) break;
    }
    stop = true;  // asked to, or stdin closed: the owner is gone
  });
  service->run(stop, [&](bool rt) {
    std::printf("ready {\"realtime\":%s,\"busy_poll\":%s}\n", rt ? "true" : "false",
                service->busy_poll() ? "true" : "false");
    std::fflush(stdout);
  });
  control.join();
  service.reset();
  mj_deleteData(data);
  mj_deleteModel(model);
  return 0;
}
