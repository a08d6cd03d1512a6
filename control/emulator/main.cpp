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

#include "../wamd/can_bus.hpp"
#include "arm_emulator.hpp"

using wamemu::ArmEmulator;
using wamemu::EmulatorConfig;
using wamemu::Fault;

namespace {

const char* kHelp =
    "usage: wamemu --config FILE\n"
    "       wamemu --probe SECONDS [--rate HZ]   (how late this machine wakes a SCHED_FIFO thread, as JSON)\n"
    "  The compiled puck emulator of the Barrett WAM (issue 15). FILE is key = value lines\n"
    "  (bridge/wam_lab/compiled_emulator.py writes it): can (cannelloni:LOCAL_HOST:LOCAL_PORT:PEER_HOST:PEER_PORT\n"
    "  or socketcan:IFACE), mjcf (the arm's model), the transmission, the property tables and the\n"
    "  emulator's settings (puck_emulator.EmulatorConfig), realtime (try [default] or off), priority\n"
    "  (SCHED_FIFO, default 60: above wamd's 50, as the pucks answer before the host computes).\n"
    "  stdin takes one command per line, each answered by one line on stdout (ok ... | error ...):\n"
    "    snapshot | pendant idle|activate|estop | bus unplug|plug | inject KIND key=value... text=TEXT\n"
    "    | clear ID | clear_all | dump_torques PATH | dump_timing PATH | stop\n";

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  if (s.empty()) return out;
  size_t a = 0;
  for (size_t b; (b = s.find(sep, a)) != std::string::npos; a = b + 1) out.push_back(s.substr(a, b - a));
  out.push_back(s.substr(a));
  return out;
}

std::string trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r\n"), b = s.find_last_not_of(" \t\r\n");
  return a == std::string::npos ? "" : s.substr(a, b - a + 1);
}

std::vector<double> numbers(const std::string& key, const std::string& s) {
  std::vector<double> out;
  for (const auto& t : split(s, ',')) {
    try {
      out.push_back(std::stod(t));
    } catch (const std::exception&) {
      throw std::runtime_error(key + ": '" + t + "' is not a number");
    }
  }
  return out;
}

template <size_t N>
void fill(std::array<double, N>& a, const std::string& key, const std::string& s) {
  const auto v = numbers(key, s);
  if (v.size() > N) throw std::runtime_error(key + ": more than " + std::to_string(N) + " entries");
  std::copy(v.begin(), v.end(), a.begin());
}

struct Options {
  std::map<std::string, std::string> kv;
  const std::string& need(const std::string& k) const {
    const auto it = kv.find(k);
    if (it == kv.end()) throw std::runtime_error("the configuration has no '" + k + "'");
    return it->second;
  }
  std::string get(const std::string& k, const std::string& dflt) const {
    const auto it = kv.find(k);
    return it == kv.end() ? dflt : it->second;
  }
  double num(const std::string& k, double dflt) const {
    const auto it = kv.find(k);
    return it == kv.end() ? dflt : numbers(k, it->second).at(0);
  }
  bool flag(const std::string& k, bool dflt) const {
    const auto it = kv.find(k);
    return it == kv.end() ? dflt : it->second == "1" || it->second == "true";
  }
};

Options read_options(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot read the configuration " + path);
  Options o;
  std::string line;
  while (std::getline(f, line)) {
    line = trim(line);
    if (line.empty() || line[0] == '#') continue;
    const size_t eq = line.find('=');
    if (eq == std::string::npos) throw std::runtime_error(path + ": '" + line + "' is not key = value");
    o.kv[trim(line.substr(0, eq))] = trim(line.substr(eq + 1));
  }
  return o;
}

int name_of(const EmulatorConfig& c, const std::string& name) {
  for (size_t i = 0; i < c.names.size(); ++i)
    if (c.names[i] == name) return int(i);
  throw std::runtime_error("property '" + name + "' is not in the vocabulary (names)");
}

