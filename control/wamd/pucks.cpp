#include "pucks.hpp"

#include <chrono>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace wamd {

using namespace wamctl;
using wamctl::wire::CanFrame;
namespace w = wamctl::wire;

namespace {
double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
}  // namespace

void PropertyTables::load(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("cannot read the puck property table " + path);
  std::string line;
  bool header = false;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> cells;
    std::stringstream ss(line);
    for (std::string c; std::getline(ss, c, ',');) cells.push_back(c);
    if (!header) {
      if (cells.empty() || cells[0] != "property") throw std::runtime_error(path + ": first column must be 'property'");
      for (size_t i = 1; i < cells.size(); ++i) {
        const std::string& c = cells[i];
        Column col{c, 0, 1 << 30};
        const auto us = c.find("_vers_");
        if (us != std::string::npos) {
          col.kind = c.substr(0, us);
          const std::string r = c.substr(us + 6);
          if (r.rfind("<", 0) == 0) col.hi = std::stoi(r.substr(1)) - 1;
          else if (r.rfind(">=", 0) == 0) col.lo = std::stoi(r.substr(2));
          else if (r.find('-') != std::string::npos) {
            col.lo = std::stoi(r.substr(0, r.find('-')));
            col.hi = std::stoi(r.substr(r.find('-') + 1));
          } else col.lo = col.hi = std::stoi(r);
        }
        columns_.push_back(col);
      }
      header = true;
      continue;
    }
    std::vector<int> ids;
    for (size_t i = 1; i < cells.size(); ++i) ids.push_back(std::stoi(cells[i]));
    ids_[cells[0]] = ids;
  }
  if (!header) throw std::runtime_error(path + ": empty property table");
}

int PropertyTables::id(const std::string& kind, int vers, const std::string& name) const {
  const auto it = ids_.find(name);
  if (it == ids_.end()) return -1;
  for (size_t c = 0; c < columns_.size(); ++c)
    if (columns_[c].kind == kind && vers >= columns_[c].lo && vers <= columns_[c].hi)
      return c < it->second.size() ? it->second[c] : -1;
  return -1;
}

PuckHost::PuckHost(CanBus& bus, const PropertyTables& tables, const PuckConfig& cfg)
    : bus_(bus), tables_(tables), cfg_(cfg), n_(cfg.dof) {
  counts_ = VecN::Zero(n_);
}

void PuckHost::set(uint32_t to, int prop, int32_t value, int width) { bus_.send(w::encode_set(to, prop, value, width)); }

int PuckHost::get(int node, int prop, double timeout_s) {
  bus_.send(w::encode_get(w::host_to_node(node), prop));
  const double deadline = now_s() + timeout_s;
  CanFrame f;
  while (now_s() < deadline) {
    if (!bus_.recv(f, 2000)) continue;
    int p;
    int32_t v;
    if (w::id_is_group(f.id) && w::id_from(f.id) == node && w::id_to(f.id) == w::kGroupPropertyReply &&
        w::decode_property(f, p, v) && p == prop)
      return v;
  }
  throw std::runtime_error("puck " + std::to_string(node) + ": no reply to GET " + std::to_string(prop) + " within " +
                           std::to_string(int(timeout_s * 1000)) + " ms");
}

