// Python binding of the controller core: thin, the same names as C++, sizes
// and units in the docstrings. Arrays cross as numpy float64 (copied into
// the core's fixed-capacity vectors: a call costs about a microsecond).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <stdexcept>
#include <vector>

#include "wamctl/controller.hpp"
#include "wamctl/rotations.hpp"
#include "wamctl/ik.hpp"
#include "wamctl/mocap_sim.hpp"
#include "wamctl/wire.hpp"
#include "binding.hpp"
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>
#include <optional>

namespace nb = nanobind;
using namespace nb::literals;
using namespace wamctl;
using namespace wamctl::binding;

namespace {

class CommandRefused : public std::runtime_error {
  using std::runtime_error::runtime_error;
};

void check(const Status& s) {
  if (!s.ok) throw CommandRefused(s.message);
}

Mat3 mat3_of(const Arr2& T, const char* name) {
  if (T.shape(0) != 4 || T.shape(1) != 4) throw std::invalid_argument(std::string(name) + ": expected a 4x4 transform");
  Mat3 R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = T(i, j);
  return R;
}

void check_size(const ArrA& a, size_t n, const char* name) {
  if (a.size() != n)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(n) + " values, got " +
                                std::to_string(a.size()));
}
}  // namespace

NB_MODULE(_wamctl, m) {
  m.doc() = "The compiled WAM controller core (control/): model, estimators, trajectories, controllers, sim plant.";
  nb::exception<CommandRefused>(m, "CommandRefused", PyExc_ValueError);

  m.attr("MAX_DOF") = kMaxDof;
  m.attr("MOCAP_MAX_MARKERS") = kMocapMaxMarkers;
  m.attr("FAULT_BAD_MEASUREMENT") = uint32_t(kFaultBadMeasurement);
  m.attr("FAULT_JOINT_LIMIT") = uint32_t(kFaultJointLimit);
  m.attr("FAULT_VELOCITY") = uint32_t(kFaultVelocity);
  m.attr("FAULT_TABLE") = uint32_t(kFaultTable);
  m.attr("FAULT_TRAJECTORY") = uint32_t(kFaultTrajectory);
  m.attr("FAULT_TRACKING") = uint32_t(kFaultTracking);
  m.attr("WARN_VELOCITY") = uint32_t(kWarnVelocity);
  m.attr("WARN_TORQUE_SATURATED") = uint32_t(kWarnTorqueSaturated);
  m.attr("WARN_SINGULAR") = uint32_t(kWarnSingular);
  m.attr("WARN_OBSTACLE") = uint32_t(kWarnObstacle);

  nb::enum_<ControlLaw>(m, "ControlLaw")
      .value("PID_TORQUE", ControlLaw::kPidTorque)
      .value("COMPUTED_TORQUE", ControlLaw::kComputedTorque)
      .value("IMPEDANCE", ControlLaw::kImpedance);
  // the control modes (mode.hpp): integer enums, so that a record's mode
  // column and a packet's mode id compare with them
  nb::enum_<Mode>(m, "Mode", nb::is_arithmetic(), "What the controller runs on a tick (mode.hpp).")
      .value("JOINT", Mode::kJoint)
      .value("CARTESIAN", Mode::kCartesian)
      .value("IMPEDANCE", Mode::kImpedance)
      .value("TORQUE", Mode::kTorque)
      .value("HOLD", Mode::kHold)
      .value("GRAVITY", Mode::kGravity)
      .value("JOINT_IMPEDANCE", Mode::kJointImpedance);
  nb::enum_<WireMode>(m, "WireMode", nb::is_arithmetic(),
                      "The arm command's mode id, bits 0-2 of its packet id (thesis B.4.1; mode.hpp).")
      .value("JOINT", WireMode::kJoint)
      .value("CARTESIAN", WireMode::kCartesian)
      .value("JOINT_IMPEDANCE", WireMode::kJointImpedance)
      .value("TORQUE", WireMode::kTorque)
      .value("HOLD", WireMode::kHold)
      .value("GRAVITY", WireMode::kGravity)
      .value("VIA_POINT", WireMode::kViaPoint);
  m.def("wire_mode", &wire_mode, "mode"_a, "The wire id wamd reports for a controller mode (mode.hpp).");
  m.def("mode_of_wire", &mode_of_wire, "wire"_a,
        "The controller mode a command of this wire id puts the arm in (a via point queues a joint move).");
  nb::enum_<EstimatorKind>(m, "Estimator")
      .value("BACKWARD_EULER", EstimatorKind::kBackwardEuler)
      .value("MOVING_AVERAGE", EstimatorKind::kMovingAverage)
      .value("EXPONENTIAL", EstimatorKind::kExponential)
      .value("KALMAN", EstimatorKind::kKalman);

  nb::class_<ArmModel>(m, "ArmModel", "Constant arm model built from the generated URDF (hand lumped into 'tool').")
      .def_static("from_urdf_xml", &ArmModel::from_urdf_xml, "xml"_a)
      .def_ro("dof", &ArmModel::dof)
      .def_prop_ro("q_min", [](const ArmModel& a) { return to_numpy(a.q_min); })
      .def_prop_ro("q_max", [](const ArmModel& a) { return to_numpy(a.q_max); })
      .def_prop_ro("v_max", [](const ArmModel& a) { return to_numpy(a.v_max); })
      .def_prop_ro("tau_max", [](const ArmModel& a) { return to_numpy(a.tau_max); });

  nb::class_<ArmData>(m, "ArmData", "Workspace for the model's algorithms (one per thread).")
      .def(nb::init<const ArmModel&>(), "model"_a);

  m.def("gravity", [](const ArmModel& a, ArmData& d, const Arr1& q) {
        VecN out(a.dof);
        gravity(a, d, to_vec(q, "q", a.dof), out);
        return to_numpy(out);
      }, "model"_a, "data"_a, "q"_a, "G(q) (N·m): torques holding the arm against gravity.");
  m.def("inverse_dynamics", [](const ArmModel& a, ArmData& d, const Arr1& q, const Arr1& v, const Arr1& acc) {
        VecN out(a.dof);
        inverse_dynamics(a, d, to_vec(q, "q", a.dof), to_vec(v, "v", a.dof), to_vec(acc, "a", a.dof), out);
        return to_numpy(out);
      }, "model"_a, "data"_a, "q"_a, "v"_a, "a"_a, "RNEA: M(q)a + C(q,v)v + G(q) (N·m).");
  m.def("mass_matrix", [](const ArmModel& a, ArmData& d, const Arr1& q) {
        MatN M;
        mass_matrix(a, d, to_vec(q, "q", a.dof), M);
        return to_numpy(M);
      }, "model"_a, "data"_a, "q"_a, "Joint-space inertia M(q) (n×n, kg·m²).");
  m.def("tool_kinematics", [](const ArmModel& a, ArmData& d, const Arr1& q) {
        Vec3 p;
        Mat3 R;
        tool_kinematics(a, d, to_vec(q, "q", a.dof), p, R, true);
        Mat6N J = d.J;
        return nb::make_tuple(to_numpy(p), to_numpy(R), to_numpy(J));
      }, "model"_a, "data"_a, "q"_a,
      "Tool (frame N+1) position (m), rotation and 6×n Jacobian (eq. 2.12) in the base frame.");

  m.def("tool_pose", [](const ArmModel& a, ArmData& d, const Arr1& q) {
        Vec3 p;
        Mat3 R;
        tool_kinematics(a, d, to_vec(q, "q", a.dof), p, R, false);
        return nb::make_tuple(to_numpy(p), to_numpy(R));
      }, "model"_a, "data"_a, "q"_a, "Tool position (m) and rotation in the base frame, without the Jacobian.");
  nb::class_<PositionJointAction>(m, "PositionJointAction",
                                  "The 4-DOF Cartesian environment action: tool position + one joint, IK, trapezoid.")
      .def("__init__", [](PositionJointAction* p, const Arr1& lo, const Arr1& hi, double max_step, double max_rot_step,
                          int joint, int iterations, double damping, double secondary_damping, const Arr1& lower,
                          const Arr1& upper, const Arr1& v_cap, double a_cap, const Arr1& j_cap, double step_s) {
        new (p) PositionJointAction();
        p->workspace_lo = to_vec3(lo, "workspace_lo");
        p->workspace_hi = to_vec3(hi, "workspace_hi");
        p->lower = to_vec(lower, "lower");
        p->upper = to_vec(upper, "upper");
        p->v_cap = to_vec(v_cap, "v_cap", int(p->lower.size()));
        if (p->upper.size() != p->lower.size()) throw std::invalid_argument("lower and upper differ in size");
        if (joint < 0 || joint >= int(p->lower.size())) throw std::invalid_argument("joint out of range");
        if (!(max_step >= 0) || !(max_rot_step >= 0) || !(a_cap > 0) || !(step_s > 0) || iterations < 0)
          throw std::invalid_argument("PositionJointAction: steps >= 0, a_cap > 0, step_s > 0, iterations >= 0");
        p->max_step = max_step;
        p->max_rot_step = max_rot_step;
        p->joint = joint;
        p->iterations = iterations;
        p->ik = IkConfig{damping, secondary_damping};
        p->a_cap = a_cap;
        p->j_cap = to_vec(j_cap, "j_cap", int(p->lower.size()));
        p->step_s = step_s;
      }, "workspace_lo"_a, "workspace_hi"_a, "max_step"_a, "max_rot_step"_a, "joint"_a, "iterations"_a, "damping"_a,
      "secondary_damping"_a, "lower"_a, "upper"_a, "v_cap"_a, "a_cap"_a, "j_cap"_a, "step_s"_a);
  m.def("fit_step", &fit_step, "T"_a, "m"_a,
        "The period T' whose 'thirds' S-curve (v = 1.5 d/T', a = 4.5 d/T'^2), jerk ramps included, lasts T; "
        "m = max |delta_j| / j_j (s^3).");
  m.def("plan_position_joint", [](const ArmModel& a, ArmData& d, const PositionJointAction& act, const Arr1& q_ref,
                                  const Arr1& action) {
        if (action.shape(0) < 4) throw std::invalid_argument("action: needs dx, dy, dz, djoint");
        if (act.lower.size() != a.dof) throw std::invalid_argument("PositionJointAction is for another arm");
        const double av[4] = {action(0), action(1), action(2), action(3)};
        VecN q, v, acc;
        plan_position_joint(a, d, act, to_vec(q_ref, "q_ref", a.dof), av, q, v, acc);
        return nb::make_tuple(to_numpy(q), to_numpy(v), to_numpy(acc));
      }, "model"_a, "data"_a, "action"_a, "q_ref"_a, "arm_action"_a,
      "The joint trapezoid (q, v, a) one 4-DOF Cartesian action maps to, without commanding it.");
  m.def("command_position_joint", [](Controller& c, const ArmModel& a, ArmData& d, const PositionJointAction& act,
                                     const Arr1& q_ref, const Arr1& action) -> nb::object {
        if (action.shape(0) < 4) throw std::invalid_argument("action: needs dx, dy, dz, djoint");
        if (act.lower.size() != a.dof) throw std::invalid_argument("PositionJointAction is for another arm");
        const double av[4] = {action(0), action(1), action(2), action(3)};
        const Status s = command_position_joint(c, a, d, act, to_vec(q_ref, "q_ref", a.dof), av);
        if (s.ok) return nb::none();
        return nb::str(s.message);
      }, "controller"_a, "model"_a, "data"_a, "action"_a, "q_ref"_a, "arm_action"_a,
      "Map one 4-DOF Cartesian action to a joint trapezoid and command it; returns None or the refusal.");
  m.def("ik_position_joint", [](const ArmModel& a, ArmData& d, const Arr1& q0, const Arr1& target, int joint,
                                double value, int iterations, double damping, double secondary_damping,
                                const Arr1& lower, const Arr1& upper) {
        if (joint < 0 || joint >= a.dof) throw std::invalid_argument("joint out of range");
        if (iterations < 0) throw std::invalid_argument("iterations must be >= 0");
        IkConfig cfg{damping, secondary_damping};
        VecN q;
        const double err = ik_position_joint(a, d, to_vec(q0, "q0", a.dof), to_vec3(target, "target"), joint, value,
                                             iterations, cfg, to_vec(lower, "lower", a.dof),
                                             to_vec(upper, "upper", a.dof), q);
        return nb::make_tuple(to_numpy(q), err);
      }, "model"_a, "data"_a, "q0"_a, "target"_a, "joint"_a, "value"_a, "iterations"_a, "damping"_a,
      "secondary_damping"_a, "lower"_a, "upper"_a,
      "DLS IK (eq. 2.12): tool position first, joint `joint` to `value` in the null space; returns (q, error m).");

  nb::class_<EstimatorConfig>(m, "EstimatorConfig")
      .def(nb::init<>())
      .def_rw("kind", &EstimatorConfig::kind)
      .def_rw("window", &EstimatorConfig::window)
      .def_rw("alpha", &EstimatorConfig::alpha)
      .def_rw("jerk_std", &EstimatorConfig::jerk_std)
      .def_prop_rw("meas_std", [](const EstimatorConfig& c) { return to_numpy(c.meas_std); },
                   [](EstimatorConfig& c, const Arr1& v) { c.meas_std = to_vec(v, "meas_std"); });

  nb::class_<VelocityEstimator>(m, "VelocityEstimator", "Velocity from encoder positions (thesis §2.1.4).")
      .def(nb::init<int, double, const EstimatorConfig&>(), "dof"_a, "dt"_a, "config"_a)
      .def("reset", [](VelocityEstimator& e, const Arr1& q) { e.reset(to_vec(q, "q")); })
      .def("update", [](VelocityEstimator& e, const Arr1& q) { return to_numpy(e.update(to_vec(q, "q"))); })
      .def("update_after", [](VelocityEstimator& e, const Arr1& q, double dt_s) {
        return to_numpy(e.update(to_vec(q, "q"), dt_s));
      }, "q"_a, "dt_s"_a, "A sample dt_s (s) after the last; outside [dt, 25 dt] the last estimate is kept.");

  nb::class_<SCurve>(m, "SCurve", "A rest-to-rest move with bounded jerk (double-S; j_max = inf: App. A.2).")
      .def(nb::init<double, double, double, double, double>(), "x0"_a, "xf"_a, "v_max"_a, "a_max"_a, "j_max"_a)
      .def("at", [](const SCurve& s, double t) {
        const auto p = s.at(t);
        return nb::make_tuple(p.x, p.v, p.a, p.j);
      }, "t"_a, "(position, velocity, acceleration, jerk) at time t")
      .def_prop_ro("duration", &SCurve::duration)
      .def_prop_ro("accel_time", &SCurve::accel_time)
      .def_prop_ro("jerk_time", &SCurve::jerk_time)
      .def_prop_ro("cruise_time", &SCurve::cruise_time)
      .def_prop_ro("peak_velocity", &SCurve::peak_velocity)
      .def_prop_ro("peak_acceleration", &SCurve::peak_acceleration);

  nb::class_<JointTrajectory>(m, "JointTrajectory", "Synchronised joint S-curves through via points.")
      .def("__init__", [](JointTrajectory* self, const Arr1& q0, const Arr2& targets, const Arr1& v, const Arr1& a,
                          std::optional<Arr1> jerk, bool blend) {
        new (self) JointTrajectory();
        const int n = q0.shape(0);
        const std::vector<VecN> tg = to_rows(targets, n);
        const VecN jm = jerk ? to_vec(*jerk, "j", n) : VecN(VecN::Constant(n, HUGE_VAL));
        self->start(to_vec(q0, "q0"), tg.data(), int(tg.size()), to_vec(v, "v", n), to_vec(a, "a", n), jm, blend);
      }, "q0"_a, "targets"_a, "v_max"_a, "a_max"_a, "j_max"_a = nb::none(), "blend"_a = true)
      .def("extend", [](JointTrajectory& tr, double t, const Arr2& targets, const Arr1& v, const Arr1& a,
                        std::optional<Arr1> jerk, bool blend, std::optional<Arr1> a_cap) {
        const int n = tr.dof();
        if (n == 0) throw std::invalid_argument("extend: the trajectory was never started");
        if (!std::isfinite(t) || t < 0) throw std::invalid_argument("extend: t must be finite and >= 0");
        const VecN vm = to_vec(v, "v", n), am = to_vec(a, "a", n);
        if (!((vm.array() > 0).all() && (am.array() > 0).all() && vm.allFinite() && am.allFinite()))
          throw std::invalid_argument("extend: v and a must be finite and > 0");
        if (targets.shape(0) > 0 && int(targets.shape(1)) != n)
          throw std::invalid_argument("extend: targets need one column per joint");
        const std::vector<VecN> tg = to_rows(targets, n);
        const VecN jm = jerk ? to_vec(*jerk, "j", n) : VecN(VecN::Constant(n, HUGE_VAL));
        const VecN cap = a_cap ? to_vec(*a_cap, "a_cap", n) : VecN(VecN::Constant(n, HUGE_VAL));
        if (!tr.extend(t, tg.data(), int(tg.size()), vm, am, jm, blend, cap))
          throw std::invalid_argument("extend: more than 16 targets, or than 18 segments with the running ones");
      }, "t"_a, "targets"_a, "v_max"_a, "a_max"_a, "j_max"_a = nb::none(), "blend"_a = true, "a_cap"_a = nb::none(),
         "Continue at time t (s) through more targets, re-timed so that t becomes 0 (see trajectory.hpp).")
      .def("sample", [](const JointTrajectory& tr, double t) {
        VecN q, qd, qdd;
        tr.sample(t, q, qd, qdd);
        return nb::make_tuple(to_numpy(q), to_numpy(qd), to_numpy(qdd));
      })
      .def_prop_ro("duration", &JointTrajectory::duration);

  nb::class_<LinkCapsule>(m, "LinkCapsule",
                          "A capsule fixed to one URDF link: the segment a-b (m, in the link's frame) swept by a "
                          "sphere of `radius` (m); `hand`: part of the hand, which may reach a grasp target.")
      .def("__init__", [](LinkCapsule* c, const std::string& link, const Arr1& a, const Arr1& b, double radius,
                          bool hand) { new (c) LinkCapsule{link, to_vec3(a, "a"), to_vec3(b, "b"), radius, hand}; },
           "link"_a, "a"_a, "b"_a, "radius"_a, "hand"_a = false)
      .def_ro("link", &LinkCapsule::link)
      .def_prop_ro("a", [](const LinkCapsule& c) { return to_numpy(c.a); })
      .def_prop_ro("b", [](const LinkCapsule& c) { return to_numpy(c.b); })
      .def_ro("radius", &LinkCapsule::radius)
      .def_ro("hand", &LinkCapsule::hand);

  nb::class_<Obstacle>(m, "Obstacle",
                       "An oriented box in the base frame: centre (m), half extents (m), rotation (3x3, the box's "
                       "axes as columns); `grasp_target`: the hand may reach it, the arm may not.")
      .def("__init__", [](Obstacle* o, const std::string& name, const Arr1& center, const Arr1& half,
                          std::optional<Arr2> rotation, bool grasp_target) {
        Mat3 R = Mat3::Identity();
        if (rotation) {
          if (rotation->shape(0) != 3 || rotation->shape(1) != 3) throw std::invalid_argument("rotation: expected 3x3");
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) R(i, j) = (*rotation)(i, j);
        }
        new (o) Obstacle{name, to_vec3(center, "center"), R, to_vec3(half, "half"), grasp_target};
      }, "name"_a, "center"_a, "half"_a, "rotation"_a = nb::none(), "grasp_target"_a = false)
      .def_ro("name", &Obstacle::name)
      .def_prop_ro("center", [](const Obstacle& o) { return to_numpy(o.center); })
      .def_prop_ro("half", [](const Obstacle& o) { return to_numpy(o.half); })
      .def_prop_ro("rotation", [](const Obstacle& o) { return to_numpy(o.rotation); })
      .def_ro("grasp_target", &Obstacle::grasp_target);

  m.def("capsule_box_distance", [](const Arr1& a, const Arr1& b, double radius, const Obstacle& box) {
    return capsule_box_distance(to_vec3(a, "a"), to_vec3(b, "b"), radius, box);
  }, "a"_a, "b"_a, "radius"_a, "box"_a, "Signed distance (m) between a capsule (base frame) and an oriented box.");

  nb::class_<ControllerConfig>(m, "ControllerConfig")
      .def(nb::init<>())
      .def_rw("dt", &ControllerConfig::dt)
      .def_rw("law", &ControllerConfig::law)
