#include "service.hpp"

#include <sched.h>
#include <sys/mman.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace wamemu {

namespace {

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
  c.shared_scene = o.flag("shared_scene", false);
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

}  // namespace

Options Options::parse(const std::string& text) {
  Options o;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    line = trim(line);
    if (line.empty() || line[0] == '#') continue;
    const size_t eq = line.find('=');
    if (eq == std::string::npos) throw std::runtime_error("configuration: '" + line + "' is not key = value");
    o.kv[trim(line.substr(0, eq))] = trim(line.substr(eq + 1));
  }
  return o;
}

const std::string& Options::need(const std::string& k) const {
  const auto it = kv.find(k);
  if (it == kv.end()) throw std::runtime_error("the configuration has no '" + k + "'");
  return it->second;
}

std::string Options::get(const std::string& k, const std::string& dflt) const {
  const auto it = kv.find(k);
  return it == kv.end() ? dflt : it->second;
}

double Options::num(const std::string& k, double dflt) const {
  const auto it = kv.find(k);
  return it == kv.end() ? dflt : numbers(k, it->second).at(0);
}

bool Options::flag(const std::string& k, bool dflt) const {
  const auto it = kv.find(k);
  return it == kv.end() ? dflt : it->second == "1" || it->second == "true";
}

EmulatorService::EmulatorService(const Options& opt, mjModel* model, mjData* data) : opt_(opt) {
  EmulatorConfig cfg = config_from(opt_);
  poll_s_ = opt_.num("poll_s", poll_s_);
  busy_poll_ = opt_.flag("busy_poll", false);
  bus_.reset(wamd::open_can(opt_.need("can")));
  wamd::CanBus* b = bus_.get();
  emu_ = std::make_unique<ArmEmulator>(cfg, model, data, [b](const CanFrame* f, int n) { b->send_batch(f, n); });
  for (const auto& [k, v] : opt_.kv) {  // props_NODE = NAME:value,...
    if (k.rfind("props_", 0) != 0) continue;
    const int node = std::stoi(k.substr(6));
    for (const auto& e : split(v, ',')) {
      const size_t colon = e.find(':');
      if (colon == std::string::npos) throw std::runtime_error(k + ": '" + e + "' is not NAME:VALUE");
      emu_->set_props(node, name_of(cfg, e.substr(0, colon)), int32_t(std::stol(e.substr(colon + 1))));
    }
  }
}

void EmulatorService::run(const std::atomic<bool>& stop, const std::function<void(bool)>& on_ready) {
  if (opt_.get("realtime", "try") != "off") {
    sched_param sp{};
    sp.sched_priority = int(opt_.num("priority", 40));
    // this thread only (the bus loop); a process of its own also locks its memory
    const bool sched = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) == 0;
    const bool locked = !opt_.flag("lock_memory", true) || mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    realtime_ = sched && locked;
    if (!sched) std::fprintf(stderr, "wamemu: real-time scheduling unavailable; running best-effort\n");
    else if (!locked) std::fprintf(stderr, "wamemu: SCHED_FIFO, but memory could not be locked (page faults may stall it)\n");
  }
  {
    std::lock_guard<std::recursive_mutex> lock(mu_);
    emu_->start(emu_->clock());
  }
  on_ready(realtime_);
  const int poll_us = int(poll_s_ * 1e6);
  CanFrame f;
  while (!stop) {
    double waited = 0;
    bool got = false;
    if (busy_poll_) {
      // 1 µs waits, never a long sleep: a thread asleep may wake late (up to ~1.6 ms measured on a
      // VM), a real puck does not; each wait still lets the kernel's own threads here run
      const double until = emu_->clock() + poll_s_;
      while (!stop && !(got = bus_->recv(f, 1, &waited)) && emu_->clock() < until) {
      }
    } else {
      got = bus_->recv(f, poll_us, &waited);
    }
    double now = emu_->clock();
    if (!got) {
      // Silent until `now`, unless this thread lost the processor (or the process was stopped)
      // between the timeout and the clock: then the frames that came meanwhile are there now, and
      // the safety module must judge its heartbeat on them, not on a silence that never was on the bus.
      got = bus_->recv(f, 0, &waited);
      if (got) now = emu_->clock();
    }
    std::lock_guard<std::recursive_mutex> lock(mu_);
    if (got) emu_->on_frame(f, now, waited);
    else emu_->on_idle(now);
    emu_->set_idle_since(emu_->clock());
  }
}

std::string EmulatorService::call(const std::string& raw) {
  const std::string line = trim(raw);
  const auto words = split(line, ' ');
  const std::string cmd = words.empty() ? "" : words[0];
  try {
    // the logs are copied under the lock and written after it: a file write must not stall the bus
    if ((cmd == "dump_torques" || cmd == "dump_timing") && words.size() == 2) {
      std::unique_lock<std::recursive_mutex> lock(mu_);
      if (cmd == "dump_torques") {
        const auto rows = emu_->torque_log();
        const size_t head = emu_->torque_log_head();
        const bool full = emu_->torque_log_full();
        lock.unlock();
        return "ok " + std::to_string(dump(rows, head, full, words[1]));
      }
      const auto rows = emu_->timing_log();
      const size_t head = emu_->timing_head();
      const bool full = emu_->timing_full();
      lock.unlock();
      return "ok " + std::to_string(dump(rows, head, full, words[1]));
    }
    std::lock_guard<std::recursive_mutex> lock(mu_);
    if (cmd == "snapshot") return "ok " + emu_->snapshot_json();
    if (cmd == "pendant" && words.size() == 2 && words[1] == "idle") emu_->pendant_idle();
    else if (cmd == "pendant" && words.size() == 2 && words[1] == "activate") emu_->pendant_activate();
    else if (cmd == "pendant" && words.size() == 2 && words[1] == "estop") emu_->pendant_estop();
    else if (cmd == "bus" && words.size() == 2 && words[1] == "unplug") emu_->unplug_bus();
    else if (cmd == "bus" && words.size() == 2 && words[1] == "plug") emu_->plug_bus();
    else if (cmd == "inject") {
      const size_t t = line.find(" text=");
      const auto args = split(trim(line.substr(0, t)), ' ');
      return "ok " + std::to_string(emu_->inject(parse_fault(args, t == std::string::npos ? "" : line.substr(t + 6))));
    } else if (cmd == "clear" && words.size() == 2) emu_->clear_fault(std::stoi(words[1]));
    else if (cmd == "clear_all") emu_->clear_faults();
    else return "error ValueError: unknown command '" + line + "' (see wamemu --help)";
  } catch (const std::out_of_range& e) {
    return std::string("error KeyError: ") + e.what();
  } catch (const std::exception& e) {
    return std::string("error ValueError: ") + e.what();
  }
  return "ok";
}

}  // namespace wamemu
