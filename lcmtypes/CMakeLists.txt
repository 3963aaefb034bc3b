# The message contract: generated at build time for C++, Python and Java.
# Nothing generated is committed; it all lands in the build tree.
file(GLOB AMSMC_LCM_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.lcm)

lcm_wrap_types(
  CPP_HEADERS amsmc_cpp_headers
  PYTHON_SOURCES amsmc_python_sources
  JAVA_SOURCES amsmc_java_sources
  ${AMSMC_LCM_FILES}
)

lcm_add_library(amsmc_lcmtypes CPP ${amsmc_cpp_headers})
target_include_directories(amsmc_lcmtypes SYSTEM INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}>)

# Python: build/lcmtypes/amsmc/*.py; build/lcmtypes goes on PYTHONPATH.
add_custom_target(amsmc_lcmtypes_python ALL DEPENDS ${amsmc_python_sources})

# Java: a types jar built against the wheel's lcm.jar, for lcm-spy.
if(Java_FOUND)
  include(UseJava)
  get_target_property(AMSMC_LCM_JAR lcm-java JAR_FILE)
  add_jar(amsmc_lcmtypes_jar
    SOURCES ${amsmc_java_sources}
    INCLUDE_JARS ${AMSMC_LCM_JAR}
    OUTPUT_NAME amsmc_lcmtypes
    OUTPUT_DIR ${CMAKE_CURRENT_BINARY_DIR}/java)
  set(AMSMC_LCM_JAR ${AMSMC_LCM_JAR} PARENT_SCOPE)
else()
  message(WARNING "No Java compiler found: the lcm-spy types jar is not built.")
endif()
