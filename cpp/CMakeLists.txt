# The layers, each its own target:
#   amsmc_base      header-only, no dependency: the sensor sample, a process's instance id,
#                   how a number is written in a message
#   amsmc_settings  what every process's file and set-up share: the schema engine and its
#                   ConfigError (toml++), the LCM and real-time settings with their keys, the
#                   shared key file, the real-time set-up; no law, no estimator, no Eigen
#   amsmc_core      control core: Eigen only, no LCM, no clock
#   amsmc_config    the controller's file -> core parameter structs, from its schema
#   amsmc_loop      ControlLoop (timing, watchdog, state machine, statistics)
#   amsmc_message_auth, amsmc_messages  the messages' signing; the channels and sensor_t,
#                   which the driver and the controller both speak
#   amsmc_bridge    the controller's LCM <-> plain structs, and its subscriptions
#   amsmc_hwio      the driver: its file, HwioLoop, the Modbus/TCP backend (no core)
add_library(amsmc_base INTERFACE)
target_include_directories(amsmc_base INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/base/include)

# SHA-256 of the effective configuration: OpenSSL's libcrypto (Debian's libssl-dev).
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
add_library(amsmc_settings settings/src/schema.cpp settings/src/lcm_key.cpp settings/src/realtime.cpp)
target_include_directories(amsmc_settings PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/settings/include)
target_link_libraries(amsmc_settings PUBLIC amsmc_base tomlplusplus::tomlplusplus PRIVATE OpenSSL::Crypto amsmc_warnings)

add_library(amsmc_core
  core/src/pneumatic_control_model.cpp
  core/src/septic_hermite_trajectory.cpp
  core/src/trajectory_queue.cpp)
target_include_directories(amsmc_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/core/include)
target_link_libraries(amsmc_core PUBLIC amsmc_base Eigen3::Eigen PRIVATE amsmc_warnings)

add_library(amsmc_config config/src/controller_config.cpp config/src/controller_schema.cpp
            config/src/live_config.cpp config/src/parameter_keys.cpp config/src/siso_law_config.cpp)
target_include_directories(amsmc_config PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/config/include)
target_link_libraries(amsmc_config PUBLIC amsmc_core amsmc_settings PRIVATE amsmc_warnings)

add_library(amsmc_loop loop/src/control_loop.cpp)
target_include_directories(amsmc_loop PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/loop/include)
target_link_libraries(amsmc_loop PUBLIC amsmc_config PRIVATE amsmc_warnings)

# The loop's libraries go into the executables and into the Python module
# (amsmc_loop) alike, so they are position-independent: one build of the loop
# for both (the executables themselves stay non-PIE).
set_target_properties(amsmc_settings amsmc_core amsmc_config amsmc_loop PROPERTIES POSITION_INDEPENDENT_CODE ON)