void PuckHost::start(bool zero_if_needed) {
  const int STAT = 5, VERS = 0;
  // enumerate the safety module and the arm's pucks
  safety_vers_ = get(w::kNodeSafety, VERS, cfg_.reply_timeout_s);
  if (safety_vers_ < cfg_.safety_vers_min)
    throw std::runtime_error("safety module firmware VERS " + std::to_string(safety_vers_) + " unexpected (need >= " +
                             std::to_string(cfg_.safety_vers_min) + "); --override-firmware to run anyway");
  bool awake = true;
  for (int n = 1; n <= n_; ++n) awake = get(n, STAT, cfg_.reply_timeout_s) == w::kStatReady && awake;
  const int vl1 = tables_.id("safety", safety_vers_, "VL1"), vl2 = tables_.id("safety", safety_vers_, "VL2");
  if (vl1 < 0 || vl2 < 0) throw std::runtime_error("safety firmware has no VL1/VL2");
  // the thesis's order (B.2.2): VL1, VL2, STAT, MT
  set(w::host_to_node(w::kNodeSafety), vl1, int32_t(std::lround(cfg_.vl1_mps * 4096)), 16);
  set(w::host_to_node(w::kNodeSafety), vl2, int32_t(std::lround(cfg_.vl2_mps * 4096)), 16);
  if (!awake) {
    set(w::host_to_group(w::kGroupAllMotors), STAT, w::kStatReady, 16);
    std::this_thread::sleep_for(std::chrono::duration<double>(cfg_.wake_time_s));
  }
  for (int n = 1; n <= n_; ++n) {
    const int stat = get(n, STAT, cfg_.reply_timeout_s);
    if (stat != w::kStatReady) throw std::runtime_error("puck " + std::to_string(n) + ": STAT " + std::to_string(stat) +
                                                     " after wake-up, expected 2 (READY)");
    const int vers = get(n, VERS, cfg_.reply_timeout_s);
    if (vers < cfg_.motor_vers_min)
      throw std::runtime_error("puck " + std::to_string(n) + ": motor firmware VERS " + std::to_string(vers) +
                               " unexpected (need >= " + std::to_string(cfg_.motor_vers_min) + ")");
    if (n == 1) motor_vers_ = vers;
    else if (vers != motor_vers_)
      throw std::runtime_error("pucks run different firmware (" + std::to_string(motor_vers_) + " and " +
                               std::to_string(vers) + ")");
  }
  p_id_ = tables_.id("motor", motor_vers_, "P");
  torq_id_ = tables_.id("motor", motor_vers_, "TORQ");
  const int mt = tables_.id("motor", motor_vers_, "MT"), cts = tables_.id("motor", motor_vers_, "CTS"),
            ipnm = tables_.id("motor", motor_vers_, "IPNM");
  mode_id_ = tables_.id("safety", safety_vers_, "MODE");
  if (p_id_ < 0 || torq_id_ < 0 || mt < 0 || cts < 0 || ipnm < 0) throw std::runtime_error("motor firmware lacks P/TORQ/MT/CTS/IPNM");
  set(w::host_to_group(w::kGroupAllMotors), mt, cfg_.max_torque, 16);
  // transmission from the pucks' own CTS and IPNM (LB LowLevelWam)
  VecN c(n_), ip(n_);
  for (int n = 1; n <= n_; ++n) {
    c[n - 1] = get(n, cts, cfg_.reply_timeout_s);
    ip[n - 1] = get(n, ipnm, cfg_.reply_timeout_s);
    if (c[n - 1] <= 0 || ip[n - 1] <= 0) throw std::runtime_error("puck " + std::to_string(n) + ": CTS/IPNM not positive");
  }
  MatN j2pp = (c / (2 * M_PI)).asDiagonal() * cfg_.j2mp;
  p2jp_ = j2pp.inverse();
  j2pt_ = ip.asDiagonal() * MatN(cfg_.j2mp.inverse().transpose());
  // zero at home unless the safety module says the arm is zeroed
  const int zero_id = tables_.id("safety", safety_vers_, "ZERO"), ifault = tables_.id("safety", safety_vers_, "IFAULT");
  const int zero = zero_id >= 0 ? get(w::kNodeSafety, zero_id, cfg_.reply_timeout_s) : 0;
  if (zero != 1) {
    if (!zero_if_needed) throw std::runtime_error("the arm is not zeroed and zeroing is disabled");
    if (ifault >= 0) set(w::host_to_node(w::kNodeSafety), ifault, 5);
    const VecN counts = j2pp * cfg_.home;
    for (int n = 1; n <= n_; ++n) set(w::host_to_node(n), p_id_, int32_t(std::floor(counts[n - 1])));
    if (zero_id >= 0) set(w::host_to_node(w::kNodeSafety), zero_id, 1);
    zeroed_now_ = true;
  }
  safety_mode_ = mode_id_ >= 0 ? get(w::kNodeSafety, mode_id_, cfg_.reply_timeout_s) : -1;
}

void PuckHost::request_positions() {
  // drop replies still queued from an earlier tick: a late answer to the
  // previous request would read as the current position (and a velocity jump)
  CanFrame f;
  for (int k = 0; k < 64 && bus_.recv(f, 0); ++k) handle_async(f);
  got_mask_ = 0;
  bus_.send(w::encode_get(w::host_to_group(w::kGroupWam), p_id_));
}

void PuckHost::handle_async(const CanFrame& f) {
  int p;
  int32_t v;
  if (w::id_is_group(f.id) && w::id_from(f.id) == w::kNodeSafety && w::id_to(f.id) == w::kGroupPropertyReply &&
      w::decode_property(f, p, v) && p == mode_id_)
    safety_mode_ = v;
}

bool PuckHost::collect_positions(int budget_us, VecN& q) {
  const int all = (1 << n_) - 1;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::microseconds(budget_us);
  CanFrame f;
  // Past the budget the replies already queued are still taken (a bounded number, no wait):
  // wamd may have lost the processor while they came, and they answer this tick's request
  // (older ones were dropped when it was sent).
  int late_frames = 0;
  while (got_mask_ != all) {
    const auto left = std::chrono::duration_cast<std::chrono::microseconds>(deadline - std::chrono::steady_clock::now()).count();
    if (left <= 0 && ++late_frames > 64) break;
    if (!bus_.recv(f, int(std::max<long>(left, 0)))) {
      if (left <= 0) break;
      continue;
    }
    const int from = w::id_from(f.id);
    int32_t counts;
    if (w::id_is_group(f.id) && w::id_to(f.id) == w::kGroupPositionReply && from >= 1 && from <= n_ &&
        w::decode_packed_position(f, counts)) {
      counts_[from - 1] = counts;
      got_mask_ |= 1 << (from - 1);
    } else {
      handle_async(f);
    }
  }
  if (got_mask_ != all) return false;
  q.noalias() = p2jp_ * counts_;
  return true;
}

void PuckHost::send_torques(const VecN& tau) {
  VecN puck = j2pt_ * tau;
  int32_t v[7];
  for (int i = 0; i < n_; ++i) v[i] = int32_t(std::floor(std::clamp(puck[i], -double(w::kMaxPuckTorque), double(w::kMaxPuckTorque))));
  bus_.send(w::encode_packed_torques(w::host_to_group(w::kGroupTorqueLower), torq_id_, v, std::min(n_, 4)));
  if (n_ > 4) bus_.send(w::encode_packed_torques(w::host_to_group(w::kGroupTorqueUpper), torq_id_, v + 4, n_ - 4));
}

void PuckHost::send_zero_torques() { send_torques(VecN::Zero(n_)); }

void PuckHost::request_idle() {
  if (mode_id_ >= 0) set(w::host_to_node(w::kNodeSafety), mode_id_, w::kSafetyIdle, 16);
}
void PuckHost::poll_safety_mode() {
  if (mode_id_ >= 0) bus_.send(w::encode_get(w::host_to_node(w::kNodeSafety), mode_id_));
}

}  // namespace wamd
