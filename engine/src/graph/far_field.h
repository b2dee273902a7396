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
// Just before a value is computed, the executor turns its phases into the
// phase-0 runs to compute and the runs to write the constants into
// (phase_ranges, one value's at a time: every value's runs at once took more
// memory than their phases), and the outputs are bitwise those of computing
// everything (tested). A value with fewer than kMinConstantFraction constant
// voxels drops its phases (everything after it is computed).
//
// Phases are bit planes, two bits a voxel (a byte each, and a copy per
// elementwise op, added 80 MB to EdgeNet-D's peak at 240x144x240): eroding
// phase p is an AND of shifted bit rows, and a value whose phases are its
// input's (affine, relu, softmax, 1x1 conv, add/concat of one source) shares
// that input's planes.
#pragma once
#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "graph/compiled.h"
#include "tensor/ops.h"

namespace ssc::engine {

inline constexpr double kMinConstantFraction = 0.05;

// A value's phases: per x-line (z, y) two rows of `words` 64-bit words, the
// voxels of phase 1 and those of phase 2 (voxel x is bit x % 64 of word
// x / 64). Bits past dims.x are 0, so a shifted read past the line's end
// sees phase 0, as a tap outside the grid must.
struct PhaseBits {
  GridDims dims;
  int64_t words = 0;
  std::vector<uint64_t> bits;              // dims.y * dims.z * 2 * words
  std::array<int64_t, 3> voxels{0, 0, 0};  // per phase (1, 2): voxels
  const uint64_t* row(int64_t line, int p) const { return bits.data() + (2 * line + p - 1) * words; }
};

struct FarField {
  std::vector<char> active;        // per value: phases tracked
  std::vector<int> phase_owner;    // per value (when active): the value whose `owned` planes hold its phases
  std::vector<PhaseBits> owned;    // per value: its planes when it is its own phase_owner; kept from run to run
  std::vector<std::array<std::vector<float>, 3>> constant;  // per value: the rows of phases 1 and 2
  std::vector<float> scratch, tiny;  // the constant rows' kernel calls, kept from run to run (no page faults)
  std::array<std::shared_ptr<RowRanges>, 3> ranges;  // phase_ranges' results, likewise (compute, phase 1, phase 2)
  const PhaseBits& phases(size_t v) const { return owned[size_t(phase_owner[v])]; }
};

// What the analysis needs to know about the real calls.
struct FarFieldCalls {
  std::vector<GridDims> dims;       // per value
  std::vector<int64_t> in_stride;   // per conv value: its input's row stride (floats)
  std::vector<char> identity;       // per conv value: a 1x1 conv through the identity map
  bool bf16 = false;                // Precision::bf16 (convs with weights_bf16 take it)
  bool winograd = true;             // RunOptions::winograd (fp32 convs with weights_wino take it)
};

// input: the graph input's values in row order (one channel), `threads` for
// the passes over big grids. Reuses ff's storage from run to run.
void analyse_far_field(const CompiledModel& m, const FarFieldCalls& calls, const float* input, FarField& ff,
                       int threads);

// One pass over value v's phases: the rows to compute (blocks of `block`
// voxels along x, a power of two up to 64, holding a needed phase-0 voxel)
// and, per constant phase p, the rows to write its constant into (nullptr
// when none): every needed voxel of phase p outside those blocks, and
// otherwise only voxels of phase p (computed ones get the same bits again) or
// not needed (never read), so that runs join across them: fewer runs to
// build and to fill. `needed`: the needed voxels (required_masks); nullptr =
// every voxel. The results live in `storage` (nullptr: ff.ranges) until the
// next call with the same storage.
void phase_ranges(FarField& ff, size_t v, const LineBits* needed, int64_t block, std::shared_ptr<const RowRanges>& compute,
                  std::array<std::shared_ptr<const RowRanges>, 3>& fill,
                  std::array<std::shared_ptr<RowRanges>, 3>* storage = nullptr);

}  // namespace ssc::engine