wamemu::PropertyTable table(const EmulatorConfig& c, const std::string& key, const std::string& s) {
  wamemu::PropertyTable t;
  t.fill(-1);
  for (const auto& e : split(s, ',')) {
    const size_t colon = e.find(':');
    if (colon == std::string::npos) throw std::runtime_error(key + ": '" + e + "' is not ID:NAME");
    const int id = std::stoi(e.substr(0, colon));
    if (id < 0 || id > 127) throw std::runtime_error(key + ": property id " + std::to_string(id) + " outside 0..127");
    t[size_t(id)] = int16_t(name_of(c, e.substr(colon + 1)));
  }
  return t;
}

EmulatorConfig config_from(const Options& o) {
  EmulatorConfig c;
  c.dof = int(o.num("dof", 4));
  c.timestep = o.num("timestep", c.timestep);
  if (o.kv.count("initial_q")) c.initial_q = numbers("initial_q", o.kv.at("initial_q"));
  fill(c.j2mp, "j2mp", o.need("j2mp"));
  fill(c.cts, "cts", o.need("cts"));
  fill(c.ipnm, "ipnm", o.need("ipnm"));
  c.names = split(o.need("names"), ',');
  c.wide.assign(c.names.size(), false);
  for (const auto& n : split(o.get("wide", ""), ',')) c.wide[size_t(name_of(c, n))] = true;
  c.motor_table = table(c, "motor_table", o.need("motor_table"));
  c.safety_table = table(c, "safety_table", o.need("safety_table"));
  c.monitor_table = table(c, "monitor_table", o.need("monitor_table"));
  c.monitor_vers = int(o.num("monitor_vers", c.monitor_vers));
  c.wake_time_s = o.num("wake_time_s", c.wake_time_s);
  c.heartbeat_timeout_s = o.num("heartbeat_timeout_s", c.heartbeat_timeout_s);
  c.zeroed = o.flag("zeroed", false);
  c.start_awake = o.flag("start_awake", false);
  c.auto_activate = o.flag("auto_activate", false);
  c.held_until_active = o.flag("held_until_active", false);
  c.max_catch_up_s = o.num("max_catch_up_s", c.max_catch_up_s);
  c.host_paced_s = o.num("host_paced_s", 0.0);
  c.reply_deadline_s = o.num("reply_deadline_s", 0.0);
  fill(c.idle_brake, "idle_brake", o.get("idle_brake", "0.060,0.060,0.060,0.060,0.0090,0.0090,0.00086"));
  c.end_offset = o.num("end_offset", c.end_offset);
  c.timing_samples = size_t(o.num("timing_samples", double(c.timing_samples)));
  c.torque_log_samples = size_t(o.num("torque_log_samples", double(c.torque_log_samples)));
  return c;
}

Fault parse_fault(const std::vector<std::string>& words, const std::string& text) {
  static const std::map<std::string, Fault::Kind> kinds = {
      {"drop", Fault::kDrop},   {"delay", Fault::kDelay},   {"corrupt", Fault::kCorrupt},
      {"stall", Fault::kStall}, {"reset", Fault::kReset},   {"glitch", Fault::kGlitch},
      {"brake", Fault::kStuckBrake}, {"heartbeat", Fault::kHeartbeat}};
  if (words.size() < 2 || !kinds.count(words[1]))
    throw std::invalid_argument("inject KIND: one of drop, delay, corrupt, stall, reset, glitch, brake, heartbeat");
  Fault f;
  f.kind = kinds.at(words[1]);
  f.text = text;
  for (size_t i = 2; i < words.size(); ++i) {
    const size_t eq = words[i].find('=');
    if (eq == std::string::npos) throw std::invalid_argument("inject: '" + words[i] + "' is not key=value");
    const std::string k = words[i].substr(0, eq), v = words[i].substr(eq + 1);
    if (k == "rate") f.rate = std::stod(v);
    else if (k == "delay_s") f.delay_s = std::stod(v);
    else if (k == "factor") f.factor = std::stod(v);
    else if (k == "burst") f.burst = std::stoi(v);
    else if (k == "puck") f.puck = std::stoi(v);
    else if (k == "counts") f.counts = std::stoi(v);
    else if (k == "replies") f.replies = std::stoi(v);
    else if (k == "direction") f.direction = std::stoi(v);
    else if (k == "seed") f.seed = std::stoull(v);
    else throw std::invalid_argument("inject: no key '" + k + "'");
  }
  return f;
}

