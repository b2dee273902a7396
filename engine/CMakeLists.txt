# ssc::engine knows tensors and kernels: hash-grid sparse convolution, the
# graph executor, the models, refinement, and Embree visibility.
ssc_add_library(engine PUBLIC_DEPS ssc::formats OpenMP::OpenMP_CXX PRIVATE_DEPS embree Eigen3::Eigen)
