// wamctl-selftest: proves the control tick does not allocate.
//
// Replaces the global operator new with a counting one, builds the model
// from a URDF file, and runs every control law and trajectory mode for a
// number of ticks, counting heap allocations made inside `tick()` only.
// Prints one line per case and exits non-zero if any tick allocated.
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <new>
#include <sstream>

#include "read_file.hpp"
#include "wamctl/controller.hpp"

static std::atomic<long> g_allocs{0};
static std::atomic<bool> g_counting{false};

void* operator new(std::size_t n) {
  if (g_counting.load(std::memory_order_relaxed)) g_allocs.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) { return operator new(n); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

using namespace wamctl;

static long count_ticks(Controller& c, const VecN& q0, int ticks) {
  VecN q = q0;
  g_allocs = 0;
  g_counting = true;
  for (int k = 0; k < ticks; ++k) {
    const VecN& tau = c.tick(q);
    q += 1e-6 * tau;  // a crude plant so the state changes
  }
  g_counting = false;
  return g_allocs.load();
}

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: wamctl-selftest ROBOT.urdf [ticks]\n");
    return 2;
  }
  const int ticks = argc > 2 ? std::atoi(argv[2]) : 2000;
  const ArmModel model = ArmModel::from_urdf_xml(tools::read_file_or_exit(argv[1]));
  const int n = model.dof;
  VecN q0 = VecN::Zero(n);
  q0[1] = 0.3;
  if (n > 3) q0[3] = 1.5;
  long total = 0;
  int failures = 0;
  for (int law = 0; law < 3; ++law) {
    for (int est = 0; est < 4; ++est) {
      ControllerConfig cfg;
      cfg.law = static_cast<ControlLaw>(law);
      cfg.estimator.kind = static_cast<EstimatorKind>(est);
      cfg.kp = VecN::Constant(n, 500);
      cfg.kd = VecN::Constant(n, 5);
      cfg.ki = VecN::Constant(n, 100);
      cfg.friction_comp = true;
      cfg.coriolis_comp = true;
      cfg.fc = VecN::Constant(n, 0.5);
      cfg.fv = VecN::Constant(n, 0.5);
      cfg.table_guard = false;
      for (int mode = 0; mode < 7; ++mode) {
        Controller c(model, cfg);
        c.tick(q0);
        Status s;
        VecN target = q0;
        target[0] += 0.3;
        const VecN v = VecN::Constant(n, 1.0), a = VecN::Constant(n, 1.0);
        const char* name = "hold";
        if (mode == 1) { s = c.move_joints(&target, 1, v, a, true); name = "joint"; }
        if (mode == 2) {
          s = c.move_cartesian(Vec3(0.3, 0, 0.5), Vec3(0, 1.0, 0), 0, 0.1, 0.2, 0.2, 0.4);
          name = "cartesian";
        }
        if (mode == 3) {
          s = c.move_impedance(Vec3(0.3, 0.1, 0.6), Vec3(0, 1.0, 0), 0.1, 0.2, 0.2, 0.4);
          name = "impedance";
        }
        if (mode == 4) {
          s = c.set_joint_impedance(target, VecN::Constant(n, 300), VecN::Constant(n, 5));
          name = "joint-imp";
        }
        if (mode == 5) { s = c.set_torque(VecN::Constant(n, 0.5)); name = "torque"; }
        if (mode == 6) { s = c.gravity_mode(); name = "gravity"; }
        const long allocs = count_ticks(c, q0, ticks);
        total += allocs;
        if (allocs) ++failures;
        std::printf("law=%d estimator=%d mode=%-9s ticks=%d allocations=%ld%s\n", law, est, name, ticks, allocs,
                    s.ok ? "" : " (command refused)");
      }
    }
  }
  // A streamed reference (UDP mode 2 every tick) and run-time gains: the
  // command calls themselves must not allocate either (wamd makes them
  // inside its loop).
  {
    ControllerConfig cfg;
    cfg.kp = VecN::Constant(n, 500);
    cfg.kd = VecN::Constant(n, 5);
    cfg.ki = VecN::Constant(n, 100);
    cfg.table_guard = true;
    cfg.table_z = -5.0;
    Controller c(model, cfg);
    c.tick(q0);
    VecN q = q0, q_ref = q0;
    const VecN K = VecN::Constant(n, 300), D = VecN::Constant(n, 5), kp = VecN::Constant(n, 400),
               ki = VecN::Constant(n, 50), kd = VecN::Constant(n, 4);
    int refused = 0;
    g_allocs = 0;
    g_counting = true;
    for (int k = 0; k < ticks; ++k) {
      q_ref[0] = q0[0] + 0.2 * std::sin(0.002 * k);
      if (!c.set_joint_impedance(q_ref, K, D).ok) ++refused;
      if (k % 100 == 0 && !c.set_gains(kp, ki, kd).ok) ++refused;
      const VecN& tau = c.tick(q);
      q += 1e-6 * tau;
    }
    g_counting = false;
    const long allocs = g_allocs.load();
    total += allocs;
    if (allocs || refused) ++failures;
    std::printf("streamed joint impedance + set_gains ticks=%d allocations=%ld refused=%d\n", ticks, allocs, refused);
  }
  std::printf("total allocations in ticks: %ld\n", total);
  return failures ? 1 : 0;
}
