# ssc::trainer knows gradients, schedules and training data.
ssc_add_library(trainer PUBLIC_DEPS ssc::engine PRIVATE_DEPS embree Eigen3::Eigen)
# The trainer reuses the engine's internal kernels and tensors (same project).
get_target_property(_trainer_type ssc_trainer TYPE)
if(NOT _trainer_type STREQUAL "INTERFACE_LIBRARY")
  target_include_directories(ssc_trainer PRIVATE ${PROJECT_SOURCE_DIR}/engine/src)
endif()
