#include "wamctl/sim_plant.hpp"

#include <cmath>
#include <stdexcept>

#include "wamctl/rotations.hpp"

namespace wamctl {

SimPlant::SimPlant(mjModel* m, mjData* d, int dof, const Transmission& tr, const PlantConfig& cfg, int tool_site)
    : m_(m), d_(d), n_(dof), tr_(tr), cfg_(cfg), tool_site_(tool_site) {
  if (!m || !d) throw std::invalid_argument("SimPlant: null MuJoCo model or data");
  if (dof < 1 || dof > kMaxDof || m->nv < dof || m->nu < dof)
    throw std::invalid_argument("SimPlant: the model has fewer joints or actuators than the arm's dof");
  if (tr.j2mp.rows() != dof || tr.j2mp.cols() != dof || tr.counts.size() != dof || tr.ipnm.size() != dof)
    throw std::invalid_argument("SimPlant: transmission sizes do not match the dof");
  if (cfg.substeps < 1) throw std::invalid_argument("SimPlant: substeps must be >= 1");
  if (tool_site < 0 || tool_site >= m->nsite) throw std::invalid_argument("SimPlant: bad tool site id");
  m2jp_ = tr.j2mp.inverse();
  j2mp_T_ = tr.j2mp.transpose();
  j2mp_T_inv_ = j2mp_T_.inverse();
  damping0_.resize(dof);
  friction0_.resize(dof);
  for (int j = 0; j < dof; ++j) {
    const int dofadr = m->jnt_dofadr[j];
    damping0_[j] = m->dof_damping[dofadr];
    friction0_[j] = m->dof_frictionloss[dofadr];
  }
  pending_ = applied_ = VecN::Zero(dof);
  set_config(cfg);
}

void SimPlant::set_config(const PlantConfig& cfg) {
  if (cfg.substeps < 1) throw std::invalid_argument("SimPlant: substeps must be >= 1");
  cfg_ = cfg;
  for (int j = 0; j < n_; ++j) {
    const int dofadr = m_->jnt_dofadr[j];
    m_->dof_damping[dofadr] = cfg.friction ? damping0_[j] : 0.0;
    m_->dof_frictionloss[dofadr] = cfg.friction ? friction0_[j] : 0.0;
  }
}

void SimPlant::measure(VecN& q) const {
  q.resize(n_);
  for (int j = 0; j < n_; ++j) q[j] = d_->qpos[m_->jnt_qposadr[j]];
  if (!cfg_.encoder_quantization) return;
  // joint -> motor angle -> whole counts -> joint (what the pucks report)
  VecN motor = tr_.j2mp * q;
  for (int i = 0; i < n_; ++i) {
    const double per = 2 * M_PI / tr_.counts[i];
    motor[i] = std::round(motor[i] / per) * per;
  }
  q.noalias() = m2jp_ * motor;
}

void SimPlant::command(const VecN& tau) {
  VecN t = tau;
  if (cfg_.torque_quantization) {
    // joint torque -> motor torque -> puck units (14-bit) -> back
    VecN motor = j2mp_T_inv_ * t;
    for (int i = 0; i < n_; ++i) {
      const double units = std::clamp(std::round(motor[i] * tr_.ipnm[i]), -tr_.puck_max, tr_.puck_max);
      motor[i] = units / tr_.ipnm[i];
    }
    t.noalias() = j2mp_T_ * motor;
  }
  if (cfg_.latency) {
    applied_ = pending_;
    pending_ = t;
  } else {
    applied_ = t;
  }
}

bool SimPlant::step() {
  for (int j = 0; j < n_; ++j) d_->ctrl[j] = applied_[j];
  const int bad0 = d_->warning[mjWARN_BADQACC].number + d_->warning[mjWARN_BADQPOS].number +
                   d_->warning[mjWARN_BADQVEL].number;
  for (int s = 0; s < cfg_.substeps; ++s) {
    mj_step(m_, d_);
    const int bad = d_->warning[mjWARN_BADQACC].number + d_->warning[mjWARN_BADQPOS].number +
                    d_->warning[mjWARN_BADQVEL].number;
    if (bad != bad0) return false;  // MuJoCo reset the state: the simulation diverged
  }
  return true;
}

VecN SimPlant::joint_resolution() const {
  VecN r(n_);
  for (int j = 0; j < n_; ++j) {
    int best = 0;
    for (int i = 0; i < n_; ++i)
      if (std::abs(tr_.j2mp(i, j)) > std::abs(tr_.j2mp(best, j))) best = i;
    r[j] = (2 * M_PI / tr_.counts[best]) / std::abs(tr_.j2mp(best, j));
  }
  return r;
}

int run(Controller& ctl, SimPlant& plant, int ticks, RunLog* log, int offset) {
  mjModel* m = plant.model();
  mjData* d = plant.data();
  const int n = plant.dof();
  VecN q(n);
  int k = 0;
  for (; k < ticks; ++k) {
    // the true state is logged at the instant the encoders are read, so that
    // q, q_meas and q_des of a row belong to the same tick (as the thesis's
    // feedback packet pairs q[k] with qdes[k])
    const int r = offset + k;
    const bool rec = log && r < log->capacity;
    if (rec) {
      log->t[r] = d->time;
      for (int j = 0; j < n; ++j) {
        log->q[r * n + j] = d->qpos[m->jnt_qposadr[j]];
        log->qd[r * n + j] = d->qvel[m->jnt_dofadr[j]];
      }
      const int s = plant.tool_site();
      Mat3 R;
      for (int a = 0; a < 3; ++a) {
        log->tool[r * 6 + a] = d->site_xpos[3 * s + a];
        for (int b = 0; b < 3; ++b) R(a, b) = d->site_xmat[9 * s + 3 * a + b];
      }
      const Vec3 w = axis_angle(R);
      for (int a = 0; a < 3; ++a) log->tool[r * 6 + 3 + a] = w[a];
    }
    plant.measure(q);
    const VecN& tau = ctl.tick(q);
    plant.command(tau);
    if (rec) {
      const TickOutput& o = ctl.output();
      for (int j = 0; j < n; ++j) {
        log->q_meas[r * n + j] = q[j];
        log->qd_est[r * n + j] = o.qd[j];
        log->q_des[r * n + j] = o.q_des[j];
        log->qd_des[r * n + j] = o.qd_des[j];
        log->qdd_des[r * n + j] = o.qdd_des[j];
        log->tau[r * n + j] = plant.applied()[j];
      }
      for (int i = 0; i < 6; ++i) {
        log->w_des[r * 6 + i] = o.w_des[i];
        log->wd_des[r * 6 + i] = o.wd_des[i];
      }
      log->mode[r] = static_cast<int32_t>(o.mode);
      log->faults[r] = o.faults;
      log->block[r] = o.block;
    }
    const bool ok = plant.step();
    if (!ok) return k + 1;
  }
  return k;
}

}  // namespace wamctl
