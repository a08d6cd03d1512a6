// Fixed-capacity Eigen types for the controller core.
//
// Every vector and matrix has a compile-time maximum of kMaxDof joints, so
// Eigen stores it inline: resizing within the bound and all arithmetic in a
// control tick never touch the heap.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace wamctl {

inline constexpr int kMaxDof = 7;

using VecN = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxDof, 1>;
using MatN = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxDof, kMaxDof>;
using Mat6N = Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, kMaxDof>;
using MatN6 = Eigen::Matrix<double, Eigen::Dynamic, 6, 0, kMaxDof, 6>;
using Vec3 = Eigen::Vector3d;
using Vec4 = Eigen::Vector4d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat3 = Eigen::Matrix3d;
using Quat = Eigen::Quaterniond;

}  // namespace wamctl
