#include "wamctl/estimators.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

namespace wamctl {

VelocityEstimator::VelocityEstimator(int dof, double dt, const EstimatorConfig& cfg)
    : dof_(dof), dt_(dt), cfg_(cfg) {
  if (dof < 1 || dof > kMaxDof) throw std::invalid_argument("estimator: dof must be 1.." + std::to_string(kMaxDof));
  if (!(dt > 0) || !std::isfinite(dt)) throw std::invalid_argument("estimator: dt must be a positive number");
  if (cfg.window < 1 || cfg.window > kMaxWindow)
    throw std::invalid_argument("estimator: moving-average window must be 1.." + std::to_string(kMaxWindow));
  if (!(cfg.alpha > 0 && cfg.alpha <= 1)) throw std::invalid_argument("estimator: EMA alpha must be in (0, 1]");
  if (!(cfg.jerk_std > 0)) throw std::invalid_argument("estimator: Kalman jerk_std must be positive");
  if (cfg_.meas_std.size() != dof) cfg_.meas_std = VecN::Constant(dof, 1e-4);
  for (int j = 0; j < dof; ++j)
    if (!(cfg_.meas_std[j] > 0)) throw std::invalid_argument("estimator: Kalman meas_std must be positive");
  q_prev_ = v_ = a_ = sum_ = VecN::Zero(dof);
  for (auto& r : ring_) r = VecN::Zero(dof);
  const double h = dt;
  F_ << 1, h, h * h / 2, 0, 1, h, 0, 0, 1;
  // Discrete white-noise jerk (Bar-Shalom): G = [h³/6, h²/2, h], Q = G Gᵀ σ².
  Eigen::Vector3d G(h * h * h / 6, h * h / 2, h);
  Q_ = G * G.transpose() * cfg.jerk_std * cfg.jerk_std;
}

void VelocityEstimator::reset(const VecN& q) {
  q_prev_ = q;
  v_.setZero();
  a_.setZero();
  sum_.setZero();
  for (auto& r : ring_) r.setZero();
  ring_pos_ = ring_fill_ = 0;
  for (int j = 0; j < dof_; ++j) {
    x_[j] = Eigen::Vector3d(q[j], 0, 0);
    const double r = cfg_.meas_std[j];
    P_[j] = Eigen::Vector3d(r * r, 1.0, 100.0).asDiagonal();
  }
  primed_ = true;
}

const VecN& VelocityEstimator::rebase(const VecN& q) {
  if (!primed_) return update(q);
  q_prev_ = q;
  if (cfg_.kind == EstimatorKind::kKalman)
    for (int j = 0; j < dof_; ++j) x_[j][0] = q[j];
  return v_;
}

const VecN& VelocityEstimator::update(const VecN& q) { return update(q, dt_); }

const VecN& VelocityEstimator::update(const VecN& q, double h) {
  if (!primed_) {
    reset(q);
    return v_;
  }
  if (!(h >= dt_ && h <= kMaxGapTicks * dt_)) return rebase(q);
  switch (cfg_.kind) {
    case EstimatorKind::kBackwardEuler:
      v_ = (q - q_prev_) / h;
      break;
    case EstimatorKind::kMovingAverage: {
      // running sum over a ring of backward-Euler samples (eq. 2.20)
      VecN& slot = ring_[ring_pos_];
      sum_ -= slot;
      slot = (q - q_prev_) / h;
      sum_ += slot;
      ring_pos_ = (ring_pos_ + 1) % cfg_.window;
      if (ring_fill_ < cfg_.window) ++ring_fill_;
      v_ = sum_ / static_cast<double>(ring_fill_);
      break;
    }
    case EstimatorKind::kExponential:
      v_ = cfg_.alpha * ((q - q_prev_) / h) + (1.0 - cfg_.alpha) * v_;
      break;
    case EstimatorKind::kKalman: {
      // F and Q for this interval (the nominal ones precomputed)
      Eigen::Matrix3d F = F_, Q = Q_;
      if (h != dt_) {
        F << 1, h, h * h / 2, 0, 1, h, 0, 0, 1;
        const Eigen::Vector3d G(h * h * h / 6, h * h / 2, h);
        Q = G * G.transpose() * cfg_.jerk_std * cfg_.jerk_std;
      }
      for (int j = 0; j < dof_; ++j) {
        Eigen::Vector3d x = F * x_[j];
        Eigen::Matrix3d P = F * P_[j] * F.transpose() + Q;
        const double r = cfg_.meas_std[j];
        const double S = P(0, 0) + r * r;
        const Eigen::Vector3d K = P.col(0) / S;
        x += K * (q[j] - x[0]);
        P -= K * P.row(0);
        x_[j] = x;
        P_[j] = 0.5 * (P + P.transpose());
        v_[j] = x[1];
        a_[j] = x[2];
      }
      break;
    }
  }
  q_prev_ = q;
  return v_;
}

}  // namespace wamctl