# The messages' HMAC-SHA-256: libsodium (Debian's libsodium-dev). A library of its own,
# position-independent, so that the bench's Python module (amsmc_auth) signs with it too.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBSODIUM REQUIRED IMPORTED_TARGET libsodium)
add_library(amsmc_message_auth bridge/src/message_auth.cpp)
target_include_directories(amsmc_message_auth PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/bridge/include)
target_link_libraries(amsmc_message_auth PUBLIC amsmc_settings lcm PRIVATE PkgConfig::LIBSODIUM amsmc_warnings)
set_target_properties(amsmc_message_auth PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_library(amsmc_messages bridge/src/channels.cpp)
target_include_directories(amsmc_messages PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/bridge/include)
target_link_libraries(amsmc_messages PUBLIC amsmc_base amsmc_message_auth amsmc_lcmtypes lcm PRIVATE amsmc_warnings)

add_library(amsmc_bridge bridge/src/lcm_bridge.cpp)
target_include_directories(amsmc_bridge PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/bridge/include)
target_link_libraries(amsmc_bridge PUBLIC amsmc_loop amsmc_messages amsmc_message_auth amsmc_lcmtypes lcm PRIVATE amsmc_warnings)

find_package(Threads REQUIRED)
add_executable(amsmc-controller apps/controller_main.cpp)
target_link_libraries(amsmc-controller PRIVATE amsmc_bridge Threads::Threads amsmc_warnings)

# The hardware I/O driver: Modbus/TCP (libmodbus) <-> LCM. It shares the settings and the
# messages with the controller, and nothing of the core, the controller's file or its loop.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBMODBUS REQUIRED IMPORTED_TARGET libmodbus)
add_library(amsmc_hwio hwio/src/hwio_config.cpp hwio/src/hwio_loop.cpp hwio/src/modbus_backend.cpp)
target_include_directories(amsmc_hwio PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/hwio/include)
target_link_libraries(amsmc_hwio PUBLIC amsmc_settings PRIVATE PkgConfig::LIBMODBUS amsmc_warnings)

add_executable(amsmc-hwio apps/hwio_main.cpp)
target_link_libraries(amsmc-hwio PRIVATE amsmc_hwio amsmc_messages amsmc_warnings)

# The bench's logger: lcm-logger's format with a deep subscription queue (see its header).
add_executable(amsmc-logger apps/logger_main.cpp)
target_link_libraries(amsmc-logger PRIVATE lcm amsmc_warnings)

add_executable(amsmc-offline apps/offline_closed_loop.cpp)
target_link_libraries(amsmc-offline PRIVATE amsmc_config amsmc_warnings)

find_package(benchmark REQUIRED)
add_executable(amsmc-bench-core bench/bench_control_step.cpp)
target_link_libraries(amsmc-bench-core PRIVATE amsmc_loop benchmark::benchmark amsmc_warnings)
target_compile_definitions(amsmc-bench-core PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

if(BUILD_TESTING)
  add_subdirectory(tests)
endif()

add_executable(amsmc-bench-loop bench/bench_loop.cpp)
target_link_libraries(amsmc-bench-loop PRIVATE amsmc_bridge Threads::Threads amsmc_warnings)
target_compile_definitions(amsmc-bench-loop PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# The loop layer bound into Python (nanobind, from the venv) for the in-process
# engine: build/python/amsmc_loop*.so, imported from the build tree as the
# generated lcmtypes are (pybench.campaign.inproc), so no installed copy can go stale.
option(AMSMC_PYTHON_BINDINGS "Build the amsmc_loop Python module (needs nanobind in Python3_EXECUTABLE's environment)" ON)
if(AMSMC_PYTHON_BINDINGS)
  find_package(Python3 3.9 COMPONENTS Interpreter Development.Module REQUIRED)
  execute_process(COMMAND ${Python3_EXECUTABLE} -m nanobind --cmake_dir
                  OUTPUT_VARIABLE AMSMC_NANOBIND_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _nb_result)
  if(NOT _nb_result EQUAL 0)
    message(FATAL_ERROR "nanobind is not installed for ${Python3_EXECUTABLE}: run `make venv` "
                        "(or configure with -DAMSMC_PYTHON_BINDINGS=OFF)")
  endif()
  set(Python_EXECUTABLE ${Python3_EXECUTABLE})
  find_package(Python 3.9 COMPONENTS Interpreter Development.Module REQUIRED)
  find_package(nanobind CONFIG REQUIRED PATHS ${AMSMC_NANOBIND_DIR} NO_DEFAULT_PATH)
  nanobind_add_module(amsmc_loop_python NB_STATIC python/loop_module.cpp)
  set_target_properties(amsmc_loop_python PROPERTIES OUTPUT_NAME amsmc_loop
                        LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
  # nanobind's own headers are not held to the project's warnings.
  target_include_directories(amsmc_loop_python SYSTEM PRIVATE ${AMSMC_NANOBIND_DIR}/../include)
  target_link_libraries(amsmc_loop_python PRIVATE amsmc_loop amsmc_warnings)
  # The bridge's message signing for the bench's signer (pybench.hil.auth): build/python/amsmc_auth*.so.
  nanobind_add_module(amsmc_auth_python NB_STATIC python/auth_module.cpp)
  set_target_properties(amsmc_auth_python PROPERTIES OUTPUT_NAME amsmc_auth
                        LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
  target_include_directories(amsmc_auth_python SYSTEM PRIVATE ${AMSMC_NANOBIND_DIR}/../include)
  target_link_libraries(amsmc_auth_python PRIVATE amsmc_message_auth amsmc_warnings)
  # The core's SISO laws of order 1..4 and a compiled closed loop for the smcsiso package:
  # build/python/_smcsiso*.so. A nanobind domain of its own: its ConfigError (the C++
  # amsmc::ConfigError, which amsmc_loop translates too) and its types stay its own, whichever
  # module a process imports first.
  nanobind_add_module(smcsiso_python NB_STATIC NB_DOMAIN smcsiso python/siso_module.cpp)
  set_target_properties(smcsiso_python PROPERTIES OUTPUT_NAME _smcsiso
                        LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
  target_include_directories(smcsiso_python SYSTEM PRIVATE ${AMSMC_NANOBIND_DIR}/../include)
  target_link_libraries(smcsiso_python PRIVATE amsmc_config amsmc_warnings)
endif()
