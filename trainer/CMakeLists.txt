# ssc::trainer knows gradients, schedules and training data.
ssc_add_library(trainer PUBLIC_DEPS ssc::engine PRIVATE_DEPS embree Eigen3::Eigen)
