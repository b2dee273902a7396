// The F-TSDF's far field, skipped exactly (RunOptions::skip_far_field).
//
// SSCNet's F-TSDF is exactly +0.001 in visible free space far from surfaces,
// out of view and where depth is missing, and exactly -0.001 in occluded space
// far from surfaces: at 240x144x240 on the NYU frame 90% of the voxels. A conv
// output voxel whose whole window (inside the grid, no padding) holds one of
// those constants is a constant of its own, and so on through the network
// ("phase" 1 for the + field, 2 for the - field, 0 = must be computed). On the
// NYU frame SSCNet's conv1_1 output is 73% constant, conv2_1 63%, conv2_2 54%,
// pool2 50%, conv3_1 35%.
//
// Per run (the phases depend on the input values), analyse_far_field erodes
// the phases through the graph (a conv/pool voxel keeps phase p when every tap
// is inside the grid and has phase p; elementwise ops, concat and residuals
// need equal phases) and computes each value's constant rows by running the
// value's own op on constant input rows through the same kernel path as the
// real call: a row's result depends only on the rows it reads (the kernels'
// contract), so the constant is bitwise what computing the voxel would give.
// The executor then computes the phase-0 runs only and writes the constants
// into the other rows, and the outputs are bitwise those of computing
// everything (tested). A value with fewer than kMinConstantFraction constant
// voxels drops its phases (everything after it is computed).
#pragma once
#include <array>
#include <cstdint>
#include <vector>

#include <memory>

#include "graph/compiled.h"
#include "tensor/ops.h"

namespace ssc::engine {

inline constexpr double kMinConstantFraction = 0.05;

struct FarField {
  std::vector<char> active;                 // per value: phases tracked
  std::vector<std::vector<uint8_t>> phase;  // per value (when active): dims.count() bytes
  std::vector<std::array<std::vector<float>, 3>> constant;  // per value: the rows of phases 1 and 2
  std::vector<int64_t> constant_voxels;     // per value (when active)
  std::vector<uint8_t> t1, t2;              // erosion intermediates, kept from run to run (no page faults)
  std::vector<float> scratch, tiny;         // the constant rows' kernel calls, likewise
};

// What the analysis needs to know about the real calls.
struct FarFieldCalls {
  std::vector<GridDims> dims;       // per value
  std::vector<int64_t> in_stride;   // per conv value: its input's row stride (floats)
  std::vector<char> identity;       // per conv value: a 1x1 conv through the identity map
  bool bf16 = false;                // Precision::bf16 (convs with weights_bf16 take it)
};

// input: the graph input's values in row order (one channel), `threads` for
// the erosion passes. Reuses ff's storage from run to run.
void analyse_far_field(const CompiledModel& m, const FarFieldCalls& calls, const float* input, FarField& ff,
                       int threads);

// One pass over a value's phases: the rows to compute (blocks of `block`
// voxels along x holding a phase-0 voxel) and the exact runs of each constant
// phase (nullptr when none); only where `needed` is set, if given.
void phase_ranges(GridDims dims, const uint8_t* phase, const uint8_t* needed, int64_t block,
                  std::shared_ptr<const RowRanges>& compute, std::array<std::shared_ptr<const RowRanges>, 3>& fill);

}  // namespace ssc::engine