template <size_t N>
size_t dump(const std::vector<std::array<double, N>>& rows, size_t head, bool full, const std::string& path) {
  // in time order: the ring's oldest row first
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) throw std::runtime_error("cannot write " + path);
  size_t n = 0;
  auto put = [&](size_t a, size_t b) {
    if (b > a) std::fwrite(rows[a].data(), sizeof(double) * N, b - a, f), n += b - a;
  };
  if (full) put(head, rows.size());
  put(0, head);
  std::fclose(f);
  return n;
}

// The machine's own part of the CAN misses (issue 15, item 4): a bare SCHED_FIFO thread (the
// emulator's and wamd's scheduling) woken at each tick of `rate` for `seconds`; how late it woke.
// A tick woken later than 3/4 of a period is one wamd misses whatever the emulator does (its
// replies may take until then), so that share is the floor under any emulator's misses here.
int probe(double seconds, double rate) {
  sched_param sp{};
  sp.sched_priority = 40;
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

}  // namespace

int main(int argc, char** argv) {
  std::string config_path;
  double probe_s = 0, probe_rate = 500;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    }
    if (a == "--config" && i + 1 < argc) config_path = argv[++i];
    else if (a == "--probe" && i + 1 < argc) probe_s = std::atof(argv[++i]);
    else if (a == "--rate" && i + 1 < argc) probe_rate = std::atof(argv[++i]);
    else {
      std::fprintf(stderr, "wamemu: unknown argument '%s'; expected --config FILE (see --help)\n", a.c_str());
      return 2;
    }
  }
  if (probe_s > 0) {
    if (!(probe_rate > 0 && probe_rate <= 10000)) {
      std::fprintf(stderr, "wamemu: --rate must be in (0, 10000] Hz, got %g\n", probe_rate);
      return 2;
    }
    return probe(probe_s, probe_rate);
  }
  if (config_path.empty()) {
    std::fprintf(stderr, "wamemu: --config FILE is required (see --help)\n");
    return 2;
  }
  std::unique_ptr<wamd::CanBus> bus;
  mjModel* model = nullptr;
  mjData* data = nullptr;
  std::unique_ptr<ArmEmulator> emu;
  Options opt;
  double poll_s = 0.001;
  try {
    opt = read_options(config_path);
    EmulatorConfig cfg = config_from(opt);
    poll_s = opt.num("poll_s", poll_s);
    char err[1000] = "";
    model = mj_loadXML(opt.need("mjcf").c_str(), nullptr, err, sizeof err);
    if (!model) throw std::runtime_error("cannot load the model " + opt.need("mjcf") + ": " + err);
    // the arm alone: contacts could only be self-contacts, and the collision envelopes overlap at
    // home where the real arm rests on its rubber stops (as the Python emulator's)
    if (opt.flag("contacts", false) == false) model->opt.disableflags |= mjDSBL_CONTACT;
    model->opt.timestep = cfg.timestep;
    data = mj_makeData(model);
    bus.reset(wamd::open_can(opt.need("can")));
    wamd::CanBus* b = bus.get();
    emu = std::make_unique<ArmEmulator>(cfg, model, data,
                                        [b](const wamemu::CanFrame* f, int n) { b->send_batch(f, n); });
    for (const auto& [k, v] : opt.kv) {  // props_NODE = NAME:value,...
      if (k.rfind("props_", 0) != 0) continue;
      const int node = std::stoi(k.substr(6));
      for (const auto& e : split(v, ',')) {
        const size_t colon = e.find(':');
        if (colon == std::string::npos) throw std::runtime_error(k + ": '" + e + "' is not NAME:VALUE");
        emu->set_props(node, name_of(cfg, e.substr(0, colon)), int32_t(std::stol(e.substr(colon + 1))));
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "wamemu: %s\n", e.what());
    return 2;
  }

  std::mutex mu;
  std::atomic<bool> stop{false};
  // the operator's pipe, on a thread of normal priority (started before the loop takes SCHED_FIFO)
  std::thread control([&] {
    std::string line;
    while (!stop && std::getline(std::cin, line)) {
      const auto words = split(trim(line), ' ');
      std::string reply = "ok";
      try {
        std::lock_guard<std::mutex> lock(mu);
        const std::string cmd = words.empty() ? "" : words[0];
        if (cmd == "snapshot") reply = "ok " + emu->snapshot_json();
        else if (cmd == "pendant" && words.size() == 2 && words[1] == "idle") emu->pendant_idle();
        else if (cmd == "pendant" && words.size() == 2 && words[1] == "activate") emu->pendant_activate();
        else if (cmd == "pendant" && words.size() == 2 && words[1] == "estop") emu->pendant_estop();
        else if (cmd == "bus" && words.size() == 2 && words[1] == "unplug") emu->unplug_bus();
        else if (cmd == "bus" && words.size() == 2 && words[1] == "plug") emu->plug_bus();
        else if (cmd == "inject") {
          const size_t t = line.find(" text=");
          const auto args = split(trim(line.substr(0, t)), ' ');
          reply = "ok " + std::to_string(emu->inject(parse_fault(args, t == std::string::npos ? "" : line.substr(t + 6))));
        } else if (cmd == "clear" && words.size() == 2) emu->clear_fault(std::stoi(words[1]));
        else if (cmd == "clear_all") emu->clear_faults();
        else if (cmd == "dump_torques" && words.size() == 2)
          reply = "ok " + std::to_string(dump(emu->torque_log(), emu->torque_log_head(), emu->torque_log_full(), words[1]));
        else if (cmd == "dump_timing" && words.size() == 2)
          reply = "ok " + std::to_string(dump(emu->timing_log(), emu->timing_head(), emu->timing_full(), words[1]));
        else if (cmd == "stop") stop = true;
        else reply = "error ValueError: unknown command '" + trim(line) + "' (see wamemu --help)";
      } catch (const std::out_of_range& e) {
        reply = std::string("error KeyError: ") + e.what();
      } catch (const std::exception& e) {
        reply = std::string("error ValueError: ") + e.what();
      }
      std::fputs((reply + "\n").c_str(), stdout);
      std::fflush(stdout);
    }
    stop = true;  // stdin closed: the owner is gone
  });

  bool rt = false;
  if (opt.get("realtime", "try") != "off") {
    sched_param sp{};
    sp.sched_priority = int(opt.num("priority", 60));
    const bool sched = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;  // this thread: the bus loop
    const bool locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    rt = sched && locked;
    if (!rt) std::fprintf(stderr, "wamemu: real-time scheduling unavailable; running best-effort\n");
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    emu->start(emu->clock());
    std::printf("ready {\"realtime\":%s,\"bus\":\"%s\"}\n", rt ? "true" : "false", bus->describe().c_str());
    std::fflush(stdout);
  }
  const int poll_us = int(poll_s * 1e6);
  wamemu::CanFrame f;
  while (!stop) {
    double waited = 0;
    bool got = bus->recv(f, poll_us, &waited);
    double now = emu->clock();
    if (!got) {
      // Silent until `now`, unless this process lost the processor (or was stopped) between the
      // timeout and the clock: then the frames that came meanwhile are there now, and the safety
      // module must judge its heartbeat on them, not on a silence that never was on the bus.
      got = bus->recv(f, 0, &waited);
      if (got) now = emu->clock();
    }
    std::lock_guard<std::mutex> lock(mu);
    if (got) emu->on_frame(f, now, waited);
    else emu->on_idle(now);
    emu->set_idle_since(emu->clock());
  }
  control.join();
  emu.reset();
  mj_deleteData(data);
  mj_deleteModel(model);
  return 0;
}
