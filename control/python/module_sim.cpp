// Python binding of the simulated arm: the MuJoCo plant under the controller
// (sim_plant.hpp, sim_step.hpp) and the C++ loops that run them together. A
// module of its own, `wamctl._wamctl_sim`, so that the controller core's
// binding (`wamctl._wamctl`) and wamd load no simulator: a lab PC's drivers
// never need MuJoCo. The Controller it takes is `_wamctl`'s.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/vector.h>

#include <array>
#include <cmath>
#include <memory>
#include <set>
#include <stdexcept>
#include <vector>

#include "binding.hpp"
#include "wamctl/controller.hpp"
#include "wamctl/sim_plant.hpp"
#include "wamctl/sim_step.hpp"
#include "wamctl/worker_pool.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace wamctl;
using namespace wamctl::binding;

namespace {

// A run's log, written by the C++ run straight into buffers that numpy
// then owns (no copy: a run's log is returned on every environment step).
template <class T>
struct Buffer {
  T* data = nullptr;
  std::vector<size_t> shape;
  Buffer(size_t rows, size_t cols) : data(new T[rows * cols ? rows * cols : 1]()), shape{rows} {
    if (cols != 1) shape.push_back(cols);
  }
  Buffer(const Buffer&) = delete;
  ~Buffer() { delete[] data; }
  // Hand the buffer to numpy, `rows` rows of it (the run may stop early).
  nb::ndarray<nb::numpy, T> release(size_t rows) {
    T* p = data;
    data = nullptr;
    nb::capsule owner(p, [](void* q) noexcept { delete[] static_cast<T*>(q); });
    std::vector<size_t> sh = shape;
    sh[0] = rows;
    return nb::ndarray<nb::numpy, T>(p, sh.size(), sh.data(), owner);
  }
};

struct RunBuffers {
  int capacity, n;
  Buffer<double> t, q, qd, q_meas, qd_est, q_des, qd_des, qdd_des, tau, w_des, wd_des, tool;
  Buffer<int32_t> mode;
  Buffer<uint32_t> faults, block;
  RunLog log;
  RunBuffers(int cap, int n_)
      : capacity(cap), n(n_), t(cap, 1), q(cap, n_), qd(cap, n_), q_meas(cap, n_), qd_est(cap, n_), q_des(cap, n_),
        qd_des(cap, n_), qdd_des(cap, n_), tau(cap, n_), w_des(cap, 6), wd_des(cap, 6), tool(cap, 6), mode(cap, 1),
        faults(cap, 1), block(cap, 1) {
    log = RunLog{cap, n, t.data, q.data, qd.data, q_meas.data, qd_est.data, q_des.data, qd_des.data, qdd_des.data,
                 tau.data, w_des.data, wd_des.data, tool.data, mode.data, faults.data, block.data};
  }
};

nb::dict run_to_dict(RunBuffers& b, int rows) {
  const size_t r = size_t(rows);
  nb::dict d;
  d["t"] = b.t.release(r);
  d["q"] = b.q.release(r);
  d["qd"] = b.qd.release(r);
  d["q_meas"] = b.q_meas.release(r);
  d["qd_est"] = b.qd_est.release(r);
  d["q_des"] = b.q_des.release(r);
  d["qd_des"] = b.qd_des.release(r);
  d["qdd_des"] = b.qdd_des.release(r);
  d["tau"] = b.tau.release(r);
  d["w_des"] = b.w_des.release(r);
  d["wd_des"] = b.wd_des.release(r);
  d["tool"] = b.tool.release(r);
  d["mode"] = b.mode.release(r);
  d["faults"] = b.faults.release(r);
  d["block"] = b.block.release(r);
  return d;
}

// What run_frames needs of its arguments, checked before the GIL is released.
void check_frames(SimPlant& p, int ticks_per_frame, int frames, const HandServo* hand, int object_qpos) {
  if (ticks_per_frame < 1 || frames < 0) throw std::invalid_argument("ticks_per_frame must be >= 1, frames >= 0");
  if (object_qpos >= 0 && object_qpos + 7 > p.model()->nq)
    throw std::invalid_argument("object_qpos: not a free joint's qpos address in this model");
  if (hand) {
    const int nu = p.model()->nu;
    if (hand->act0 + 4 > nu) throw std::invalid_argument("HandServo.act0: the model has too few actuators");
    for (int a : hand->finger_qpos)
      if (a < 0 || a >= p.model()->nq) throw std::invalid_argument("HandServo.finger_qpos out of range");
  }
}

// One world's step on a WorkerPool: its parts (referenced from Python until
// the step's result is taken), its log and poses (allocated before it is
// queued), its result.
struct WorldRun : PoolTask {
  nb::object refs;                     // the controller, plant, hand and `keep`: alive while the run may use them
  Controller* controller;
  SimPlant* plant;
  HandServo* hand;
  int ticks_per_frame, frames, object_qpos;
  double frame_dt;
  RunBuffers log;
  nb::ndarray<nb::numpy, double> poses;
  int frames_done = 0, ticks = 0;
  bool taken = false;

