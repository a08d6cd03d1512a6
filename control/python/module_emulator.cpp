// Python binding of the compiled puck emulator as a thread (`wamctl._wamemu`):
// the emulated lab runs it on its one MuJoCo scene, borrowed from Python's
// mujoco by the objects' `_address`, so that the pucks answer wamd and step
// the scene without the interpreter (issue 15, item 1). Every Python reader or
// writer of that scene holds the emulator's lock (`acquire`/`release`, which
// wait with the GIL released). wamemu (control/emulator/main.cpp) is the same
// service as a process of its own.
#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>

#include <atomic>
#include <cstdio>
#include <memory>
#include <exception>
#include <future>
#include <stdexcept>
#include <string>
#include <thread>

#include "../emulator/service.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

class SceneEmulator {
 public:
  SceneEmulator(uintptr_t model_address, uintptr_t data_address, const std::string& config)
      : service_(wamemu::Options::parse(config), reinterpret_cast<mjModel*>(model_address),
                 reinterpret_cast<mjData*>(data_address)) {}
  ~SceneEmulator() { stop(); }

  bool start() {
    if (thread_.joinable()) throw std::runtime_error("the emulator is already serving");
    auto ready = std::make_shared<std::promise<bool>>();  // shared: the thread may outlive start()'s frame
    std::future<bool> started = ready->get_future();
    stop_ = false;
    thread_ = std::thread([this, ready] {
      bool told = false;
      try {
        service_.run(stop_, [&](bool rt) {
          told = true;
          ready->set_value(rt);
        });
      } catch (...) {
        if (!told) ready->set_exception(std::current_exception());
        else std::fprintf(stderr, "wamemu: the bus loop stopped on an error\n");
      }
    });
    try {
      return started.get();
    } catch (...) {
      thread_.join();
      throw;
    }
  }
  void stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  std::string call(const std::string& line) { return service_.call(line); }
  void acquire() { service_.mutex().lock(); }
  void release() { service_.mutex().unlock(); }

 private:
  wamemu::EmulatorService service_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

}  // namespace

NB_MODULE(_wamemu, m) {
  m.doc() = "The compiled puck emulator as a thread on a shared MuJoCo scene (wam_lab.compiled_emulator).";
  nb::class_<SceneEmulator>(m, "SceneEmulator")
      .def(nb::init<uintptr_t, uintptr_t, const std::string&>(), "model_address"_a, "data_address"_a, "config"_a,
           "Borrow Python mujoco's MjModel/MjData by their `_address` (keep them alive); `config` is wamemu's "
           "key = value text (shared_scene = 1). Opens the CAN bus.")
      .def("start", &SceneEmulator::start, nb::call_guard<nb::gil_scoped_release>(),
           "Serve on a thread of its own (SCHED_FIFO where permitted); True if real-time scheduling took.")
      .def("stop", &SceneEmulator::stop, nb::call_guard<nb::gil_scoped_release>())
      .def("call", &SceneEmulator::call, "line"_a, nb::call_guard<nb::gil_scoped_release>(),
           "One operator call (as wamemu's stdin): 'ok ...' or 'error KIND: reason'.")
      .def("acquire", &SceneEmulator::acquire, nb::call_guard<nb::gil_scoped_release>(),
           "Take the scene's lock (recursive, per thread), waiting without the GIL.")
      .def("release", &SceneEmulator::release);
}
