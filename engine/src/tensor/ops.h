// The optimised op implementations the executor runs (feature views + kernel
// maps). Each has a plain counterpart in reference.h used as the test oracle.
// Rows are processed in fixed tiles of kOpTileRows with a static split over
// `threads`, so results do not depend on the thread count.
#pragma once
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

#include "kernels/conv_kernel.h"
#include "tensor/features.h"
#include "tensor/kernel_map.h"
#include "tensor/line_bits.h"

namespace ssc::engine {

inline constexpr int64_t kOpTileRows = 4 * kConvTileRows;

// The rows an op computes when not all of them (the frustum policy over
// full-grid storage): runs [begin, end) of consecutive rows that never cross
// an x-line of the grid, grouped into tiles of about kOpTileRows rows, which
// are split statically over the threads. A row's result does not depend on
// the grouping (the kernels' contract), so the tiles fix only the work split.
struct RowRanges {
  std::vector<std::pair<int64_t, int64_t>> runs;
  std::vector<size_t> tile_first;  // tile t = runs [tile_first[t], tile_first[t + 1])
  int64_t rows = 0;                // rows in all runs
  // Tile groups (group_lines): run k also covers the same x on the other lines
  // of its F(2x2x2, 3x3x3) tile group inside the grid when grouped[k] (empty:
  // no run does).
  std::vector<uint8_t> grouped;
  // The runs of non-zero voxels of a mask over `dims` (x fastest), widened
  // to whole blocks of `block` voxels along x (1 = exactly the voxels).
  static std::shared_ptr<const RowRanges> from_mask(GridDims dims, const uint8_t* mask, int64_t block = 8);
  // The same from a bit mask; block a power of two up to 64.
  static std::shared_ptr<const RowRanges> from_bits(const LineBits& mask, int64_t block = 8);
  // Entries >= 0 of `map` over the runs (profiling: the taps a conv executes).
  int64_t present_entries(const KernelMap& map, int32_t* scratch) const;

  // Building, in row order: append rows [b, e) of one x-line (cut into runs
  // of at most kOpTileRows), then finish() closes the last tile. `members`:
  // the lines the run covers (more than 1: grouped, a tile group's base line).
  void append(int64_t b, int64_t e, int members = 1);
  void finish();
  void clear();  // no runs, storage kept

 private:
  friend void group_lines(const RowRanges*, GridDims, int, RowRanges&);
  int64_t open_tile_rows_ = 0;
};

// Profiling (RunOptions::profile): thread seconds per part, one slot per
// thread (own cache line), accumulated by run_conv / run_maxpool.
struct alignas(64) OpTimes {
  double build = 0;  // neighbour-table rows computed on the fly
  double move = 0;   // pooling
  double arith = 0;  // conv kernels
};

// Per-thread scratch for the ops, sized once by the executor.
struct OpScratch {
  int threads = 1;
  float* floats = nullptr;  // threads x floats_per_thread
  size_t floats_per_thread = 0;
  int32_t* table = nullptr;  // threads x table_per_thread
  size_t table_per_thread = 0;
  OpTimes* times = nullptr;  // threads slots when profiling, else nullptr (no clock is read)
  const RowRanges* ranges = nullptr;  // the output rows to compute; nullptr = all
  RowRanges* groups = nullptr;         // run_conv's storage for group_lines (F(2x2x2, 3x3x3) layers)
};

// The runs of `rr` (over a grid `dims`, x fastest; null: every row) as the
// tile groups of the F(2x2x2, 3x3x3) path of dilation d (wino_group,
// ConvKernelArgs::wino_grouped): on each base line (y % 2d < d, z % 2d < d)
// whose group has another line inside the grid, the union of its lines'
// runs, grouped; on a base line without one its own runs; the other lines'
// rows are covered by their base line's runs. Every row of rr is covered
// exactly once (rows of the union that rr lacks are computed and never read,
// like the runs' widening to blocks).
void group_lines(const RowRanges* rr, GridDims dims, int d, RowRanges& out);
// The rows of `rr` (null: every row of a grid `dims`) in [r0, r1), whole
// x-lines of that grid (r0 and r1 multiples of dims.x), into `out` (cleared).
void clip_rows(const RowRanges* rr, GridDims dims, int64_t r0, int64_t r1, RowRanges& out);
size_t conv_scratch_floats(int cin, int K, int cout);
size_t map_scratch_entries(int K);

// conv3d / deconv3d: out = relu?(conv(in; map, packed weights) + bias + residual).
// weights_bf16 (optional): the bf16 pairs, for Precision::bf16 (ConvKernelArgs::weights_bf16);
// weights_wino (optional): the F(2x2x2, 3x3x3) weights (ConvKernelArgs::weights_wino);
// run_conv groups the rows' lines (group_lines, into scratch.groups; without that
// storage, dense calls of whole plane pairs, dense_call_rows).
void run_conv(const KernelMap& map, ConstFeatureView in, const float* packed_weights, const float* bias,
              const ConstFeatureView* residual, FeatureView out, bool relu, const OpScratch& scratch,
              const uint32_t* weights_bf16 = nullptr, const float* weights_wino = nullptr);
// Max over the valid entries of each row (0 when none is valid).
void run_maxpool(const KernelMap& map, ConstFeatureView in, FeatureView out, const OpScratch& scratch);
void run_affine(ConstFeatureView in, const float* scale, const float* shift, bool relu, FeatureView out, int threads,
    const RowRanges* ranges = nullptr);
void run_relu(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges = nullptr);
void run_add(ConstFeatureView a, ConstFeatureView b, bool relu, FeatureView out, int threads,
    const RowRanges* ranges = nullptr);
void run_copy(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges = nullptr);
// out.row(r) = row (out.channels floats) for every r in the runs.
void run_fill(const float* row, FeatureView out, const RowRanges& rows, int threads);
void run_softmax(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges = nullptr);

}  // namespace ssc::engine
