# The compiled WAM controller core, its Python binding and its executables.
#
# Pinocchio (C++) comes from the `pin` wheel's cmeel prefix and MuJoCo's C API
# from the `mujoco` wheel; both are found through the Python that builds us,
# so the binding links exactly the libraries the runtime imports.
find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import cmeel, os; print(os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), 'cmeel.prefix'))"
  OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import mujoco, os; print(os.path.dirname(mujoco.__file__))"
  OUTPUT_VARIABLE MUJOCO_DIR OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import mujoco; print(mujoco.__version__)"
  OUTPUT_VARIABLE MUJOCO_VERSION OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)

list(APPEND CMAKE_PREFIX_PATH "${CMEEL_PREFIX}")
find_package(pinocchio REQUIRED)
find_package(nanobind CONFIG REQUIRED)
find_package(Threads REQUIRED)

# The wheel ships libmujoco.so.<version> and headers but no CMake config.
add_library(mujoco_wheel SHARED IMPORTED)
set_target_properties(mujoco_wheel PROPERTIES
  IMPORTED_LOCATION "${MUJOCO_DIR}/libmujoco.so.${MUJOCO_VERSION}"
  IMPORTED_NO_SONAME FALSE
  INTERFACE_INCLUDE_DIRECTORIES "${MUJOCO_DIR}/include")

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
# No -march=native: code linking libpinocchio_default.so built with AVX flags
# the library was not built with segfaults (Eigen alignment mismatch).

add_library(wamctl_core STATIC
  src/model.cpp
  src/model_urdf.cpp
  src/estimators.cpp
  src/trajectory.cpp
  src/controller.cpp
  src/clearance.cpp
  src/ik.cpp
  src/mocap_sim.cpp
  src/wire.cpp
  src/worker_pool.cpp)
target_include_directories(wamctl_core PUBLIC include)
target_link_libraries(wamctl_core PUBLIC pinocchio::pinocchio_default pinocchio::pinocchio_parsers Threads::Threads)
target_compile_options(wamctl_core PRIVATE -Wall -Wextra -O2)

# The simulated arm: the MuJoCo plant under the controller. Apart from the
# core, so that wamd and the core's binding load no simulator.
add_library(wamctl_sim STATIC src/sim_plant.cpp src/sim_step.cpp)
target_link_libraries(wamctl_sim PUBLIC wamctl_core mujoco_wheel)
target_compile_options(wamctl_sim PRIVATE -Wall -Wextra -O2)

nanobind_add_module(_wamctl NB_STATIC python/module.cpp)
target_link_libraries(_wamctl PRIVATE wamctl_core)
# Relative run paths: the absolute ones would point into pip's deleted build env.
set_target_properties(_wamctl PROPERTIES
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib"
  BUILD_WITH_INSTALL_RPATH OFF)
install(TARGETS _wamctl LIBRARY DESTINATION wamctl)

nanobind_add_module(_wamctl_sim NB_STATIC python/module_sim.cpp)
target_link_libraries(_wamctl_sim PRIVATE wamctl_sim)
set_target_properties(_wamctl_sim PROPERTIES
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib;$ORIGIN/../mujoco"
  BUILD_WITH_INSTALL_RPATH OFF)
install(TARGETS _wamctl_sim LIBRARY DESTINATION wamctl)

add_executable(wamctl-selftest tools/selftest.cpp)
target_link_libraries(wamctl-selftest PRIVATE wamctl_core)
set_target_properties(wamctl-selftest PROPERTIES INSTALL_RPATH "$ORIGIN/../../cmeel.prefix/lib")
install(TARGETS wamctl-selftest RUNTIME DESTINATION wamctl/bin)

add_executable(wamctl-bench tools/bench.cpp)
target_link_libraries(wamctl-bench PRIVATE wamctl_core)
set_target_properties(wamctl-bench PROPERTIES INSTALL_RPATH "$ORIGIN/../../cmeel.prefix/lib")
install(TARGETS wamctl-bench RUNTIME DESTINATION wamctl/bin)

# wamd: the real-time controller process (CAN to the pucks, UDP to clients).
add_executable(wamd wamd/main.cpp wamd/can_bus.cpp wamd/pucks.cpp wamd/auth.cpp)
target_link_libraries(wamd PRIVATE wamctl_core)
target_compile_options(wamd PRIVATE -Wall -Wextra -O2)
set_target_properties(wamd PROPERTIES INSTALL_RPATH "$ORIGIN/../../cmeel.prefix/lib")
install(TARGETS wamd RUNTIME DESTINATION wamctl/bin)

# wamemu: the compiled puck emulator (issue 15): the arm's pucks and safety
# module over the MuJoCo arm, on the same CAN transports as wamd.
add_executable(wamemu emulator/main.cpp emulator/service.cpp emulator/arm_emulator.cpp wamd/can_bus.cpp)
target_link_libraries(wamemu PRIVATE wamctl_core mujoco_wheel)
target_compile_options(wamemu PRIVATE -Wall -Wextra -O2)
set_target_properties(wamemu PROPERTIES INSTALL_RPATH "$ORIGIN/../../cmeel.prefix/lib;$ORIGIN/../../mujoco")
install(TARGETS wamemu RUNTIME DESTINATION wamctl/bin)

# The same emulator as a thread of the emulated lab's process, on its shared scene.
nanobind_add_module(_wamemu NB_STATIC python/module_emulator.cpp emulator/service.cpp emulator/arm_emulator.cpp
                    wamd/can_bus.cpp)
target_link_libraries(_wamemu PRIVATE wamctl_core mujoco_wheel)
target_compile_options(_wamemu PRIVATE -Wall -Wextra -O2)
set_target_properties(_wamemu PROPERTIES
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib;$ORIGIN/../mujoco"
  BUILD_WITH_INSTALL_RPATH OFF)
install(TARGETS _wamemu LIBRARY DESTINATION wamctl)
