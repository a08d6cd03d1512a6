// Joint velocity estimation from encoder positions (thesis §2.1.4).
//
//   kBackwardEuler   eq. 2.18: (q[k] - q[k-1]) / Δt, lags half a sample (Fig. 2.3)
//   kMovingAverage   eq. 2.20: mean of the last n backward-Euler samples
//   kExponential     eq. 2.23: α·q̇_be[k] + (1-α)·q̇_exp[k-1]
//   kKalman          per joint, state (q, q̇, q̈) with white-noise jerk, measurement
//                    q with the encoder's quantization noise (thesis future work §4.1)
#pragma once

#include <array>

#include "wamctl/types.hpp"

namespace wamctl {

enum class EstimatorKind { kBackwardEuler = 0, kMovingAverage = 1, kExponential = 2, kKalman = 3 };

struct EstimatorConfig {
  EstimatorKind kind = EstimatorKind::kKalman;
  int window = 4;               // moving average n (1..kMaxWindow)
  double alpha = 0.6;           // EMA weight (0, 1] (Fig. 2.4 uses 0.6)
  double jerk_std = 3000.0;     // Kalman process noise, rad/s³ (300 lags enough to destabilise Table B.3 gains in sim; 3000 tracks best)
  VecN meas_std;                // Kalman measurement noise per joint, rad (encoder step / √12)
};

inline constexpr int kMaxWindow = 64;
// The longest interval (in nominal periods) a sample is differenced over.
inline constexpr int kMaxGapTicks = 25;

class VelocityEstimator {
 public:
  VelocityEstimator() = default;
  // Throws std::invalid_argument for a bad configuration.
  VelocityEstimator(int dof, double dt, const EstimatorConfig& cfg);

  void reset(const VecN& q);
  // One sample; returns the velocity estimate (rad/s). No allocation.
  const VecN& update(const VecN& q);
  // One sample taken dt_s (s) after the previous one instead of the nominal
  // Δt (a late tick, missed replies): the difference is over the interval
  // the arm really moved in. Keeping the old estimate across such ticks
  // instead (rebase) damps against a velocity the arm may since have
  // reversed; on a loaded host, with most ticks irregular, that fed J3 an
  // oscillation to 7 rad/s (issue 15). dt_s outside [Δt, kMaxGapTicks·Δt]:
  // rebase(q) (a sample that came early: an encoder count over a fraction of
  // Δt reads as a speed, 0.07 rad/s on J1 at Δt/4). No allocation.
  const VecN& update(const VecN& q, double dt_s);
  // A sample after a gap of unknown length (a late or missed tick): take q
  // as the new reference without differencing across the gap, keep the
  // previous velocity estimate.
  const VecN& rebase(const VecN& q);
  const VecN& velocity() const { return v_; }
  const VecN& acceleration() const { return a_; }  // Kalman only; zero otherwise
  const EstimatorConfig& config() const { return cfg_; }

 private:
  int dof_ = 0;
  double dt_ = 0.002;
  EstimatorConfig cfg_;
  bool primed_ = false;
  VecN q_prev_, v_, a_, sum_;
  std::array<VecN, kMaxWindow> ring_{};
  int ring_pos_ = 0, ring_fill_ = 0;
  // Kalman: per-joint state and covariance (3x3), F and Q for Δt.
  std::array<Eigen::Vector3d, kMaxDof> x_{};
  std::array<Eigen::Matrix3d, kMaxDof> P_{};
  Eigen::Matrix3d F_, Q_;
};

}  // namespace wamctl
