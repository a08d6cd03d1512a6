#include "wamctl/clearance.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>


namespace wamctl {

double box_signed_distance(const Vec3& p, const Vec3& half) {
  const Vec3 q = p.cwiseAbs() - half;
  const double outside = q.cwiseMax(0.0).norm();
  const double inside = std::min(q.maxCoeff(), 0.0);
  return outside + inside;
}

double capsule_box_distance(const Vec3& a, const Vec3& b, double radius, const Obstacle& box) {
  // in the box's frame
  const Vec3 pa = box.rotation.transpose() * (a - box.center);
  const Vec3 pb = box.rotation.transpose() * (b - box.center);
  auto f = [&](double t) { return box_signed_distance(pa + t * (pb - pa), box.half); };
  constexpr double g = 0.6180339887498949;  // 1/φ
  double lo = 0, hi = 1;
  double x1 = hi - g * (hi - lo), x2 = lo + g * (hi - lo);
  double f1 = f(x1), f2 = f(x2);
  for (int i = 0; i < 34; ++i) {  // 0.618^34 ≈ 8e-8
    if (f1 < f2) {
      hi = x2; x2 = x1; f2 = f1;
      x1 = hi - g * (hi - lo); f1 = f(x1);
    } else {
      lo = x1; x1 = x2; f1 = f2;
      x2 = lo + g * (hi - lo); f2 = f(x2);
    }
  }
  const double best = std::min({f1, f2, f(0.0), f(1.0)});
  return best - radius;
}

PlacedCapsules resolve_capsules(const ArmModel& m, const std::vector<LinkCapsule>& capsules) {
  PlacedCapsules out;
  for (const auto& c : capsules) {
    pinocchio::FrameIndex frame = 0;
    if (!find_frame(m, c.link, frame))
      throw std::invalid_argument("controller config: capsule on unknown link '" + c.link + "'");
    if (!(c.radius >= 0) || !std::isfinite(c.radius) || !c.a.allFinite() || !c.b.allFinite())
      throw std::invalid_argument("controller config: capsule on '" + c.link + "' has a bad radius or end point");
    out.frames.push_back(frame);
  }
  out.a.resize(capsules.size());
  out.b.resize(capsules.size());
  return out;
}

void place_capsules(const ArmModel& m, ArmData& d, const std::vector<LinkCapsule>& capsules, const VecN& q,
                    PlacedCapsules& out) {
  forward_kinematics(m, d, q);
  Mat3 R;
  Vec3 p;
  for (size_t i = 0; i < capsules.size(); ++i) {
    frame_pose(m, d, out.frames[i], R, p);
    out.a[i] = R * capsules[i].a + p;
    out.b[i] = R * capsules[i].b + p;
  }
}

void pair_distances(const std::vector<LinkCapsule>& capsules, const PlacedCapsules& placed,
                    const std::vector<Obstacle>& obstacles, bool table, double table_z, double* out) {
  const size_t stride = obstacles.size() + 1;
  constexpr double inf = std::numeric_limits<double>::infinity();
  for (size_t c = 0; c < capsules.size(); ++c) {
    const Vec3& a = placed.a[c];
    const Vec3& b = placed.b[c];
    const double r = capsules[c].radius;
    for (size_t o = 0; o < obstacles.size(); ++o)
      out[c * stride + o] = capsules[c].hand && obstacles[o].grasp_target ? inf
                                                                          : capsule_box_distance(a, b, r, obstacles[o]);
    out[c * stride + obstacles.size()] = table ? std::min(a.z(), b.z()) - r - table_z : inf;
  }
}

}  // namespace wamctl
