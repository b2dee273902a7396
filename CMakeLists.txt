cmake_minimum_required(VERSION 3.25)
project(ssc VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "Semantic scene completion from a single depth image, on the CPU")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(SSC_BUILD_TESTS "Build the doctest suite" ON)
option(SSC_BUILD_BENCHMARKS "Build the benchmarks" ON)
option(SSC_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

# ccache, when present, shares compiled objects between build directories.
find_program(SSC_CCACHE ccache)
if(SSC_CCACHE AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_C_COMPILER_LAUNCHER ${SSC_CCACHE})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${SSC_CCACHE})
endif()

include(GNUInstallDirs)
include(cmake/ssc_helpers.cmake)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(embree 3 REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)
find_package(cereal REQUIRED)
find_package(PNG REQUIRED)
find_package(ZLIB REQUIRED)
find_package(CLI11 REQUIRED)

# MPI data-parallel training (docs/training.md): AUTO uses MPI when
# find_package finds it, ON requires it, OFF builds without it. Only
# ssc::trainer links it (PRIVATE); no public header mentions MPI.
set(SSC_WITH_MPI AUTO CACHE STRING "MPI data-parallel training: AUTO, ON or OFF")
set_property(CACHE SSC_WITH_MPI PROPERTY STRINGS AUTO ON OFF)
set(SSC_HAVE_MPI 0)
if(SSC_WITH_MPI STREQUAL "ON")
  find_package(MPI REQUIRED COMPONENTS C)
  set(SSC_HAVE_MPI 1)
elseif(SSC_WITH_MPI STREQUAL "AUTO")
  find_package(MPI QUIET COMPONENTS C)
  if(MPI_C_FOUND)
    set(SSC_HAVE_MPI 1)
  endif()
elseif(NOT SSC_WITH_MPI STREQUAL "OFF")
  message(FATAL_ERROR "SSC_WITH_MPI must be AUTO, ON or OFF, not '${SSC_WITH_MPI}'")
endif()
message(STATUS "ssc: MPI data-parallel training: ${SSC_HAVE_MPI} (SSC_WITH_MPI=${SSC_WITH_MPI})")

if(SSC_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined -g1)
  add_link_options(-fsanitize=address,undefined)
endif()

add_subdirectory(formats)
add_subdirectory(engine)
add_subdirectory(trainer)
add_subdirectory(tools)

if(SSC_BUILD_TESTS)
  find_package(doctest REQUIRED)
  enable_testing()
  add_subdirectory(tests)
endif()
if(SSC_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()

# Installation: libraries, public headers and a CMake package so that an
# application can find_package(ssc) and link ssc::engine.
include(CMakePackageConfigHelpers)
install(EXPORT sscTargets NAMESPACE ssc:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ssc)
configure_package_config_file(cmake/sscConfig.cmake.in ${CMAKE_BINARY_DIR}/sscConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ssc)
write_basic_package_version_file(${CMAKE_BINARY_DIR}/sscConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_BINARY_DIR}/sscConfig.cmake ${CMAKE_BINARY_DIR}/sscConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/ssc)
