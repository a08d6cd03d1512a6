#include "wamctl/sim_step.hpp"

#include <algorithm>

namespace wamctl {

bool hand_moving(const HandServo& h, const mjData* d) {
  if (h.act0 < 0) return false;
  const double* ctrl = d->ctrl + h.act0;
  bool fingers_rest = true;
  for (int i = 0; i < 3; ++i)
    if (ctrl[i] != h.target[i] && !h.stalled[i]) fingers_rest = false;
  return !(fingers_rest && ctrl[3] == h.target[3]);
}

bool hand_tick(HandServo& h, mjData* d, double dt) {
  double* ctrl = d->ctrl + h.act0;
  double step[4];
  bool any = false;
  for (int i = 0; i < 4; ++i) {
    const double lim = h.rate[i] * dt;
    step[i] = std::clamp(h.target[i] - ctrl[i], -lim, lim);
  }
  for (int i = 0; i < 3; ++i) {
    if (step[i] > 0) {
      const double ahead = ctrl[i] - d->qpos[h.finger_qpos[i]];
      if (ahead > h.stall_lag) h.stalled[i] = true;
      if (h.stalled[i]) step[i] = 0.0;
    }
  }
  for (int i = 0; i < 4; ++i) {
    if (step[i] != 0.0) {
      ctrl[i] += step[i];
      any = true;
    }
  }
  return any;
}

int run_frames(Controller& ctl, SimPlant& plant, int ticks_per_frame, int frames, double frame_dt, HandServo* hand,
               int object_qpos, RunLog* log, double* poses, int* ticks_run) {
  mjData* d = plant.data();
  bool moving = hand && hand_moving(*hand, d);
  int ticks = 0;
  for (int f = 0; f < frames; ++f) {
    if (moving) moving = hand_tick(*hand, d, frame_dt);
    const int done = run(ctl, plant, ticks_per_frame, log, ticks);
    ticks += done;
    if (done < ticks_per_frame) {
      if (ticks_run) *ticks_run = ticks;
      return f;
    }
    if (object_qpos >= 0 && poses) {
      double* out = poses + 12 * f;
      for (int i = 0; i < 3; ++i) out[i] = d->qpos[object_qpos + i];
      mju_quat2Mat(out + 3, d->qpos + object_qpos + 3);
    }
  }
  if (ticks_run) *ticks_run = ticks;
  return frames;
}

}  // namespace wamctl
