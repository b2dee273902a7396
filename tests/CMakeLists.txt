# One doctest executable per area (tests/<area>/*.cpp -> test_<area>), so that
# areas build and fail independently; ctest sees every TEST_CASE on its own.
include(doctest)

# Whether /usr/bin/python3 can import torch, decided once at configure time
# (importing torch takes seconds; every test case runs in its own process).
execute_process(COMMAND /usr/bin/python3 -c "import torch, numpy" RESULT_VARIABLE _torch_rc OUTPUT_QUIET ERROR_QUIET)
if(_torch_rc EQUAL 0)
  set(SSC_TEST_HAVE_TORCH 1)
else()
  set(SSC_TEST_HAVE_TORCH 0)
endif()
message(STATUS "ssc tests: torch for /usr/bin/python3: ${SSC_TEST_HAVE_TORCH}")

add_library(ssc_test_support STATIC support/test_main.cpp support/test_support.cpp)
target_include_directories(ssc_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(ssc_test_support PUBLIC doctest::doctest ssc::formats)
target_compile_definitions(ssc_test_support PUBLIC
  SSC_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  SSC_BIN="$<TARGET_FILE:ssc>"
  SSC_TEST_PYTHON="/usr/bin/python3"
  SSC_TEST_HAVE_TORCH=${SSC_TEST_HAVE_TORCH})

file(GLOB areas LIST_DIRECTORIES true RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
foreach(area ${areas})
  if(NOT IS_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/${area} OR area STREQUAL "support" OR area STREQUAL "data")
    continue()
  endif()
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/*.cpp)
  if(NOT srcs)
    continue()
  endif()
  add_executable(test_${area} ${srcs})
  target_compile_options(test_${area} PRIVATE ${SSC_WARNINGS})
  target_include_directories(test_${area} PRIVATE ${PROJECT_SOURCE_DIR}/engine/src ${PROJECT_SOURCE_DIR}/formats/src
                             ${PROJECT_SOURCE_DIR}/trainer/src)
  target_link_libraries(test_${area} PRIVATE ssc_test_support ssc::trainer ssc::engine ssc::formats embree Eigen3::Eigen)
  add_dependencies(test_${area} ssc)
  doctest_discover_tests(test_${area}
    TEST_PREFIX "${area}/"
    PROPERTIES SKIP_REGULAR_EXPRESSION "\\[ssc-skip\\]" TIMEOUT 600)
endforeach()

# MPI data-parallel training tests (tests/trainer/test_mpi.cpp) exist only when
# the trainer was built with MPI (SSC_WITH_MPI).
if(SSC_HAVE_MPI AND TARGET test_trainer)
  target_compile_definitions(test_trainer PRIVATE SSC_TEST_MPIEXEC="${MPIEXEC_EXECUTABLE}")
endif()