  WorldRun(Controller& c, SimPlant& p, HandServo& h, int tpf, int frames_, double dt, int object_qpos_)
      : controller(&c), plant(&p), hand(&h), ticks_per_frame(tpf), frames(frames_), object_qpos(object_qpos_),
        frame_dt(dt), log(tpf * frames_, p.dof()), poses(owned<double>({size_t(frames_), 12})) {
    run = [](PoolTask* t) {
      auto& w = *static_cast<WorldRun*>(t);
      w.frames_done = run_frames(*w.controller, *w.plant, w.ticks_per_frame, w.frames, w.frame_dt, w.hand, w.object_qpos,
                          &w.log.log, w.poses.data(), &w.ticks);
    };
  }
};

// The pool and the parts its queued runs use: two runs at once on one
// controller, plant or hand would race, so a part is busy from start() to
// its result.
struct StepPool {
  WorkerPool pool;
  bool help;                      // a waiting result() runs queued worlds itself
  std::set<const void*> busy;
  StepPool(int workers, bool help_) : pool(workers), help(help_) {}
};

class PendingRun {
 public:
  PendingRun(StepPool& owner, std::unique_ptr<WorldRun> run, std::array<const void*, 3> parts)
      : owner_(&owner), run_(std::move(run)), parts_(parts) {}
  PendingRun(PendingRun&&) = default;
  ~PendingRun() {
    // dropped unread: the run still must not outlive its parts (its error, if any, is dropped with it)
    if (run_ && !run_->taken) try {
        finish();
      } catch (...) {
      }
  }
  PoolTask* task() { return run_.get(); }
  void submitted() { submitted_ = true; }
  nb::dict result() {
    if (!run_ || run_->taken) throw std::runtime_error("PendingRun.result: the result was taken already");
    finish();
    nb::dict d = run_to_dict(run_->log, run_->ticks);
    d["frames"] = run_->frames_done;
    d["object_pose"] = run_->poses;
    return d;
  }

 private:
  void finish() {
    run_->taken = true;
    std::exception_ptr error;
    if (submitted_) {
      nb::gil_scoped_release release;
      try {
        owner_->pool.wait(run_.get(), owner_->help);
      } catch (...) {
        error = std::current_exception();
      }
    }
    for (const void* part : parts_) owner_->busy.erase(part);
    if (error) std::rethrow_exception(error);
  }
  StepPool* owner_;
  std::unique_ptr<WorldRun> run_;
  std::array<const void*, 3> parts_;
  bool submitted_ = false;
};

}  // namespace

