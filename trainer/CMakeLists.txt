# ssc::trainer knows gradients, schedules and training data.
ssc_add_library(trainer PUBLIC_DEPS ssc::engine PRIVATE_DEPS embree Eigen3::Eigen)
# The trainer reuses the engine's internal kernels and tensors (same project).
get_target_property(_trainer_type ssc_trainer TYPE)
if(NOT _trainer_type STREQUAL "INTERFACE_LIBRARY")
  target_include_directories(ssc_trainer PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
endif()
# MPI (SSC_WITH_MPI, top-level CMakeLists.txt): only trainer/src/dist.cpp uses it.
if(SSC_HAVE_MPI)
  target_link_libraries(ssc_trainer PRIVATE MPI::MPI_C)
endif()
target_compile_definitions(ssc_trainer PRIVATE SSC_HAVE_MPI=${SSC_HAVE_MPI})
