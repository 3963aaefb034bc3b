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
