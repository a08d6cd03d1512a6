// wamctl-bench: nanoseconds per control tick for every control law and
// trajectory mode, on the arm of a URDF file. Prints one JSON object.
//
// The plant is the controller's own model integrated by semi-implicit Euler
// (forward dynamics is not timed), so the timing is the controller alone.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "read_file.hpp"
#include "wamctl/controller.hpp"

using namespace wamctl;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: wamctl-bench ROBOT.urdf [ticks]\n");
    return 2;
  }
  const int ticks = argc > 2 ? std::atoi(argv[2]) : 20000;
  const ArmModel model = ArmModel::from_urdf_xml(tools::read_file_or_exit(argv[1]));
  const int n = model.dof;
  VecN q0 = VecN::Zero(n);
  q0[1] = -0.9;
  if (n > 3) q0[3] = 2.2;
  const char* laws[] = {"pid_torque", "computed_torque", "impedance"};
  const char* modes[] = {"hold", "joint", "cartesian", "impedance"};
  std::printf("{");
  bool first = true;
  for (int law = 0; law < 3; ++law) {
    for (int mode = 0; mode < 4; ++mode) {
      if ((law == 2) != (mode == 3)) continue;  // impedance law <-> impedance mode
      ControllerConfig cfg;
      cfg.law = static_cast<ControlLaw>(law);
      cfg.kp = VecN::Constant(n, 500);
      cfg.kd = VecN::Constant(n, 5);
      cfg.ki = VecN::Constant(n, 100);
      cfg.inertia_ff = true;
      cfg.friction_comp = true;
      cfg.fc = VecN::Constant(n, 0.5);
      cfg.fv = VecN::Constant(n, 0.5);
      Controller c(model, cfg);
      c.tick(q0);
      VecN target = q0;
      target[0] += 0.5;
      Status s;
      // a long move so that every timed tick is inside the trajectory
      if (mode == 1) s = c.move_joints(&target, 1, VecN::Constant(n, 0.01), VecN::Constant(n, 0.1), true);
      VecN qs = q0;
      if (mode == 2 || mode == 3) {
        Vec3 p;
        Mat3 R;
        ArmData d(model);
        tool_kinematics(model, d, q0, p, R, false);
        Eigen::AngleAxisd aa(R);
        const Vec3 w = aa.axis() * aa.angle();
        if (mode == 2) s = c.move_cartesian(p + Vec3(0.2, 0, 0), w, n < 6 ? 0 : -1, 0.005, 0.05, 0.05, 0.05);
        else s = c.move_impedance(p + Vec3(0.2, 0, 0), w, 0.005, 0.05, 0.05, 0.05);
      }
      if (!s.ok) {
        std::fprintf(stderr, "%s/%s refused: %s\n", laws[law], modes[mode], s.message);
        return 1;
      }
      // the measured position follows the reference (a perfect plant), so
      // the controller sees a moving arm, as on the robot
      // the minimum over batches: the machine is shared, and interference
      // only ever adds time
      double ns = 1e300;
      const int batch = 500;
      for (int b = 0; b < ticks / batch; ++b) {
        const auto t0 = std::chrono::steady_clock::now();
        for (int k = 0; k < batch; ++k) {
          c.tick(qs);
          qs = c.output().q_des;
        }
        const auto t1 = std::chrono::steady_clock::now();
        ns = std::min(ns, std::chrono::duration<double, std::nano>(t1 - t0).count() / batch);
      }
      std::printf("%s\"%s/%s\": %.1f", first ? "" : ", ", laws[law], modes[mode], ns);
      first = false;
      if (c.faults()) std::fprintf(stderr, "warning: %s/%s faulted (0x%x)\n", laws[law], modes[mode], c.faults());
    }
  }
  std::printf("}\n");
  return 0;
}
