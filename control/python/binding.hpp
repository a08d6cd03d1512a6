// What both binding modules share (_wamctl, the controller core; _wamctl_sim,
// the MuJoCo plant): the array types and the copies between numpy and the
// core's fixed-capacity vectors.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <stdexcept>
#include <string>
#include <vector>

#include "wamctl/types.hpp"

namespace wamctl::binding {

namespace nb = nanobind;

using Arr1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Arr2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Out = nb::ndarray<nb::numpy, double>;
using ArrB = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using ArrA = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;  // any shape, checked by size

inline VecN to_vec(const Arr1& a, const char* name, int n = -1) {
  if (a.shape(0) > kMaxDof) throw std::invalid_argument(std::string(name) + ": more than 7 entries");
  if (n >= 0 && static_cast<int>(a.shape(0)) != n)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(n) + " entries, got " +
                                std::to_string(a.shape(0)));
  VecN v(a.shape(0));
  for (size_t i = 0; i < a.shape(0); ++i) v[i] = a(i);
  return v;
}

// The first n columns of each row of `a` (callers check its width).
inline std::vector<VecN> to_rows(const Arr2& a, int n) {
  std::vector<VecN> rows;
  rows.reserve(a.shape(0));
  for (size_t k = 0; k < a.shape(0); ++k) {
    VecN r(n);
    for (int j = 0; j < n; ++j) r[j] = a(k, j);
    rows.push_back(r);
  }
  return rows;
}

inline Vec3 to_vec3(const Arr1& a, const char* name) {
  if (a.shape(0) != 3) throw std::invalid_argument(std::string(name) + ": expected 3 entries");
  return Vec3(a(0), a(1), a(2));
}

// A fresh numpy array owning a copy (returned as an object so that property
// getters do not try to tie its lifetime to the C++ owner).
template <class M>
nb::object to_numpy(const M& m) {
  const size_t r = m.rows(), c = m.cols();
  auto* buf = new double[r * c];
  for (size_t i = 0; i < r; ++i)
    for (size_t j = 0; j < c; ++j) buf[i * c + j] = m(i, j);
  nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  if (c == 1) return nb::cast(Out(buf, {r}, owner), nb::rv_policy::move);
  return nb::cast(Out(buf, {r, c}, owner), nb::rv_policy::move);
}

template <class T>
nb::ndarray<nb::numpy, T> owned(std::vector<size_t> shape) {
  size_t size = 1;
  for (size_t s : shape) size *= s;
  auto* buf = new T[size ? size : 1];
  nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return nb::ndarray<nb::numpy, T>(buf, shape.size(), shape.data(), owner);
}

}  // namespace wamctl::binding
