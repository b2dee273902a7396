# ssc::engine knows tensors and kernels: hash-grid sparse convolution, the
# graph executor, the models, refinement, and Embree visibility.
ssc_add_library(engine PUBLIC_DEPS ssc::formats OpenMP::OpenMP_CXX PRIVATE_DEPS embree Eigen3::Eigen)
# exp_nonpositive (tensor/exp.h) and the refinement's filter (graph/refine.h):
# the same float operations in every target_clones build and in the tests (no
# a*b+c fused into FMA). An optimize attribute would do the same but stop
# std::max and exp_nonpositive being inlined into the clones.
set_source_files_properties(src/graph/refine.cpp src/tensor/ops.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off;-fno-trapping-math")
