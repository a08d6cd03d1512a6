// Object avoidance (thesis §4.1 "Object Avoidance"): distances between the
// arm's link envelopes and declared obstacles.
//
// The arm and hand are capsules fixed to the links of the arm model (a
// segment swept by a sphere, from the description's collision geometry); an
// obstacle is an oriented box in the base frame; the table is the half-space
// below the table plane. Distances are signed, in metres: negative is
// penetration. Every function here is free of allocation.
#pragma once

#include <string>
#include <vector>

#include "wamctl/model.hpp"

namespace wamctl {

// A capsule fixed to one URDF link: the segment a–b (m, in the link's frame)
// swept by a sphere of `radius` (m).
struct LinkCapsule {
  std::string link;  // URDF link name ("link3", "tool", ...)
  Vec3 a = Vec3::Zero(), b = Vec3::Zero();
  double radius = 0;
  bool hand = false;  // part of the hand: it may reach an obstacle that is a grasp target
};

// An oriented box in the base frame.
struct Obstacle {
  std::string name;
  Vec3 center = Vec3::Zero();         // m
  Mat3 rotation = Mat3::Identity();   // the box's axes in the base frame (columns)
  Vec3 half = Vec3::Zero();           // m, half extents (> 0)
  bool grasp_target = false;          // the object to grasp: the hand may reach it, the arm may not
};

// Signed distance (m) from a point, given in the box's frame, to a box of
// half extents `half` centred at the origin.
double box_signed_distance(const Vec3& p, const Vec3& half);

// Signed distance (m) between the capsule (a, b, radius; base frame) and an
// oriented box. The point-to-box distance is convex along the segment, so a
// golden-section search finds its minimum (to 1e-7 of the segment's length).
double capsule_box_distance(const Vec3& a, const Vec3& b, double radius, const Obstacle& box);

// The capsules placed at a configuration: the end points in the base frame.
struct PlacedCapsules {
  std::vector<pinocchio::FrameIndex> frames;  // one per capsule, resolved once
  std::vector<Vec3> a, b;                     // base frame, m (sized once)
};

// Resolve each capsule's link to a frame of the model. Throws
// std::invalid_argument naming an unknown link or a bad radius.
PlacedCapsules resolve_capsules(const ArmModel& m, const std::vector<LinkCapsule>& capsules);

// Forward kinematics at q, then every capsule's end points in the base frame.
void place_capsules(const ArmModel& m, ArmData& d, const std::vector<LinkCapsule>& capsules, const VecN& q,
                    PlacedCapsules& out);

// Distances of every (capsule, obstacle) pair, obstacle index n = the table
// (when `table` is set): out[c * (obstacles.size() + 1) + o], +inf for a
// pair that does not count (the hand and a grasp target). `out` holds
// capsules.size() * (obstacles.size() + 1) entries.
void pair_distances(const std::vector<LinkCapsule>& capsules, const PlacedCapsules& placed,
                    const std::vector<Obstacle>& obstacles, bool table, double table_z, double* out);

}  // namespace wamctl
