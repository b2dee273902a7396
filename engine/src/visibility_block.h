// Internal to the engine: the camera and grid parameters every voxel code is
// computed from (compute_mask_codes, block_region), and an AVX-512 evaluation
// of one 4x4x4 block's codes for block_region (visibility_avx512.cpp).
#pragma once
#include <cstdint>
#include <vector>

#include "tensor/huge_alloc.h"

namespace ssc::detail {

// Pose (camera-to-world, row-major R and t), grid origin and voxel size,
// intrinsics and the depth image, as floats: every code is computed from
// these with the same float operations.
struct VoxelCamera {
  float r00, r01, r02, tx, r10, r11, r12, ty, r20, r21, r22, tz;
  float o0, o1, o2, unit;
  float fx, fy, cx, cy;
  int w, h;
  const float* d;
};

// A projection at least this many pixels inside its pixel quad is decided
// without Embree (VoxelGeometry::analytic in visibility.cpp).
inline constexpr float kQuadEdge = 0.01f;

// The bounds tests on a box of blocks from its corners' projections
// (BoundsTest, observed_row, observed_row_avx512): the margin in pixels (far
// above the float error of the per-voxel arithmetic), the camera z below
// which every corner is behind the camera, and the z above which every corner
// must be for the box to project into the hull of its corners'.
inline constexpr float kBoundsMarginPx = 0.05f;
inline constexpr float kBehindZ = -1e-3f;
inline constexpr float kFrontZ = 0.1f;

// The 64 voxels of a 4x4x4 block, lane (dz * 4 + dy) * 4 + dx, as bit masks
// of the code compute_mask_codes gives each (room and surface aside): out of
// view (-3), free (1), occluded (-1), missing depth (-2: the nearest pixel
// has none and the projection is not next to a pixel quad's centre, see
// VoxelGeometry::analytic), or pending (analytic and then, maybe, a ray
// decide it), pending_valid marking the pending lanes whose nearest pixel
// has depth. x, y, z: the camera-frame centres.
struct BlockCodes {
  uint64_t out_of_view, free_space, occluded, missing, pending, pending_valid;
  float x[64], y[64], z[64];
};

// Whether this build and CPU run block_codes_avx512 (AVX-512 F/BW/DQ/VL,
// capped by SSC_ISA like the convolution kernels).
bool block_codes_available();

// The codes of the block whose first voxel is (sx, sy, sz) on the grid of
// `cam`: lane by lane the same IEEE operations as VoxelGeometry::code_from
// and, for the lanes whose nearest pixel has no depth, as analytic's first
// test.
// With `stop` nonzero the evaluation ends after the first z plane (16 lanes)
// that holds a lane of live & (free | occluded | pending_valid) (observed) or of
// live & (out of view | occluded | missing) (not free), leaving the later
// planes' masks zero, and returns true: in those modes the block is then in
// the region, which is all block_region needs to know. In the
// observed mode every lane whose nearest pixel has depth is marked
// pending_valid (free, occluded or pending: observed in every case), without
// telling which.
enum class BlockStop { none, observed, not_free };
bool block_codes_avx512(const VoxelCamera& cam, int sx, int sy, int sz, uint64_t live, BlockStop stop,
                        BlockCodes& out);

// block_region's verdicts by validity (observed, no room) before the voxels:
// 0 (out) and 1 (in) are final; an undecided block is evaluated voxel by
// voxel.
inline constexpr uint8_t kUndecided = 2;      // its voxels decide
inline constexpr uint8_t kUndecidedNear = 3;  // also, a corner within 0.1 m of the camera plane

// observed_row (visibility.cpp) for AVX-512, 16 blocks per vector with the
// same float and integer operations lane by lane: the verdicts of the n
// blocks of one block row from the lattice rows zr/ur/vr[c] (c: +z plane
// c >> 1, +y row c & 1; block i's corners are i and i + 1 of each) against
// the valid-pixel counts sat ((w + 1) x (h + 1), mod 65536, one entry to
// spare). Only when block_codes_available().
void observed_row_avx512(const float* const* zr, const float* const* ur, const float* const* vr, int n, int w, int h,
                         const uint16_t* sat, uint8_t* out);

// After observed_row_avx512, the blocks i0 .. i0 + n - 1 of block row (by,
// bz) left undecided (out[i] >= kUndecided) whose sample voxel, the one at
// (f / 2, f / 2, f / 2) in the block, has a nearest pixel with depth: set to 1
// (that voxel is 0, 1 or -1: the block is in). Lane by lane the same IEEE
// operations as VoxelGeometry::code (no contraction). Only when
// block_codes_available().
void observed_sample_avx512(const VoxelCamera& cam, int i0, int n, int by, int bz, int f, uint8_t* out);

// One row of ValidCounts' table: out[0] = 0 and out[u + 1] = up[u + 1] + the
// number of valid depths (d > 0 and finite) among d[0 .. u], mod 65536 (up
// nullptr: 0). Only when block_codes_available().
void valid_prefix_row_avx512(const float* d, int w, const uint16_t* up, uint16_t* out);

// Whether a depth of d[u0 .. u1] lies in [lo, hi] (no NaN does), and then
// the first and the last such u. Only when block_codes_available().
bool depth_span_avx512(const float* d, int u0, int u1, float lo, float hi, int& first, int& last);

// mark_surface_voxels' compaction of one image row (w pixels): the runs of
// consecutive pixels with the same key (-1 where loc[u] < 0, else
// (blk[u] << n3_shift) + loc[u]), in place: loc[j] = the j-th run's key and
// blk[j] = its first pixel, a run starting at every pixel whose key differs
// from the previous pixel's (the first pixel always); returns the number of
// runs, and adds to `valid` the pixels of d[0 .. w) with a valid depth. The
// scalar loop's results exactly. Only when block_codes_available().
int compact_runs_avx512(const float* d, int w, int n3_shift, int32_t* loc, int32_t* blk, int32_t& valid);

}  // namespace ssc::detail
