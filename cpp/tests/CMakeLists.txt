find_package(GTest REQUIRED)
include(GoogleTest)

set(AMSMC_CORE_TESTS
  test_hurwitz.cpp
  test_control_laws.cpp
  test_paper_amsmc.cpp
  test_projection.cpp
  test_trajectory.cpp
  test_trajectory_queue.cpp
  test_pneumatic_model.cpp
  test_differentiator.cpp
  test_inertia_estimator.cpp
  test_dead_time_estimator.cpp
  test_oscillation_backoff.cpp
  test_disturbance_observer.cpp
  test_msd_convergence.cpp
  test_robust_adaptation.cpp
  test_pneumatic_convergence.cpp
  test_config.cpp
  test_offline_closed_loop.cpp
  test_control_loop.cpp
  test_evicting_queue.cpp
  test_live_change.cpp)

add_executable(amsmc_core_tests ${AMSMC_CORE_TESTS})
target_link_libraries(amsmc_core_tests PRIVATE amsmc_loop GTest::gtest_main amsmc_warnings)
target_compile_definitions(amsmc_core_tests PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(amsmc_core_tests DISCOVERY_TIMEOUT 30)

# Its own binary: it replaces the global operator new to count allocations.
add_executable(amsmc_allocation_tests test_no_allocation.cpp)
target_link_libraries(amsmc_allocation_tests PRIVATE amsmc_loop GTest::gtest_main amsmc_warnings)
target_compile_definitions(amsmc_allocation_tests PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(amsmc_allocation_tests DISCOVERY_TIMEOUT 30)

# The SISO library's laws (siso_law_config.hpp); an allocator of its own, like the one above.
add_executable(amsmc_siso_tests test_siso_laws.cpp)
target_link_libraries(amsmc_siso_tests PRIVATE amsmc_config GTest::gtest_main amsmc_warnings)
target_compile_definitions(amsmc_siso_tests PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(amsmc_siso_tests DISCOVERY_TIMEOUT 30)

# The C++ half of the cross-language message test (tests/test_lcmtypes_roundtrip.py).
add_executable(amsmc-lcmtypes-roundtrip lcmtypes_roundtrip.cpp)
target_link_libraries(amsmc-lcmtypes-roundtrip PRIVATE amsmc_lcmtypes)

add_executable(amsmc_bridge_tests test_lcm_bridge.cpp test_own_message_filter.cpp)
target_link_libraries(amsmc_bridge_tests PRIVATE amsmc_bridge GTest::gtest_main amsmc_warnings)
gtest_discover_tests(amsmc_bridge_tests DISCOVERY_TIMEOUT 30)

add_executable(amsmc_hwio_tests test_hwio.cpp)
target_link_libraries(amsmc_hwio_tests PRIVATE amsmc_hwio GTest::gtest_main amsmc_warnings)
target_compile_definitions(amsmc_hwio_tests PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(amsmc_hwio_tests DISCOVERY_TIMEOUT 30)

# The schemas of the controller's and the driver's files against their loaders.
add_executable(amsmc_config_tests test_config_schema.cpp)
target_link_libraries(amsmc_config_tests PRIVATE amsmc_hwio amsmc_config GTest::gtest_main amsmc_warnings)
target_compile_definitions(amsmc_config_tests PRIVATE AMSMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(amsmc_config_tests DISCOVERY_TIMEOUT 30)

# Signed messages; its own binary: it counts OpenSSL's allocations and the global operator new's.
add_executable(amsmc_auth_tests test_message_auth.cpp)
target_link_libraries(amsmc_auth_tests PRIVATE amsmc_bridge OpenSSL::Crypto GTest::gtest_main amsmc_warnings)
gtest_discover_tests(amsmc_auth_tests DISCOVERY_TIMEOUT 30)
