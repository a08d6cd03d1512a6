#include "arm_emulator.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <stdexcept>

namespace wamemu {

namespace w = wamctl::wire;

namespace {
constexpr int kSafe = 1, kWarn = 2, kFaultBits = 4;
constexpr int32_t kPenIdleLight = 1 << 24, kPenActiveLight = 1 << 25, kPenNoButton = 0b11 << 26;
const char* kFieldNames[] = {"VELOCITY", "TORQUE", "VOLTAGE", "HEARTBEAT", "OTHER"};
const char* kModeNames[] = {"ESTOP", "IDLE", "ACTIVE"};

std::string fmt(const char* f, double a) {
  char b[64];
  std::snprintf(b, sizeof b, f, a);
  return b;
}

std::string nodes_text(const std::vector<int>& v) {
  std::string s = "[";
  for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + std::to_string(v[i]);
  return s + "]";
}
}  // namespace

double ArmEmulator::clock() const {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

int ArmEmulator::name_index(const char* name) const {
  for (size_t i = 0; i < cfg_.names.size(); ++i)
    if (cfg_.names[i] == name) return int(i);
  return -1;
}

ArmEmulator::ArmEmulator(const EmulatorConfig& cfg, mjModel* model, mjData* data, Transmit transmit)
    : cfg_(cfg), m_(model), d_(data), transmit_(std::move(transmit)), dof_(cfg.dof) {
  if (dof_ < 1 || dof_ > kMaxDof) throw std::invalid_argument("dof must be 1..7");
  cfg_.timestep = m_->opt.timestep;  // the model's: the physics steps by it
  for (int j = 0; j < dof_; ++j) {
    const std::string jn = "j" + std::to_string(j + 1), an = "m" + std::to_string(j + 1);
    const int id = mj_name2id(m_, mjOBJ_JOINT, jn.c_str());
    if (id < 0) throw std::invalid_argument("the model has no joint " + jn);
    qadr_[size_t(j)] = m_->jnt_qposadr[id];
    vadr_[size_t(j)] = m_->jnt_dofadr[id];
    if (mj_name2id(m_, mjOBJ_ACTUATOR, an.c_str()) != j)
      throw std::invalid_argument("the arm's motors m1..m" + std::to_string(dof_) + " must be the first actuators");
  }
  elbow_body_ = mj_name2id(m_, mjOBJ_BODY, "link3");
  elbow_point_body_ = end_body_ = mj_name2id(m_, mjOBJ_BODY, "link4");
  frame4_ = mj_name2id(m_, mjOBJ_SITE, "frame4");
  if (elbow_body_ < 0 || end_body_ < 0 || frame4_ < 0)
    throw std::invalid_argument("the model needs bodies link3, link4 and site frame4 (the safety module's points)");
  jacp_.assign(size_t(3 * m_->nv), 0.0);
  const size_t n = size_t(dof_);
  for (size_t i = 0; i < n; ++i)
    for (size_t j = 0; j < n; ++j) j2pp_[i * n + j] = cfg_.cts[i] / (2 * M_PI) * cfg_.j2mp[i * n + j];
  if (!cfg_.initial_q.empty()) {
    if (cfg_.initial_q.size() != n) throw std::invalid_argument("initial_q must have dof entries");
    for (size_t j = 0; j < n; ++j) d_->qpos[qadr_[j]] = cfg_.initial_q[j];
  }
  mj_forward(m_, d_);
  for (size_t i = 0; i < n; ++i) {
    double c = 0;
    for (size_t j = 0; j < n; ++j) c += j2pp_[i * n + j] * d_->qpos[qadr_[j]];
    offset_[i] = cfg_.zeroed ? 0.0 : -c;
    base_damping_[i] = m_->dof_damping[vadr_[i]];
    stuck_[i] = 1.0;
  }
  iP_ = name_index("P");
  iTORQ_ = name_index("TORQ");
  iMODE_ = name_index("MODE");
  iSTAT_ = name_index("STAT");
  iMT_ = name_index("MT");
  iGRPA_ = name_index("GRPA");
  iGRPB_ = name_index("GRPB");
  iGRPC_ = name_index("GRPC");
  iPIDX_ = name_index("PIDX");
  iVL1_ = name_index("VL1");
  iVL2_ = name_index("VL2");
  iTL1_ = name_index("TL1");
  iTL2_ = name_index("TL2");
  iIFAULT_ = name_index("IFAULT");
  iPEN_ = name_index("PEN");
  iVERS_ = name_index("VERS");
  for (int k : {iP_, iTORQ_, iMODE_, iSTAT_, iMT_, iGRPA_, iGRPB_, iGRPC_, iPIDX_, iVL1_, iVL2_, iTL1_, iTL2_, iIFAULT_,
                iPEN_, iVERS_})
    if (k < 0) throw std::invalid_argument("the property vocabulary lacks a property the emulator uses");
  for (int id = 0; id < 128; ++id)
    if (cfg_.motor_table[size_t(id)] == iP_) p_id_ = id;
  pucks_.resize(n + 1);
  for (size_t i = 0; i <= n; ++i) {
    Puck& p = pucks_[i];
    p.props.assign(cfg_.names.size(), 0);
    p.safety = i == n;
    p.node = p.safety ? w::kNodeSafety : int(i) + 1;
    p.awake = p.safety ? &cfg_.safety_table : &cfg_.motor_table;
    p.stat = p.safety || cfg_.start_awake ? w::kStatReady : w::kStatReset;
  }
  held_ = cfg_.held_until_active;
  armed_auto_activate_ = cfg_.auto_activate;
  pen_state_.fill(kSafe);
  outbox_.reserve(16);
  delayed_.reserve(4096);  // 1 s of delayed reply datagrams at 1 kHz, twice over
  torque_log_.resize(std::max<size_t>(1, cfg_.torque_log_samples));
  timing_.resize(std::max<size_t>(1, cfg_.timing_samples));
  update_brakes();  // every puck starts unpowered: braked
}

// The initial properties come from the Python side (puck_emulator.puck_properties): set through
// this once before start() by main.cpp.
void ArmEmulator::set_props(int node, int name, int32_t value) {
  for (auto& p : pucks_)
    if (p.node == node && name >= 0 && size_t(name) < p.props.size()) p.props[size_t(name)] = value;
}

void ArmEmulator::start(double now) {
  if (t0_ < 0) t0_ = now;
}

// ------------------------------------------------------------------ frames

bool ArmEmulator::is_position_request(const CanFrame& f) const {
  return f.id == w::host_to_group(w::kGroupWam) && f.len == 1 && !(f.data[0] & 0x80);
}

bool ArmEmulator::too_late(double socket_t) const {
  return cfg_.reply_deadline_s > 0 && clock() - socket_t > cfg_.reply_deadline_s;
}

void ArmEmulator::on_frame(const CanFrame& f, double now, double waited_s) {
  const double socket_t = now - std::max(waited_s, 0.0);  // the bus's time: when it reached the socket
  const double bus_now = socket_t;
  rx_wire_ = bus_now;
  bool got = true;
  if (!bus_connected_) {
    ++frames_dropped_unplugged_;  // the cable is pulled: it never reached the arm
    got = false;
  }
  if (faults_active() || !delayed_.empty()) {
    if (got && drops(1)) got = false;
    flush_delayed(clock());
  }
  bool stepped;
  const bool request = got && is_position_request(f);
  if (request) {
    // an encoder is sampled when asked: answer from the state as it is, then let the physics catch up
    const double read = now;
    const double arrival = now - std::min(std::max(waited_s, 0.0), cfg_.max_catch_up_s);
    if (too_late(socket_t)) {
      ++late_requests_;  // of no use any more: a missed tick
      last_position_request_ = arrival;
    } else if (!answer_position_request(f, arrival, socket_t)) {
      on_message(f, arrival);
    }
    const double replied = clock();
    stepped = advance(now);
    auto& row = timing_[timing_head_];
    row = {socket_t, read, replied, clock(), idle_since_};
    if (++timing_head_ == timing_.size()) timing_head_ = 0, timing_full_ = true;
  } else {
    stepped = advance(now);
    if (got) on_message(f, now);
  }
  if (request) last_position_request_ = bus_now;
  supervise(now, stepped, bus_now);
}

void ArmEmulator::on_idle(double now) {
  rx_wire_ = now;
  if (faults_active() || !delayed_.empty()) flush_delayed(clock());
  const bool stepped = advance(now);
  supervise(now, stepped, now);
}

bool ArmEmulator::in_group(const Puck& p, int group) const {
  if (p.safety) return false;
  if (p.stat != w::kStatReady) return group == w::kGroupAllMotors;
  return group == prop(p, iGRPA_) || group == prop(p, iGRPB_) || group == prop(p, iGRPC_);
}

bool ArmEmulator::answer_position_request(const CanFrame& f, double now, double socket_t) {
  // the common case without the general dispatch: every motor puck awake, in group 4, P at this id
  const int id = f.data[0] & 0x7F;
  for (int i = 0; i < dof_; ++i) {
    const Puck& p = pucks_[size_t(i)];
    if (p.stat != w::kStatReady || p.wake_at >= 0 || (*p.awake)[size_t(id)] != iP_ || !in_group(p, w::kGroupWam)) return false;
  }
  ++frames_rx_;
  position_requests_ += uint64_t(dof_);
  last_position_request_ = now;
  if (armed_auto_activate_) {
    armed_auto_activate_ = false;
    pendant_activate();
  }
  std::array<double, kMaxDof> c{};
  counts(now, c);
  if (too_late(socket_t)) {  // again: this thread may lose the processor in between
    ++late_requests_;
    return true;
  }
  read_out(c);  // only a reply that goes out carries a glitch
  std::array<CanFrame, kMaxDof> out;
  int k = 0;
  for (int i = 0; i < dof_; ++i) {
    if (faults_active() && stalled(i + 1)) continue;
    out[size_t(k)] = w::encode_packed_position(id, int32_t(c[size_t(i)]));
    out[size_t(k)].id = w::reply_id(i + 1, w::kGroupPositionReply);
    ++k;
  }
  transmit(out.data(), k);
  answered_at_ = now;
  return true;
}

void ArmEmulator::on_message(const CanFrame& f, double now) {
  ++frames_rx_;
  if (w::id_from(f.id) != w::kNodeHost) return;  // other nodes' traffic is their replies
  const bool group = w::id_is_group(f.id);
  const int to = w::id_to(f.id);
  std::array<Puck*, kMaxDof + 1> targets{};
  int nt = 0;
  for (auto& p : pucks_) {
    if (p.wake_at >= 0) continue;  // silent while its firmware starts
    if (group ? in_group(p, to) : p.node == to) targets[size_t(nt++)] = &p;
  }
  if (faults_active() && nt) {
    int k = 0;
    for (int i = 0; i < nt; ++i) {
      if (stalled(targets[size_t(i)]->node)) ++fault_counts_.stalled;  // a hung puck hears nothing
      else targets[size_t(k++)] = targets[size_t(i)];
    }
    nt = k;
  }
  if (!nt) return;
  if (group && (to == w::kGroupTorqueLower || to == w::kGroupTorqueUpper) && f.len == 8) {
    int prop_id;
    int32_t slots[4];
    if (!w::decode_packed_torques(f, prop_id, slots)) {
      ++malformed_;
      return;
    }
    for (int i = 0; i < nt; ++i) {
      Puck& p = *targets[size_t(i)];
      if (p.safety || p.stat != w::kStatReady || table(p)[size_t(prop_id)] != iTORQ_) continue;
      const int pidx = prop(p, iPIDX_);
      if (pidx >= 1 && pidx <= 4) {
        torque_log_[torque_head_] = {rx_wire_, double(p.node), double(slots[pidx - 1])};
        if (++torque_head_ == torque_log_.size()) torque_head_ = 0, torque_full_ = true;
        p.torque_cmd = slots[pidx - 1];
        prop(p, iTORQ_) = p.torque_cmd;
      }
    }
    apply_torques();
    return;
  }
  if (f.len == 0) {
    ++malformed_;
    return;
  }
  const bool get = !(f.data[0] & 0x80);
  int prop_id = f.data[0] & 0x7F;
  int32_t value = 0;
  if (get ? f.len != 1 : !w::decode_property(f, prop_id, value)) {
    ++malformed_;
    return;
  }
  const bool batch = group && get;
  if (batch) {
    batching_ = true;  // the pucks' answers to one group request leave together
    outbox_.clear();
  }
  sample_taken_ = false;  // every puck answering this request reads the same instant
  for (int i = 0; i < nt; ++i) {
    Puck& p = *targets[size_t(i)];
    const int name = table(p)[size_t(prop_id)];
    if (name < 0) continue;  // this firmware has no such property: no answer
    if (get) on_get(p, prop_id, name, group && to == w::kGroupWam, now);
    else on_set(p, name, value, now);
  }
  sample_taken_ = false;
  if (batch) {
    batching_ = false;
    transmit(outbox_.data(), int(outbox_.size()));
  }
}

void ArmEmulator::on_get(Puck& p, int prop_id, int name, bool position_group, double now) {
  if (name == iP_ && !p.safety && p.stat == w::kStatReady) {
    if (position_group) {
      ++position_requests_;
      last_position_request_ = now;
      answered_at_ = now;
      bool all = true;
      for (int i = 0; i < dof_; ++i) all = all && pucks_[size_t(i)].stat == w::kStatReady;
      if (armed_auto_activate_ && all) {
        armed_auto_activate_ = false;
        pendant_activate();
      }
    }
    if (!sample_taken_) {
      counts(now, sample_);
      read_out(sample_);
      sample_taken_ = true;
    }
    CanFrame f = w::encode_packed_position(prop_id, int32_t(sample_[size_t(p.node - 1)]));
    f.id = w::reply_id(p.node, w::kGroupPositionReply);
    send(f);
    return;
  }
  const int32_t v = value(p, name, now);
  const bool wide = cfg_.wide[size_t(name)] || v < -(1 << 15) || v >= (1 << 15);
  send(w::encode_set(w::reply_id(p.node, w::kGroupPropertyReply), prop_id, v, wide ? 32 : 16));
}

int32_t ArmEmulator::value(Puck& p, int name, double now) {
  if (p.stat != w::kStatReady) {  // the monitor firmware
    if (name == iVERS_) return cfg_.monitor_vers;
    if (name == iSTAT_) return w::kStatReset;
    return prop(p, name);
  }
  if (name == iSTAT_) return p.stat;
  if (p.safety && name == iPEN_) return pen();
  if (!p.safety && name == iP_) {
    std::array<double, kMaxDof> c{};
    counts(now, c);
    read_out(c);
    return int32_t(c[size_t(p.node - 1)]);
  }
  return prop(p, name);
}

void ArmEmulator::reset_puck(Puck& p, const std::string& why) {
  // back in its monitor firmware: silent to position requests, unpowered (braking) until woken
  p.stat = w::kStatReset;
  p.torque_cmd = 0;
  p.wake_at = -1;
  event(why);
  apply_torques();
}

void ArmEmulator::on_set(Puck& p, int name, int32_t v, double now) {
  const std::string& nm = cfg_.names[size_t(name)];
  if (nm == "VERS" || nm == "ROLE" || nm == "SN" || nm == "PEN") return;  // read-only here
  if (name == iSTAT_) {
    if (v == w::kStatReady && p.stat == w::kStatReset && !p.safety) {
      p.wake_at = now + cfg_.wake_time_s;  // silent while its firmware starts
      event("puck " + std::to_string(p.node) + " waking");
    } else if (v == w::kStatReset && p.stat == w::kStatReady && !p.safety) {
      reset_puck(p, "puck " + std::to_string(p.node) + " reset");
    }
    return;
  }
  if (p.safety) {
    if (name == iMODE_) software_safety_mode(v);
    else prop(p, name) = v;
    return;
  }
  if (p.stat != w::kStatReady) {
    prop(p, name) = v;  // the monitor keeps LOCK/SAVE/LOAD etc.
    return;
  }
  const size_t n = size_t(dof_);
  if (name == iP_) {  // redefine the count here (LB definePosition)
    const size_t i = size_t(p.node - 1);
    double c = 0;
    for (size_t j = 0; j < n; ++j) c += j2pp_[i * n + j] * d_->qpos[qadr_[j]];
    offset_[i] = double(v) - c;
    return;
  }
  if (name == iTORQ_) p.torque_cmd = v;
  if (name == iMT_) v = std::clamp(v, 0, w::kMaxPuckTorque);
  prop(p, name) = v;
  if (name == iMODE_ || name == iMT_ || name == iTORQ_) apply_torques();
}

// ------------------------------------------------------------------ physics

bool ArmEmulator::advance(double now) {
  now = paced(now);
  const double dt = cfg_.timestep;
  const int64_t target = int64_t((now - t0_) / dt) - lag_steps_;
  int64_t n = target - steps_;
  const int64_t limit = std::max<int64_t>(1, int64_t(cfg_.max_catch_up_s / dt));
  if (n > limit) {  // we fell behind: slow down rather than jump
    lag_steps_ += n - limit;
    n = limit;
  }
  if (n <= 0 || !error_.empty()) {
    wake_pucks(now);  // a puck's firmware starts on the wall clock, stepped or not
    return false;
  }
  apply_torques();
  if (held_ && !cfg_.shared_scene) {
    d_->time += double(n) * dt;  // supported: the clock runs, the arm does not move
  } else if (held_) {
    // the arm resting on its stops while the hand and the objects move: one step at a time, the arm
    // put back after each, so it never drifts (as the lab's ScenePhysics holds it)
    std::array<double, kMaxDof> q{};
    for (int j = 0; j < dof_; ++j) q[size_t(j)] = d_->qpos[qadr_[size_t(j)]];
    for (int64_t k = 0; k < n; ++k) {
      mj_step(m_, d_);
      for (int j = 0; j < dof_; ++j) {
        d_->qpos[qadr_[size_t(j)]] = q[size_t(j)];
        d_->qvel[vadr_[size_t(j)]] = 0.0;
      }
    }
    mj_forward(m_, d_);
  } else {
    for (int64_t k = 0; k < n; ++k) mj_step(m_, d_);
  }
  // MuJoCo resets a diverged state to the model's reference (its auto-reset) and counts a warning:
  // the counts tell, as a NaN no longer would
  const int bad = d_->warning[mjWARN_BADQPOS].number + d_->warning[mjWARN_BADQVEL].number +
                  d_->warning[mjWARN_BADQACC].number;
  if (bad > bad_warnings_) error_ = fmt("the MuJoCo scene diverged (and was reset) at t = %.3f s", d_->time);
  bad_warnings_ = bad;
  if (!error_.empty()) event(error_ + ": the physics is stopped");
  steps_ += n;
  t_state_ = t0_ + double(steps_ + lag_steps_) * dt;
  wake_pucks(now);
  return true;
}

double ArmEmulator::paced(double now) {
  // a broken link is not a slow host: unplugged, or with a fault injected, the arm lives on the wall clock
  const double lead = cfg_.host_paced_s;
  if (lead <= 0 || answered_at_ < 0 || !bus_connected_ || faults_active() || prop(safety(), iMODE_) != w::kSafetyActive)
    return now;
  const double until = answered_at_ + lead;
  if (now <= until) {
    pausing_ = false;
    return now;
  }
  if (!pausing_) {
    pausing_ = true;
    ++host_pauses_;
  }
  return until;
}

bool ArmEmulator::powered(const Puck& p) const {
  return prop(safety(), iMODE_) == w::kSafetyActive && p.stat == w::kStatReady && prop(p, iMODE_) == w::kPuckModeTorque;
}

void ArmEmulator::apply_torques() {
  const size_t n = size_t(dof_);
  for (size_t i = 0; i < n; ++i) {
    const Puck& p = pucks_[i];
    applied_units_[i] = 0;
    if (powered(p)) {
      const int32_t mt = std::max(0, prop(p, iMT_));
      applied_units_[i] = double(std::clamp(p.torque_cmd, -mt, mt));  // the puck clamps its command to MT
    }
  }
  for (size_t j = 0; j < n; ++j) {  // tau = j2mp^T (units / IPNM)
    double t = 0;
    for (size_t i = 0; i < n; ++i) t += cfg_.j2mp[i * n + j] * applied_units_[i] / cfg_.ipnm[i];
    joint_torque_[j] = t;
  }
  update_brakes();
  if (!cfg_.shared_scene)
    for (int a = 0; a < m_->nu; ++a) d_->ctrl[a] = 0.0;  // a shared scene's other actuators are the hand's
  for (size_t j = 0; j < n; ++j) {
    double c = joint_torque_[j];
    if (brake_explicit_any_)
      for (size_t k = 0; k < n; ++k) c += brake_explicit_[j * n + k] * d_->qvel[vadr_[k]];
    d_->ctrl[j] = c;
  }
}

void ArmEmulator::update_brakes() {
  // idle braking (puck_emulator.py _update_brakes: D = j2mp^T diag(b) j2mp; its diagonal and the
  // row sums R of its off-diagonal O are MuJoCo joint damping, (R - O) qdot an explicit torque)
  const size_t n = size_t(dof_);
  std::array<double, kMaxDof> stuck;
  stuck.fill(1.0);
  for (const auto& f : faults_)
    if (f.kind == Fault::kStuckBrake) stuck[size_t(f.puck - 1)] = std::max(stuck[size_t(f.puck - 1)], f.factor);
  std::array<bool, kMaxDof> has_stuck{};
  for (const auto& f : faults_)
    if (f.kind == Fault::kStuckBrake) has_stuck[size_t(f.puck - 1)] = true;
  std::array<int8_t, kMaxDof> braked{};
  for (size_t i = 0; i < n; ++i) braked[i] = int8_t(!powered(pucks_[i]) || has_stuck[i]);
  if (braked_known_ && braked == braked_ && stuck == stuck_) return;
  stuck_ = stuck;
  std::array<double, kMaxDof> b{};
  for (size_t i = 0; i < n; ++i) b[i] = (braked[i] ? cfg_.idle_brake[i] : 0.0) * stuck[i];
  double dmax = 0;
  for (size_t j = 0; j < n; ++j)
    for (size_t k = 0; k < n; ++k) {
      double s = 0;
      for (size_t i = 0; i < n; ++i) s += cfg_.j2mp[i * n + j] * b[i] * cfg_.j2mp[i * n + k];
      brake_D_[j * n + k] = s;
      dmax = std::max(dmax, std::fabs(s));
    }
  brake_explicit_any_ = false;
  std::array<double, kMaxDof> R{};
  std::array<double, kMaxDof * kMaxDof> off{};
  for (size_t j = 0; j < n; ++j)
    for (size_t k = 0; k < n; ++k) {
      double o = j == k ? 0.0 : brake_D_[j * n + k];
      if (std::fabs(o) < 1e-12 * std::max(1.0, dmax)) o = 0.0;  // terms that cancel (a pair alike)
      off[j * n + k] = o;
      R[j] += std::fabs(o);
      brake_explicit_any_ = brake_explicit_any_ || o != 0.0;
    }
  for (size_t j = 0; j < n; ++j) {
    m_->dof_damping[vadr_[j]] = base_damping_[j] + brake_D_[j * n + j] + R[j];
    for (size_t k = 0; k < n; ++k)
      brake_explicit_[j * n + k] = brake_explicit_any_ ? (j == k ? R[j] : 0.0) - off[j * n + k] : 0.0;
  }
  if (braked_known_) {
    std::vector<int> on, freed;
    for (size_t i = 0; i < n; ++i) {
      if (braked[i] && !braked_[i]) on.push_back(int(i) + 1);
      if (!braked[i] && braked_[i]) freed.push_back(int(i) + 1);
    }
    if (!on.empty()) event("motor brakes on: pucks " + nodes_text(on));
    if (!freed.empty()) event("motor brakes off: pucks " + nodes_text(freed));
  }
  braked_ = braked;
  braked_known_ = true;
}

void ArmEmulator::wake_pucks(double now) {
  for (int i = 0; i < dof_; ++i) {
    Puck& p = pucks_[size_t(i)];
    if (p.wake_at >= 0 && now >= p.wake_at) {
      p.wake_at = -1;
      p.stat = w::kStatReady;
      prop(p, iMODE_) = w::kPuckModeIdle;
      event("puck " + std::to_string(p.node) + " awake (VERS " + std::to_string(prop(p, iVERS_)) + ")");
    }
  }
}

void ArmEmulator::counts(double now, std::array<double, kMaxDof>& out) const {
  // the physics state moved on by its velocity to `now` (less than a physics step, or a request's
  // wait in the socket): samples are taken when asked, not on the physics' step grid
  const size_t n = size_t(dof_);
  double ahead = 0;
  if (t_state_ >= 0 && !held_) ahead = std::clamp(now - t_state_, 0.0, cfg_.max_catch_up_s);
  std::array<double, kMaxDof> q{};
  for (size_t j = 0; j < n; ++j) q[j] = d_->qpos[qadr_[j]] + d_->qvel[vadr_[j]] * ahead;
  for (size_t i = 0; i < n; ++i) {
    double c = offset_[i];
    for (size_t j = 0; j < n; ++j) c += j2pp_[i * n + j] * q[j];
    out[i] = std::floor(c);
  }
}

void ArmEmulator::read_out(std::array<double, kMaxDof>& c) {
  for (auto& f : faults_)
    if (f.kind == Fault::kGlitch && f.glitch_left > 0 && f.puck <= dof_) {
      c[size_t(f.puck - 1)] += f.counts;
      --f.glitch_left;
      ++fault_counts_.glitched;
    }
}

// ------------------------------------------------------------------ the wire

void ArmEmulator::send(const CanFrame& f) {
  if (!bus_connected_) return;
  if (batching_) outbox_.push_back(f);
  else {
    CanFrame c = f;
    transmit(&c, 1);
  }
}

void ArmEmulator::transmit(CanFrame* frames, int count) {
  // through the injected faults, then one datagram where the bus batches
  if (faults_active()) {
    int k = 0;
    for (int i = 0; i < count; ++i)
      if (!drops(0)) frames[k++] = frames[i];
    count = k;
    for (int i = 0; i < count; ++i)
      if (corrupts() && frames[i].len > 0) --frames[i].len;  // cut one byte short
    const double d = count > 0 ? delay() : 0.0;
    if (d > 0) {
      Delayed x{clock() + d, {}, std::min(count, 16)};
      std::copy(frames, frames + x.count, x.frames.begin());
      delayed_.push_back(x);
      return;
    }
  }
  put(frames, count);
}

void ArmEmulator::put(const CanFrame* frames, int count) {
  if (count <= 0) return;
  transmit_(frames, count);
  frames_tx_ += uint64_t(count);
}

void ArmEmulator::flush_delayed(double now) {
  size_t k = 0;
  while (k < delayed_.size() && delayed_[k].due <= now) {
    if (bus_connected_) put(delayed_[k].frames.data(), delayed_[k].count);
    ++k;
  }
  if (k) delayed_.erase(delayed_.begin(), delayed_.begin() + long(k));
}

bool ArmEmulator::drops(int direction) {
  bool lost = false;
  for (auto& f : faults_) {
    if (f.kind != Fault::kDrop || (f.direction != direction && f.direction != 2)) continue;
    if (f.burst_left == 0 && std::uniform_real_distribution<double>(0, 1)(f.rng) < f.rate) f.burst_left = f.burst;
    if (f.burst_left > 0) {
      --f.burst_left;
      lost = true;
    }
  }
  fault_counts_.dropped += lost;
  return lost;
}

double ArmEmulator::delay() {
  double d = 0;
  for (auto& f : faults_)
    if (f.kind == Fault::kDelay && std::uniform_real_distribution<double>(0, 1)(f.rng) < f.rate)
      d = std::max(d, f.delay_s);
  fault_counts_.delayed += d > 0;
  return d;
}

bool ArmEmulator::corrupts() {
  for (auto& f : faults_)
    if (f.kind == Fault::kCorrupt && std::uniform_real_distribution<double>(0, 1)(f.rng) < f.rate) {
      ++fault_counts_.corrupted;
      return true;
    }
  return false;
}

bool ArmEmulator::stalled(int node) const {
  for (const auto& f : faults_)
    if (f.kind == Fault::kStall && f.puck == node) return true;
  return false;
}

bool ArmEmulator::heartbeat_lost() const {
  for (const auto& f : faults_)
    if (f.kind == Fault::kHeartbeat) return true;
  return false;
}

int ArmEmulator::inject(Fault f) {
  // as faults.py's checks: the line on stdin may come from anyone
  const bool on_puck = f.kind == Fault::kStall || f.kind == Fault::kReset || f.kind == Fault::kGlitch ||
                       f.kind == Fault::kStuckBrake;
  if (on_puck && (f.puck < 1 || f.puck > dof_))
    throw std::invalid_argument("puck " + std::to_string(f.puck) + ": this arm has motor pucks 1.." +
                                std::to_string(dof_));
  if (!(f.rate >= 0.0 && f.rate <= 1.0)) throw std::invalid_argument("rate must be in [0, 1]");
  if (f.kind == Fault::kDrop && (f.burst < 1 || f.direction < 0 || f.direction > 2))
    throw std::invalid_argument("burst must be >= 1 and direction 0 (replies), 1 (commands) or 2 (both)");
  if (f.kind == Fault::kDelay && !(f.delay_s > 0.0 && f.delay_s <= 1.0))
    throw std::invalid_argument("delay_s must be in (0, 1] s");
  if (f.kind == Fault::kGlitch && f.replies < 1) throw std::invalid_argument("replies must be >= 1");
  if (f.kind == Fault::kStuckBrake && !(f.factor >= 1.0))
    throw std::invalid_argument("factor must be >= 1 (times the idle braking)");
  if (f.kind == Fault::kReset) {
    reset_puck(pucks_[size_t(f.puck - 1)], "fault: puck " + std::to_string(f.puck) + " reset (brown-out)");
    return 0;
  }
  f.id = next_fault_id_++;
  f.rng.seed(f.seed);
  f.burst_left = 0;
  f.glitch_left = f.replies;
  const bool first_heartbeat = f.kind == Fault::kHeartbeat && !heartbeat_lost();
  faults_.push_back(f);
  if (f.kind == Fault::kStuckBrake) update_brakes();
  // the safety module heard its last request now: its timeout runs from there
  if (first_heartbeat) heartbeat_heard_ = last_position_request_ >= 0 ? last_position_request_ : clock();
  event("fault " + std::to_string(f.id) + " injected: " + f.text);
  return f.id;
}

void ArmEmulator::clear_fault(int id) {
  for (size_t i = 0; i < faults_.size(); ++i)
    if (faults_[i].id == id) {
      const Fault f = faults_[i];
      faults_.erase(faults_.begin() + long(i));
      if (f.kind == Fault::kStuckBrake) update_brakes();
      event("fault " + std::to_string(id) + " cleared: " + f.text);
      return;
    }
  std::string in_force = "[";
  for (size_t i = 0; i < faults_.size(); ++i) in_force += (i ? ", " : "") + std::to_string(faults_[i].id);
  throw std::out_of_range("no fault " + std::to_string(id) + " in force (in force: " + in_force + "])");
}

void ArmEmulator::clear_faults() {
  while (!faults_.empty()) clear_fault(faults_.front().id);
}

// ------------------------------------------------------------------ the pendant, the cable

void ArmEmulator::pendant_idle() {
  if (prop(safety(), iMODE_) == w::kSafetyEstop) {  // Shift+Idle clears latched faults
    latched_.fill(false);
    pen_state_.fill(kSafe);
  }
  set_safety_mode(w::kSafetyIdle, "pendant Shift+Idle");
}

void ArmEmulator::pendant_activate() {
  if (prop(safety(), iMODE_) != w::kSafetyIdle) {
    event("pendant Shift+Activate ignored: safety module not IDLE");
    return;
  }
  set_safety_mode(w::kSafetyActive, "pendant Shift+Activate");
  held_ = false;
  for (int i = 0; i < dof_; ++i)  // LB: after Shift-activate they are in MODE=2
    if (pucks_[size_t(i)].stat == w::kStatReady) prop(pucks_[size_t(i)], iMODE_) = w::kPuckModeTorque;
  apply_torques();  // powered: the brakes come off
  last_position_request_ = clock();  // the heartbeat watch starts now
}

void ArmEmulator::pendant_estop() { fault(kOther, "pendant E-stop"); }

void ArmEmulator::unplug_bus() {
  if (bus_connected_) {
    bus_connected_ = false;
    event("CAN bus unplugged");
  }
}

void ArmEmulator::plug_bus() {
  if (!bus_connected_) {
    bus_connected_ = true;
    event("CAN bus plugged in");
  }
}

// ------------------------------------------------------------------ the safety module

void ArmEmulator::software_safety_mode(int32_t v) {
  const int cur = prop(safety(), iMODE_);
  if (v < w::kSafetyEstop || v > w::kSafetyActive) return;
  if (v >= cur) {  // software may lower the mode, never raise it (LB)
    event(std::string("software request safety MODE ") + kModeNames[v] + " ignored (pendant only)");
    return;
  }
  if (v == w::kSafetyEstop) fault(kOther, "software E-stop");
  else set_safety_mode(v, "software request");
}

void ArmEmulator::set_safety_mode(int mode, const std::string& why) {
  const int cur = prop(safety(), iMODE_);
  if (cur != mode) event(std::string("safety MODE ") + kModeNames[cur] + " -> " + kModeNames[mode] + " (" + why + ")");
  prop(safety(), iMODE_) = mode;
  if (mode != w::kSafetyActive)
    for (int i = 0; i < dof_; ++i) {
      prop(pucks_[size_t(i)], iMODE_) = w::kPuckModeIdle;
      pucks_[size_t(i)].torque_cmd = 0;
    }
  apply_torques();
}

void ArmEmulator::fault(int field, const std::string& why) {
  latched_[size_t(field)] = true;
  pen_state_[size_t(field)] = kFaultBits;
  set_safety_mode(w::kSafetyEstop, std::string(kFieldNames[field]) + " fault: " + why);
}

int32_t ArmEmulator::pen() const {
  int32_t pen = 0;
  for (int k = 0; k < kFields; ++k) pen |= pen_state_[size_t(k)] << (3 * k);
  const int mode = prop(safety(), iMODE_);
  if (mode == w::kSafetyIdle) pen |= kPenIdleLight;
  if (mode == w::kSafetyActive) pen |= kPenActiveLight;
  return pen | kPenNoButton;
}

double ArmEmulator::point_speed(int body, const mjtNum* point) {
  mj_jac(m_, d_, jacp_.data(), nullptr, point, body);
  double s2 = 0;
  for (int r = 0; r < 3; ++r) {
    double v = 0;
    for (int c = 0; c < m_->nv; ++c) v += jacp_[size_t(r * m_->nv + c)] * d_->qvel[c];
    s2 += v * v;
  }
  return std::sqrt(s2);
}

void ArmEmulator::supervise(double now, bool moved, double bus_now) {
  if (moved || !speeds_known_) {  // kinematics are current after mj_step's forward pass
    mjtNum elbow[3], end[3];
    const mjtNum* xm = d_->site_xmat + 9 * frame4_;
    for (int k = 0; k < 3; ++k) {
      elbow[k] = d_->xpos[3 * elbow_point_body_ + k];
      end[k] = d_->site_xpos[3 * frame4_ + k] + xm[3 * k + 2] * cfg_.end_offset;
    }
    elbow_speed_ = point_speed(elbow_body_, elbow);
    end_speed_ = point_speed(end_body_, end);
    speeds_known_ = true;
  }
  Puck& s = safety();
  if (prop(s, iMODE_) != w::kSafetyActive) return;
  const double speed = std::max(elbow_speed_, end_speed_);
  const double vl1 = prop(s, iVL1_) / 4096.0, vl2 = prop(s, iVL2_) / 4096.0;
  if (vl2 > 0 && speed > vl2) {
    if (prop(s, iIFAULT_) > 0) --prop(s, iIFAULT_);
    else {
      char b[96];
      std::snprintf(b, sizeof b, "%.3f m/s above VL2 %.3f m/s", speed, vl2);
      fault(kVelocity, b);
      return;
    }
  }
  if (!latched_[kVelocity]) pen_state_[kVelocity] = vl1 > 0 && speed > vl1 ? kWarn : kSafe;
  const int tl1 = prop(s, iTL1_), tl2 = prop(s, iTL2_);
  double peak = 0;
  for (int i = 0; i < dof_; ++i) peak = std::max(peak, std::fabs(applied_units_[size_t(i)]));
  if (tl2 > 0 && peak > tl2) {
    fault(kTorque, fmt("puck torque %.0f", peak) + " above TL2 " + std::to_string(tl2));
    return;
  }
  if (!latched_[kTorque]) pen_state_[kTorque] = tl1 > 0 && peak > tl1 ? kWarn : kSafe;
  const double last = heartbeat_lost() ? heartbeat_heard_ : last_position_request_;
  (void)now;
  if (last >= 0 && bus_now - last > cfg_.heartbeat_timeout_s) {
    char b[128];
    std::snprintf(b, sizeof b, "no position request for %.0f ms (timeout %.0f ms)", 1e3 * (bus_now - last),
                  1e3 * cfg_.heartbeat_timeout_s);
    fault(kHeartbeatField, b);
  }
}

void ArmEmulator::event(const std::string& text) {
  char b[32];
  std::snprintf(b, sizeof b, "%9.4f ", d_->time);
  if (events_.size() >= 2000) events_.erase(events_.begin(), events_.begin() + 1000);  // the latest 1000-2000
  events_.push_back(b + text);
  std::fprintf(stderr, "wamemu: %s\n", text.c_str());
}

// ------------------------------------------------------------------ state

namespace {
void json_array(std::string& s, const double* v, int n) {
  s += '[';
  char b[32];
  for (int i = 0; i < n; ++i) {
    if (std::isfinite(v[i])) std::snprintf(b, sizeof b, "%s%.17g", i ? "," : "", v[i]);
    else std::snprintf(b, sizeof b, "%snull", i ? "," : "");  // JSON has no NaN
    s += b;
  }
  s += ']';
}
void json_string(std::string& s, const std::string& t) {
  s += '"';
  for (char c : t) {
    if (c == '"' || c == '\\') s += '\\';
    if (c == '\n') {
      s += "\\n";
      continue;
    }
    s += c;
  }
  s += '"';
}
}  // namespace

std::string ArmEmulator::snapshot_json() const {
  const size_t n = size_t(dof_);
  std::string s = "{";
  char b[160];
  std::array<double, kMaxDof> q{}, qd{}, cmd{}, brake{};
  for (size_t j = 0; j < n; ++j) {
    q[j] = d_->qpos[qadr_[j]];
    qd[j] = d_->qvel[vadr_[j]];
    cmd[j] = pucks_[j].torque_cmd;
  }
  for (size_t j = 0; j < n; ++j)
    for (size_t k = 0; k < n; ++k) brake[j] -= brake_D_[j * n + k] * qd[k];
  std::snprintf(b, sizeof b, "\"sim_time\":%.17g,\"q\":", d_->time);
  s += b;
  json_array(s, q.data(), dof_);
  s += ",\"qd\":";
  json_array(s, qd.data(), dof_);
  s += ",\"joint_torque\":";
  json_array(s, joint_torque_.data(), dof_);
  s += ",\"puck_torque\":";
  json_array(s, applied_units_.data(), dof_);
  s += ",\"commanded_puck_torque\":";
  json_array(s, cmd.data(), dof_);
  s += ",\"brake_torque\":";
  json_array(s, brake.data(), dof_);
  std::snprintf(b, sizeof b, ",\"safety_mode\":%d,\"pen\":%d,\"puck_stat\":{", prop(safety(), iMODE_), pen());
  s += b;
  for (size_t i = 0; i <= n; ++i) {
    std::snprintf(b, sizeof b, "%s\"%d\":%d", i ? "," : "", pucks_[i].node, pucks_[i].stat);
    s += b;
  }
  s += "},\"puck_mode\":{";
  for (size_t i = 0; i <= n; ++i) {
    std::snprintf(b, sizeof b, "%s\"%d\":%d", i ? "," : "", pucks_[i].node, prop(pucks_[i], iMODE_));
    s += b;
  }
  s += "},\"braked\":[";
  for (size_t i = 0; i < n; ++i) s += std::string(i ? "," : "") + (braked_[i] ? "true" : "false");
  const double lag = double(lag_steps_) * cfg_.timestep;
  std::snprintf(b, sizeof b,
                "],\"elbow_speed\":%.17g,\"endpoint_speed\":%.17g,\"position_requests\":%llu,\"late_requests\":%llu,",
                elbow_speed_, end_speed_, (unsigned long long)position_requests_, (unsigned long long)late_requests_);
  s += b;
  std::snprintf(b, sizeof b, "\"frames_rx\":%llu,\"frames_tx\":%llu,\"malformed\":%llu,\"lag_s\":%.17g,",
                (unsigned long long)frames_rx_, (unsigned long long)frames_tx_, (unsigned long long)malformed_, lag);
  s += b;
  std::snprintf(b, sizeof b, "\"bus_connected\":%s,\"frames_dropped_unplugged\":%llu,\"host_pauses\":%llu,",
                bus_connected_ ? "true" : "false", (unsigned long long)frames_dropped_unplugged_,
                (unsigned long long)host_pauses_);
  s += b;
  std::snprintf(b, sizeof b,
                "\"fault_counts\":{\"dropped\":%llu,\"delayed\":%llu,\"corrupted\":%llu,\"stalled\":%llu,"
                "\"glitched\":%llu},\"fault_ids\":[",
                (unsigned long long)fault_counts_.dropped, (unsigned long long)fault_counts_.delayed,
                (unsigned long long)fault_counts_.corrupted, (unsigned long long)fault_counts_.stalled,
                (unsigned long long)fault_counts_.glitched);
  s += b;
  for (size_t i = 0; i < faults_.size(); ++i) s += (i ? "," : "") + std::to_string(faults_[i].id);
  s += "],\"error\":";
  json_string(s, error_);
  s += ",\"events\":[";
  for (size_t i = 0; i < events_.size(); ++i) {
    if (i) s += ',';
    json_string(s, events_[i]);
  }
  s += "]}";
  return s;
}

}  // namespace wamemu