#define VEC_FIELD(name)                                                                     \
  .def_prop_rw(#name, [](const ControllerConfig& c) { return to_numpy(c.name); },           \
               [](ControllerConfig& c, const Arr1& v) { c.name = to_vec(v, #name); })
      VEC_FIELD(kp) VEC_FIELD(ki) VEC_FIELD(kd) VEC_FIELD(pid_limit) VEC_FIELD(integral_limit)
      VEC_FIELD(kp_acc) VEC_FIELD(ki_acc) VEC_FIELD(kd_acc) VEC_FIELD(fc) VEC_FIELD(fv)
      VEC_FIELD(kp_max) VEC_FIELD(ki_max) VEC_FIELD(kd_max) VEC_FIELD(a_max) VEC_FIELD(j_max) VEC_FIELD(tau_rate_max)
#undef VEC_FIELD
      .def_rw("tool_v_max", &ControllerConfig::tool_v_max)
      .def_rw("tool_a_max", &ControllerConfig::tool_a_max)
      .def_rw("tool_w_max", &ControllerConfig::tool_w_max)
      .def_rw("tool_alpha_max", &ControllerConfig::tool_alpha_max)
      .def_rw("tool_j_max", &ControllerConfig::tool_j_max)
      .def_rw("tool_rot_j_max", &ControllerConfig::tool_rot_j_max)
      .def_rw("speed_governor_s", &ControllerConfig::speed_governor_s)
      .def_prop_rw("imp_kp", [](const ControllerConfig& c) { return to_numpy(c.imp_kp); },
                   [](ControllerConfig& c, const Arr1& v) { for (int i = 0; i < 6; ++i) c.imp_kp[i] = v(i); })
      .def_prop_rw("imp_kd", [](const ControllerConfig& c) { return to_numpy(c.imp_kd); },
                   [](ControllerConfig& c, const Arr1& v) { for (int i = 0; i < 6; ++i) c.imp_kd[i] = v(i); })
      .def_rw("imp_joint_damping", &ControllerConfig::imp_joint_damping)
      .def_rw("gravity_comp", &ControllerConfig::gravity_comp)
      .def_rw("friction_comp", &ControllerConfig::friction_comp)
      .def_rw("coriolis_comp", &ControllerConfig::coriolis_comp)
      .def_rw("inertia_ff", &ControllerConfig::inertia_ff)
      .def_rw("friction_on_desired", &ControllerConfig::friction_on_desired)
      .def_rw("friction_dead_zone", &ControllerConfig::friction_dead_zone)
      .def_rw("friction_blend", &ControllerConfig::friction_blend)
      .def_rw("estimator", &ControllerConfig::estimator)
      .def_rw("dls_lambda", &ControllerConfig::dls_lambda)
      .def_rw("dls_threshold", &ControllerConfig::dls_threshold)
      .def_rw("clik_gain", &ControllerConfig::clik_gain)
      .def_rw("vl1", &ControllerConfig::vl1)
      .def_rw("vl2", &ControllerConfig::vl2)
      .def_rw("joint_speed_factor", &ControllerConfig::joint_speed_factor)
      .def_rw("speed_fault_ticks", &ControllerConfig::speed_fault_ticks)
      .def_rw("encoder_jump_factor", &ControllerConfig::encoder_jump_factor)
      .def_rw("limit_margin", &ControllerConfig::limit_margin)
      .def_rw("tracking_tolerance", &ControllerConfig::tracking_tolerance)
      .def_rw("table_guard", &ControllerConfig::table_guard)
      .def_rw("table_z", &ControllerConfig::table_z)
      .def_rw("table_margin", &ControllerConfig::table_margin)
      .def_rw("capsules", &ControllerConfig::capsules, "The arm's and hand's envelopes (list of LinkCapsule).")
      .def_rw("obstacles", &ControllerConfig::obstacles, "Declared obstacles (list of Obstacle).")
      .def_rw("obstacle_margin", &ControllerConfig::obstacle_margin, "m: the clearance every motion keeps.");

  nb::class_<Controller>(m, "Controller", "State in, torques out, one tick at a time (thesis ch. 2).")
      .def(nb::init<const ArmModel&, const ControllerConfig&>(), "model"_a, "config"_a, nb::keep_alive<1, 2>())
      .def("tick", [](Controller& c, const Arr1& q) { return to_numpy(c.tick(to_vec(q, "q", c.model().dof))); },
           "q"_a, "One control tick: encoder positions (rad) -> joint torques (N·m).")
      .def("tick_after_gap", [](Controller& c, const Arr1& q, double elapsed_s) {
        return to_numpy(c.tick_after_gap(to_vec(q, "q", c.model().dof), elapsed_s));
      }, "q"_a, "elapsed_s"_a = 0.0, "A tick after missed ticks: the velocity is differenced over elapsed_s (s since "
         "the last accepted sample); 0 (unknown) keeps the last estimate.")
      .def("reset", [](Controller& c, const Arr1& q) { c.reset(to_vec(q, "q", c.model().dof)); }, "q"_a)
      .def("implausible_joint", [](const Controller& c, const Arr1& q, double elapsed_s) {
        return c.implausible_joint(to_vec(q, "q", c.model().dof), elapsed_s);
      }, "q"_a, "elapsed_s"_a, "The first joint (0-based) q moved implausibly far since the last accepted "
         "measurement over elapsed_s, or -1.")
      .def("move_joints", [](Controller& c, const Arr2& targets, const Arr1& v, const Arr1& a, bool blend) {
        const int n = c.model().dof;
        // refused here, as in the controller: the arm comes to rest
        auto refuse = [&](const char* why) { c.stop(); throw CommandRefused(why); };
        if (targets.shape(1) != size_t(n)) refuse("joint move: targets must be k × dof");
        const std::vector<VecN> tg = to_rows(targets, n);
        if (v.shape(0) != size_t(n) || a.shape(0) != size_t(n)) refuse("joint move: v and a need one entry per joint");
        check(c.move_joints(tg.data(), int(tg.size()), to_vec(v, "v"), to_vec(a, "a"), blend));
      }, "targets"_a, "v_max"_a, "a_max"_a, "blend"_a = true,
      "Joint move through the rows of `targets` (rad); v (rad/s), a (rad/s²) per joint; an S-curve at the config's j_max.")
      .def("move_cartesian", [](Controller& c, const Arr1& p, const Arr1& w, int axis, double vl, double al,
                                double vr, double ar) {
        check(c.move_cartesian(to_vec3(p, "position"), to_vec3(w, "axis_angle"), axis, vl, al, vr, ar));
      }, "position"_a, "axis_angle"_a, "axis"_a, "v_lin"_a, "a_lin"_a, "v_rot"_a, "a_rot"_a,
      "Straight-line Cartesian move (§2.3.3); axis 0/1/2 = controlled x/y/z, -1 = all (6+ joints).")
      .def("move_impedance", [](Controller& c, const Arr1& p, const Arr1& w, double vl, double al, double vr,
                                double ar) {
        check(c.move_impedance(to_vec3(p, "position"), to_vec3(w, "axis_angle"), vl, al, vr, ar));
      }, "position"_a, "axis_angle"_a, "v_lin"_a, "a_lin"_a, "v_rot"_a, "a_rot"_a)
      .def("hold", [](Controller& c) { check(c.hold()); }, "Come to rest (stop()), then hold.")
      .def("stop", &Controller::stop,
           "Bring the arm to rest along its path (a planned move) or from its measured state (a stream), then hold; "
           "what every refused command does.")
      .def_prop_ro("stopping", &Controller::stopping, "True while a stop's deceleration ramp runs.")
      .def("gravity_mode", [](Controller& c) { check(c.gravity_mode()); })
      .def("set_torque", [](Controller& c, const Arr1& t) { check(c.set_torque(to_vec(t, "tau"))); })
      .def("set_joint_impedance", [](Controller& c, const Arr1& q0, const Arr1& K, const Arr1& D) {
        const int n = c.model().dof;
        check(c.set_joint_impedance(to_vec(q0, "q0", n), to_vec(K, "K", n), to_vec(D, "D", n)));
      }, "q0"_a, "K"_a, "D"_a,
      "Joint impedance (UDP mode 2): tau = G(q) + K (q0 - q) - D qdot; q0 rad, K N·m/rad, D N·m·s/rad.")
      .def("set_gains", [](Controller& c, const Arr1& kp, const Arr1& ki, const Arr1& kd) {
        const int n = c.model().dof;
        check(c.set_gains(to_vec(kp, "kp", n), to_vec(ki, "ki", n), to_vec(kd, "kd", n)));
      }, "kp"_a, "ki"_a, "kd"_a, "Joint PID gains (eq. 2.24) from the next tick; within kp_max/ki_max/kd_max.")
      .def_prop_ro("gains", [](const Controller& c) {
        const auto& g = c.config();
        return nb::make_tuple(to_numpy(g.kp), to_numpy(g.ki), to_numpy(g.kd));
      }, "The joint PID gains in effect (kp, ki, kd).")
      .def("set_law", [](Controller& c, ControlLaw law) { check(c.set_law(law)); })
      .def("clear_faults", &Controller::clear_faults)
      .def("set_obstacles", [](Controller& c, const std::vector<Obstacle>& obs) { check(c.set_obstacles(obs)); },
           "obstacles"_a, "Replace the declared obstacles; refused unless the arm holds at rest.")
      .def_prop_ro("obstacles", [](const Controller& c) { return c.config().obstacles; })
      .def("clearance", [](Controller& c, const Arr1& q) { return c.clearance(to_vec(q, "q", c.model().dof)); },
           "q"_a, "Smallest signed distance (m) from the arm's capsules to an obstacle or the table at q.")
      .def_prop_ro("obstacle_stops", &Controller::obstacle_stops, "Streams stopped at an obstacle's margin.")
      .def_prop_ro("last_reason", [](const Controller& c) { return std::string(c.last_reason()); },
                   "The reason of the last refusal or obstacle stop.")
      .def_prop_ro("last_fault", [](const Controller& c) { return std::string(c.last_fault()); },
                   "Why the last fault latched (empty when none is latched since clear_faults).")
      .def_prop_ro("mode", &Controller::mode)
      .def_prop_ro("faults", &Controller::faults)
      .def_prop_ro("trajectory_done", &Controller::trajectory_done)
      .def_prop_ro("rest_target", [](const Controller& c) { return to_numpy(c.rest_target()); },
                   "The joint angles (rad) the reference comes to rest at if no other command comes (a joint "
                   "move's last target, a hold's rest point; else this tick's reference).")
      .def_prop_ro("output", [](const Controller& c) {
        const TickOutput& o = c.output();
        nb::dict d;
        d["block"] = o.block;
        d["t"] = o.t;
        d["mode"] = o.mode;
        d["q"] = to_numpy(o.q);
        d["qd"] = to_numpy(o.qd);
        d["q_des"] = to_numpy(o.q_des);
        d["qd_des"] = to_numpy(o.qd_des);
        d["qdd_des"] = to_numpy(o.qdd_des);
        d["tau"] = to_numpy(o.tau);
        d["w_des"] = to_numpy(o.w_des);
        d["wd_des"] = to_numpy(o.wd_des);
        d["faults"] = o.faults;
        d["warnings"] = o.warnings;
        return d;
      });

  // wamd's C++ wire parsers, for tests and fuzzing (atheris) from Python.
  m.def("wire_parse_arm_command", [](nb::bytes b) {
        wire::ArmCommand c;
        const auto e = wire::parse_arm_command(reinterpret_cast<const uint8_t*>(b.c_str()), b.size(), c);
        if (e != wire::CommandError::kOk) throw std::invalid_argument(wire::to_string(e));
        std::vector<double> pos(c.pos.begin(), c.pos.end()), acc(c.acc.begin(), c.acc.end()),
            vel(c.vel.begin(), c.vel.end());
        return nb::make_tuple(c.mode, c.mask, pos, acc, vel);
      }, "data"_a, "Parse a 104-byte arm command as wamd does; ValueError naming the defect.");
  m.def("wire_parse_param_request", [](nb::bytes b) {
        wire::ParamRequest r;
        const auto e = wire::parse_param_request(reinterpret_cast<const uint8_t*>(b.c_str()), b.size(), r);
        if (e != wire::ParamError::kOk) throw std::invalid_argument(wire::to_string(e));
        std::vector<double> kp(r.kp.begin(), r.kp.begin() + r.dof), ki(r.ki.begin(), r.ki.begin() + r.dof),
            kd(r.kd.begin(), r.kd.begin() + r.dof);
        return nb::make_tuple(r.kind, r.dof, r.seq, r.arg, kp, ki, kd);
      }, "data"_a, "Parse a 184-byte parameter request as wamd does: (kind, dof, seq, arg, kp, ki, kd); "
      "ValueError naming the defect.");
  m.def("wire_encode_param_reply", [](int kind, uint32_t seq, bool accepted, uint32_t block, std::vector<double> kp,
                                      std::vector<double> ki, std::vector<double> kd, const std::string& reason) {
        wire::ParamReply r;
        if (kp.size() < 1 || kp.size() > 7 || ki.size() != kp.size() || kd.size() != kp.size())
          throw std::invalid_argument("gains: 1..7 entries each, the same count");
        r.kind = kind;
        r.dof = int(kp.size());
        r.seq = seq;
        r.accepted = accepted;
        r.block = block;
        for (size_t i = 0; i < kp.size(); ++i) {
          r.kp[i] = kp[i];
          r.ki[i] = ki[i];
          r.kd[i] = kd[i];
        }
        r.reason = reason.c_str();
        uint8_t out[wire::kParamReplySize];
        wire::encode_param_reply(r, out);
        return nb::bytes(reinterpret_cast<const char*>(out), sizeof out);
      }, "kind"_a, "seq"_a, "accepted"_a, "block"_a, "kp"_a, "ki"_a, "kd"_a, "reason"_a,
      "The 232-byte parameter reply wamd sends.");
  m.def("wire_parse_hand_command", [](nb::bytes b) {
        return wire::parse_hand_command(reinterpret_cast<const uint8_t*>(b.c_str()), b.size());
      }, "data"_a, "Length of a valid 32-byte hand command, or -1.");
  m.def("wire_decode_cannelloni", [](nb::bytes b) {
        wire::CanFrame frames[wire::kCannelloniMaxFrames];
        const int n = wire::decode_cannelloni(reinterpret_cast<const uint8_t*>(b.c_str()), b.size(), frames,
                                              int(wire::kCannelloniMaxFrames));
        if (n < 0) throw std::invalid_argument("malformed cannelloni datagram");
        nb::list out;
        for (int i = 0; i < n; ++i)
          out.append(nb::make_tuple(frames[i].id, nb::bytes(reinterpret_cast<const char*>(frames[i].data.data()),
                                                            frames[i].len)));
        return out;
      }, "data"_a, "Frames (id, data) of a cannelloni datagram as wamd decodes it; ValueError when malformed.");
  m.def("wire_decode_can", [](uint32_t id, nb::bytes b) {
        wire::CanFrame f;
        f.id = id;
        f.len = uint8_t(std::min<size_t>(b.size(), 8));
        std::memcpy(f.data.data(), b.c_str(), f.len);
        int prop = 0;
        int32_t value = 0, counts = 0;
        const bool is_prop = wire::decode_property(f, prop, value);
        const bool is_pos = wire::decode_packed_position(f, counts);
        return nb::make_tuple(is_prop, prop, value, is_pos, counts);
      }, "can_id"_a, "data"_a, "Property-reply and packed-position decoding of one CAN frame as wamd does it.");
  m.def("wire_encode_torques", [](int torq, std::vector<int32_t> v) {
        const auto f = wire::encode_packed_torques(wire::host_to_group(wire::kGroupTorqueLower), torq, v.data(),
                                                   int(std::min<size_t>(v.size(), 4)));
        return nb::bytes(reinterpret_cast<const char*>(f.data.data()), f.len);
      }, "torq_property"_a, "values"_a);
  m.def("wire_puck_numbers", [] {
        nb::dict d;
        d["HOST"] = wire::kNodeHost, d["SAFETY_MODULE"] = wire::kNodeSafety;
        d["ALL_MOTORS"] = int(wire::kGroupAllMotors), d["TORQUE_LOWER"] = int(wire::kGroupTorqueLower);
        d["TORQUE_UPPER"] = int(wire::kGroupTorqueUpper), d["POSITION_REPLY"] = int(wire::kGroupPositionReply);
        d["WAM"] = int(wire::kGroupWam), d["HAND"] = int(wire::kGroupHand);
        d["PROPERTY_REPLY"] = int(wire::kGroupPropertyReply);
        d["STATUS_RESET"] = wire::kStatReset, d["STATUS_READY"] = wire::kStatReady;
        d["SAFETY_ESTOP"] = wire::kSafetyEstop, d["SAFETY_IDLE"] = wire::kSafetyIdle;
        d["SAFETY_ACTIVE"] = wire::kSafetyActive;
        d["PUCK_IDLE"] = wire::kPuckModeIdle, d["PUCK_TORQUE"] = wire::kPuckModeTorque;
        d["MAX_PUCK_TORQUE"] = wire::kMaxPuckTorque;
        return d;
      }, "The puck protocol's node, group, STAT and MODE numbers as wire.hpp defines them (for the test that "
         "checks them against wam_bridge.can_protocol).");
  nb::class_<MocapCamera>(m, "MocapCamera", "T_base^camera, true and calibrated (§3.2.3), and the eq. 3.18 match radius.")
      .def("__init__", [](MocapCamera* c, const Arr2& T_true, const Arr2& T_est, double match_radius) {
        new (c) MocapCamera();
        c->R_true = mat3_of(T_true, "T_true");
        c->R_est = mat3_of(T_est, "T_est");
        for (int i = 0; i < 3; ++i) c->t_true[i] = T_true(i, 3), c->t_est[i] = T_est(i, 3);
        if (!(match_radius > 0)) throw std::invalid_argument("match_radius must be > 0");
        c->match_radius = match_radius;
      }, "T_true"_a, "T_est"_a, "match_radius"_a);
  nb::class_<MocapHeld>(m, "MocapHeld", "The pose a trackable holds between fits (§3.4.2).")
      .def(nb::init<>())
      .def_rw("valid", &MocapHeld::valid)
      .def("set", [](MocapHeld& h, const Arr1& p, const Arr1& q) {
        h.p = to_vec3(p, "position");
        if (q.shape(0) != 4) throw std::invalid_argument("quaternion: expected 4 entries (x, y, z, w)");
        h.q = Vec4(q(0), q(1), q(2), q(3));
        h.valid = true;
      }, "position"_a, "quaternion"_a)
      .def_prop_ro("position", [](const MocapHeld& h) { return to_numpy(h.p); })
      .def_prop_ro("quaternion", [](const MocapHeld& h) { return to_numpy(h.q); });
  m.def("mocap_observe", [](const MocapCamera& cam, MocapHeld& held, const Arr2& base, const ArrA& pose,
                            std::optional<ArrA> noise, std::optional<ArrA> u_marker, double marker_dropout,
                            std::optional<ArrB> frame_ok) {
        const int k = int(base.shape(0));
        if (base.shape(1) != 3 || k < 3 || k > kMocapMaxMarkers)
          throw std::invalid_argument("base: expected (k, 3) marker positions, 3 <= k <= " +
                                      std::to_string(kMocapMaxMarkers));
        if (pose.size() % 12) throw std::invalid_argument("pose: expected (F, 12) rows of position + R");
        const int F = int(pose.size() / 12);
        MocapInput in;
        in.frames = F;
        in.markers = k;
        in.base = base.data();
        in.pose = pose.data();
        if (noise) check_size(*noise, size_t(F) * k * 3, "noise"), in.noise = noise->data();
        if (u_marker) check_size(*u_marker, size_t(F) * k, "u_marker"), in.u_marker = u_marker->data();
        in.marker_dropout = marker_dropout;
        std::vector<uint8_t> ok;
        if (frame_ok) {
          if (int(frame_ok->shape(0)) != F) throw std::invalid_argument("frame_ok: expected one flag per frame");
          ok.assign(frame_ok->data(), frame_ok->data() + F);
          in.frame_ok = ok.data();
        }
        auto raw = owned<double>({size_t(F), size_t(k), 3}), pos = owned<double>({size_t(F), 3}),
             quat = owned<double>({size_t(F), 4}), expected = owned<double>({size_t(F), size_t(k), 3}),
             actual = owned<double>({size_t(F), size_t(k), 3}), dist = owned<double>({size_t(F), size_t(k)}),
             fit_error = owned<double>({size_t(F), size_t(k)});
        auto fit = owned<bool>({size_t(F)});
        std::vector<uint8_t> fit8(static_cast<size_t>(F), 0);
        MocapOutput out{raw.data(), fit8.data(), pos.data(), quat.data(), expected.data(), actual.data(), dist.data(),
                        fit_error.data()};
        mocap_observe(cam, in, held, out);
        for (int f = 0; f < F; ++f) fit.data()[f] = fit8[f] != 0;
        auto wxyz = owned<double>({size_t(F), 4});  // the database's order (B.3 tqtr)
        for (int f = 0; f < F; ++f) {
          const double* q = quat.data() + 4 * f;
          double* o = wxyz.data() + 4 * f;
          o[0] = q[3], o[1] = q[0], o[2] = q[1], o[3] = q[2];
        }
        nb::dict d;
        d["quaternion_wxyz"] = wxyz;
        d["raw"] = raw;
        d["fit"] = fit;
        d["position"] = pos;
        d["quaternion"] = quat;
        d["expected"] = expected;
        d["actual"] = actual;
        d["dist"] = dist;
        d["fit_error"] = fit_error;
        return d;
      }, "camera"_a, "held"_a, "base"_a, "pose"_a, "noise"_a.none(), "u_marker"_a.none(), "marker_dropout"_a,
      "frame_ok"_a.none(),
      "Simulated motion capture of one trackable over F frames (see mocap_sim.hpp): raw markers, fit flags, "
      "held pose (x y z w), expected/actual markers and eq. 3.18 errors. Random draws come from the caller.");
  m.def("horn_fit", [](const Arr2& base, const Arr2& seen, const Arr1& weight) {
        const int k = int(base.shape(0));
        if (base.shape(1) != 3 || seen.shape(0) != base.shape(0) || seen.shape(1) != 3 || int(weight.shape(0)) != k)
          throw std::invalid_argument("horn_fit: base (k, 3), seen (k, 3), weight (k,)");
        Vec4 q;
        Vec3 p;
        if (!horn_fit(base.data(), seen.data(), weight.data(), k, q, p))
          throw std::invalid_argument("horn_fit: needs at least three weighted markers");
        return nb::make_tuple(to_numpy(q), to_numpy(p));
      }, "base"_a, "seen"_a, "weight"_a, "Rigid fit seen ≈ R base + p (Horn 1987); returns (q x y z w, p).");
}
