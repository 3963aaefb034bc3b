cmake_minimum_required(VERSION 3.22)
project(amsmc VERSION 0.1.0 LANGUAGES C CXX)

if(CMAKE_SOURCE_DIR STREQUAL CMAKE_BINARY_DIR)
  message(FATAL_ERROR
    "In-source builds are refused: configure into a separate folder, e.g.\n"
    "  cmake -S . -B build   (or simply `make build`)\n"
    "and remove the CMakeCache.txt and CMakeFiles/ this attempt left here.")
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(CTest)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(tomlplusplus REQUIRED)
find_package(lcm 1.5.3 REQUIRED)
include(${LCM_USE_FILE})
find_package(Java 11 COMPONENTS Development)

# Warnings per target, never global flags.
add_library(amsmc_warnings INTERFACE)
target_compile_options(amsmc_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion)

add_subdirectory(lcmtypes)
add_subdirectory(cpp)

# cmake --install: binaries, example configs and systemd units where a user
# expects them (prefix/bin, prefix/share/amsmc/config, prefix/lib/systemd/system).
include(GNUInstallDirs)
set(AMSMC_INSTALL_CONFDIR ${CMAKE_INSTALL_DATADIR}/amsmc/config)
set(AMSMC_INSTALL_FULL_CONFDIR ${CMAKE_INSTALL_FULL_DATADIR}/amsmc/config)
# liblcm comes from the lcm wheel, so it is installed beside the binaries,
# which find it through their RPATH.
set_target_properties(amsmc-controller amsmc-hwio amsmc-logger amsmc-offline PROPERTIES
  INSTALL_RPATH "$ORIGIN/../${CMAKE_INSTALL_LIBDIR}")
install(TARGETS amsmc-controller amsmc-hwio amsmc-logger amsmc-offline RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(IMPORTED_RUNTIME_ARTIFACTS lcm LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(FILES config/reference_controller.toml config/reference_rig.toml config/hwio_virtual_rig.toml
        DESTINATION ${AMSMC_INSTALL_CONFDIR})
install(FILES config/hwio_virtual_rig.toml DESTINATION ${AMSMC_INSTALL_CONFDIR} RENAME hwio_rig.toml)
install(DIRECTORY config/trajectories DESTINATION ${AMSMC_INSTALL_CONFDIR})
foreach(_unit amsmc-controller amsmc-hwio)
  configure_file(deploy/${_unit}.service.in ${CMAKE_CURRENT_BINARY_DIR}/deploy/${_unit}.service @ONLY)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/deploy/${_unit}.service DESTINATION lib/systemd/system)
endforeach()
if(TARGET amsmc_lcmtypes_jar)
  install_jar(amsmc_lcmtypes_jar DESTINATION ${CMAKE_INSTALL_DATADIR}/amsmc/java)
endif()