NB_MODULE(_wamctl_sim, m) {
  nb::module_::import_("wamctl._wamctl");  // registers Controller, which every run takes

  nb::class_<PlantConfig>(m, "PlantConfig")
      .def(nb::init<>())
      .def_rw("substeps", &PlantConfig::substeps)
      .def_rw("friction", &PlantConfig::friction)
      .def_rw("encoder_quantization", &PlantConfig::encoder_quantization)
      .def_rw("torque_quantization", &PlantConfig::torque_quantization)
      .def_rw("latency", &PlantConfig::latency);

  nb::class_<SimPlant>(m, "SimPlant", "The MuJoCo arm under the controller, with a real WAM's disturbances.")
      .def("__init__", [](SimPlant* self, uintptr_t model_address, uintptr_t data_address, int dof, const Arr2& j2mp,
                          const Arr1& counts, const Arr1& ipnm, double puck_max, const PlantConfig& cfg,
                          int tool_site) {
        Transmission tr;
        tr.j2mp = MatN(dof, dof);
        for (int i = 0; i < dof; ++i)
          for (int j = 0; j < dof; ++j) tr.j2mp(i, j) = j2mp(i, j);
        tr.counts = to_vec(counts, "counts", dof);
        tr.ipnm = to_vec(ipnm, "ipnm", dof);
        tr.puck_max = puck_max;
        new (self) SimPlant(reinterpret_cast<mjModel*>(model_address), reinterpret_cast<mjData*>(data_address), dof,
                            tr, cfg, tool_site);
      }, "model_address"_a, "data_address"_a, "dof"_a, "j2mp"_a, "counts"_a, "ipnm"_a, "puck_max"_a, "config"_a,
      "tool_site"_a, "Borrow Python mujoco's MjModel/MjData by their `_address` (keep them alive).")
      .def("set_config", &SimPlant::set_config)
      .def_prop_ro("config", &SimPlant::config)
      .def("measure", [](const SimPlant& p) {
        VecN q;
        p.measure(q);
        return to_numpy(q);
      })
      .def("command", [](SimPlant& p, const Arr1& tau) { p.command(to_vec(tau, "tau", p.dof())); })
      .def("step", &SimPlant::step)
      .def("joint_resolution", [](const SimPlant& p) { return to_numpy(p.joint_resolution()); });

  m.def("run", [](Controller& c, SimPlant& p, int ticks) {
        if (ticks < 0) throw std::invalid_argument("ticks must be >= 0");
        RunBuffers buf(ticks, p.dof());
        int done;
        {
          nb::gil_scoped_release release;
          done = run(c, p, ticks, &buf.log, 0);
        }
        return run_to_dict(buf, done);
      }, "controller"_a, "plant"_a, "ticks"_a,
      "Run `ticks` control ticks in C++ (measure, tick, command, physics); returns the full-rate log.");
  nb::class_<HandServo>(m, "HandServo",
                         "The BarrettHand's set-point loop (§2.6) on MuJoCo's hand servos: four consecutive "
                         "actuators f1 f2 f3 spread from `act0`; ramps at `rate` (rad/s); a closing finger whose set "
                         "point runs `stall_lag` ahead of it has stalled and holds until a new target.")
      .def("__init__", [](HandServo* h, int act0, std::array<int, 3> finger_qpos, std::array<double, 4> rate,
                          double stall_lag) {
        new (h) HandServo();
        if (act0 < 0) throw std::invalid_argument("act0 must be >= 0");
        for (double r : rate)
          if (!(r > 0)) throw std::invalid_argument("rate: every servo speed must be > 0");
        if (!(stall_lag > 0)) throw std::invalid_argument("stall_lag must be > 0");
        h->act0 = act0;
        h->finger_qpos = finger_qpos;
        h->rate = rate;
        h->stall_lag = stall_lag;
      }, "act0"_a, "finger_qpos"_a, "rate"_a, "stall_lag"_a)
      .def("command", [](HandServo& h, double fingers, double spread) {
        if (!std::isfinite(fingers) || !std::isfinite(spread)) throw std::invalid_argument("hand targets must be finite");
        if (fingers != h.target[0]) h.stalled = {false, false, false};  // a new command starts a new move
        h.target = {fingers, fingers, fingers, spread};
      }, "fingers"_a, "spread"_a, "Set the finger (all three) and spread targets (rad).")
      .def("reset", [](HandServo& h) {
        h.target = {0, 0, 0, 0};
        h.stalled = {false, false, false};
      })
      .def_prop_ro("target", [](const HandServo& h) { return std::vector<double>(h.target.begin(), h.target.end()); })
      .def_prop_ro("stalled", [](const HandServo& h) { return std::vector<bool>(h.stalled.begin(), h.stalled.end()); });

  m.def("run_frames", [](Controller& c, SimPlant& p, int ticks_per_frame, int frames, double frame_dt,
                         HandServo* hand, int object_qpos) {
        check_frames(p, ticks_per_frame, frames, hand, object_qpos);
        RunBuffers buf(ticks_per_frame * frames, p.dof());
        auto poses = owned<double>({size_t(frames), 12});
        int done, ticks;
        {
          nb::gil_scoped_release release;
          done = run_frames(c, p, ticks_per_frame, frames, frame_dt, hand, object_qpos, &buf.log, poses.data(), &ticks);
        }
        nb::dict d = run_to_dict(buf, ticks);
        d["frames"] = done;
        d["object_pose"] = poses;
        return d;
      }, "controller"_a, "plant"_a, "ticks_per_frame"_a, "frames"_a, "frame_dt"_a, "hand"_a.none(), "object_qpos"_a,
      "One environment step in C++: `frames` × `ticks_per_frame` control ticks, the hand servo advanced by "
      "`frame_dt` before each frame, the object's pose (frames × 12: position, R row-major; rows past `frames` "
      "unset) after each. Returns the run log plus 'frames' and 'object_pose'.");

  nb::class_<PendingRun>(m, "PendingRun", "One world's step queued on a StepPool (StepPool.start).")
      .def("result", &PendingRun::result,
           "Wait for the run (the GIL released; with the pool's help, this thread runs queued runs meanwhile) and return what "
           "run_frames returns. Once.");

  nb::class_<StepPool>(m, "StepPool",
                       "Worker threads for the batched environment: start() queues one world's run_frames and "
                       "returns at once, so that Python prepares the next world (or reads the last) while they run.")
      .def(nb::init<int, bool>(), "workers"_a, "help"_a = true,
           "help: a result() that waits runs queued worlds on its own thread meanwhile (always with no workers); "
           "off, it sleeps and leaves the cores to the workers")
      .def_prop_ro("workers", [](const StepPool& p) { return p.pool.workers(); })
      .def_prop_ro("help", [](const StepPool& p) { return p.help; })
      .def("start", [](nb::handle self, Controller& c, SimPlant& p, int ticks_per_frame, int frames, double frame_dt,
                       HandServo& hand, int object_qpos, nb::object keep) {
        StepPool& pool = nb::cast<StepPool&>(self);
        check_frames(p, ticks_per_frame, frames, &hand, object_qpos);
        const std::array<const void*, 3> parts{&c, p.data(), &hand};
        for (const void* part : parts)
          if (pool.busy.count(part))
            throw std::invalid_argument("StepPool.start: this world's controller, plant or hand is still running "
                                        "(take its PendingRun's result first); each world needs its own");
        auto run = std::make_unique<WorldRun>(c, p, hand, ticks_per_frame, frames, frame_dt, object_qpos);
        run->refs = nb::make_tuple(nb::find(&c), nb::find(&p), nb::find(&hand), self, keep);
        PendingRun pending(pool, std::move(run), parts);   // from here on, its destructor waits for the run
        for (const void* part : parts) pool.busy.insert(part);
        pool.pool.submit(pending.task());
        pending.submitted();
        return pending;
      }, "controller"_a, "plant"_a, "ticks_per_frame"_a, "frames"_a, "frame_dt"_a, "hand"_a, "object_qpos"_a,
      "keep"_a = nb::none(),
      "Queue run_frames(controller, plant, ticks_per_frame, frames, frame_dt, hand, object_qpos) on the pool's "
      "threads, without the GIL; returns a PendingRun at once. `keep` (the environment, which owns the plant's "
      "MjModel and MjData) is kept alive with the parts until the run's result is taken.");

  m.def("run_nolog", [](Controller& c, SimPlant& p, int ticks) {
        nb::gil_scoped_release release;
        return run(c, p, ticks, nullptr, 0);
      }, "controller"_a, "plant"_a, "ticks"_a);
}
