// SSCNet's per-voxel evaluation codes (protocol section 8), computed by casting
// rays with Embree from the camera against a triangle mesh of the observed depth
// surface. docs/evaluation.md says exactly how each code is decided.
//
//   ssc::FloatVolume c240 = ssc::compute_mask_codes(depth, ssc::Intrinsics{}, bin.pose, bin.origin, bin.labels);
//   ssc::FloatVolume c60 = ssc::downsample_codes(c240);        // SSCNet's _vol_d4
//   // or both at once, the one entry point `ssc masks` and `ssc eval` share:
//   ssc::FloatVolume c = ssc::compute_eval_codes(depth, intr, bin, 60);
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/sscnet.h"
#include "ssc/formats/volume.h"

namespace ssc {

namespace mask_code {
inline constexpr float surface = 0.0f;
inline constexpr float free_space = 1.0f;
inline constexpr float occluded = -1.0f;
inline constexpr float missing_depth = -2.0f;
inline constexpr float out_of_view = -3.0f;
inline constexpr float outside_room = -4.0f;
inline constexpr float above_ceiling = -5.0f;
}  // namespace mask_code

// Where the wall time of one region / mask computation goes (seconds), for
// benchmarks (bench_preprocess): set MaskOptions::timings and the functions of
// this header and of ssc/frustum.h add to it. Off (nullptr) reads no clock.
struct MaskTimings {
  double checks = 0;      // input checks, incl. the room-agreement check
  double room = 0;        // room bookkeeping: ceiling row, outside-room voxels/blocks
  double surface = 0;     // surface voxels from the depth pixels
  double buffers = 0;     // allocating and filling per-call volumes (first-touch page faults)
  double classify = 0;    // voxels (or blocks) decided without a ray
  double mesh = 0;        // gathering the rays and triangulating the quads they need
  double bvh = 0;         // Embree scene and BVH build
  double rays = 0;        // ray casting
  double resolve = 0;     // codes from the hits
  double downsample = 0;  // block means and the region mask at the output grid
  int64_t rays_cast = 0;  // rays given to Embree
  int64_t triangles = 0;  // triangles in the BVH
  // block_region's blocks by path: bounds-tested one by one (not settled by
  // their group's test; without ground truth, the blocks of the vectors of 16
  // that hold an undecided group), evaluated voxel by voxel, and the voxels of
  // those left to the scalar analytic test (the AVX-512 codes leave them
  // pending).
  int64_t blocks_tested = 0;
  int64_t blocks_by_voxel = 0;
  int64_t voxels_analytic = 0;
};

struct MaskOptions {
  GridDims dims = kGrid240;
  float voxel_size = 0.02f;
  // A triangle between neighbouring depth pixels is dropped when its depths
  // spread by more than edge_relative * (nearest depth) + edge_absolute metres
  // (a depth discontinuity, not a surface).
  float edge_relative = 0.05f;
  float edge_absolute = 0.01f;
  // compute_eval_codes refuses a depth frame of which fewer than this share of
  // valid pixels back-project into the room (see depth_room_agreement): a
  // depth frame that belongs to another scene or pose. 0 turns the check off.
  double min_room_agreement = 0.5;
  // Name used in error messages (e.g. the depth file).
  std::string name;
  // Stage times (benchmarks); nullptr = not measured.
  MaskTimings* timings = nullptr;
};

// The observed surface as a triangle mesh in the camera frame (x right, y down,
// z forward, metres): one vertex per valid depth pixel at its back-projection,
// two triangles per 2x2 pixel quad (one where a corner is missing), none across
// depth discontinuities.
struct DepthMesh {
  std::vector<float> vertices;     // xyz per vertex
  std::vector<uint32_t> triangles;  // 3 vertex indices per triangle
};
DepthMesh build_depth_mesh(const DepthImage& depth, const Intrinsics& intrinsics, const MaskOptions& options = {});

// The ceiling level used for code -5: voxels of grid row y > ceiling_row inside
// the room are above the ceiling. From the labels (raw 36-class or 12-class ids:
// both use 1 for ceiling): the highest row holding a ceiling voxel; without
// ceiling voxels, the highest row holding any occupied voxel; dims.y - 1 (no
// voxel is above the ceiling) when the volume holds neither.
int ceiling_row(const LabelVolume& labels);

// Codes on the full grid (options.dims, normally 240x144x240): 0, 1, -1, -2,
// -3, -4, -5. `labels` is the ground truth on the same grid (raw or 12-class
// ids; 255 = outside the room). Depth must have the intrinsics' size. The same
// codes whatever the thread count.
FloatVolume compute_mask_codes(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                               const std::array<float, 3>& origin, const LabelVolume& labels,
                               const MaskOptions& options = {});

// Mean over each factor^3 block (SSCNet's _vol_d4 at factor 4), float32.
FloatVolume downsample_codes(const FloatVolume& codes, int factor = 4);

// compute_mask_codes on the .bin's grid, then downsampled to `resolution`
// (240 = none, 60 = factor 4). The function `ssc masks` and `ssc eval` share.
FloatVolume compute_eval_codes(const DepthImage& depth, const Intrinsics& intrinsics, const SceneBin& scene,
                               int resolution, const MaskOptions& options = {});

// A per-block decision on the codes of compute_mask_codes, made without the
// full-resolution code volume (what ssc::frustum_region uses; ssc/frustum.h).
// S is the sum of the codes of one factor^3 block of options.dims.
enum class BlockRule {
  scored,          // -f^3 <= S < f^3: block mean in [-1, 1), ssc eval's SC or SSC region
  scored_or_free,  // -f^3 <= S <= f^3: the same plus all-free blocks (mean exactly 1)
  observed,        // the block holds a voxel coded 0, 1 or -1
};
// The mask (1 = rule holds) on the grid options.dims / factor, identical to
// deciding the rule on compute_mask_codes(depth, intrinsics, pose, origin,
// labels, options) block by block; labels == nullptr stands for a volume
// without a room (every voxel inside it, none above the ceiling). factor: 1,
// 2, 4 or 8, dividing every side of options.dims. Most blocks
// are decided from bounds on their codes (the room counts, the block's
// projection against a min/max pyramid of the depth, bounds on the codes a ray
// can give; with the observed rule and no room, exact counts of the valid
// pixels it covers, then one sample voxel) and only the rest are cast. The same errors as compute_mask_codes;
// the same result whatever the thread count. docs/preprocess.md.
LabelVolume block_region(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                         const std::array<float, 3>& origin, const LabelVolume* labels, int factor, BlockRule rule,
                         const MaskOptions& options = {});

// Plausibility check that a depth frame belongs to a ground truth: the share of
// valid depth pixels whose back-projected point lands in a voxel of the grid
// that is inside the room (label != 255). 0 when the frame has no valid pixel.
double depth_room_agreement(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                            const std::array<float, 3>& origin, const LabelVolume& labels, float voxel_size = 0.02f);

// Counts of each integer code in a full-resolution code volume, index 0..6 for
// codes 0, 1, -1, -2, -3, -4, -5 (for reports and tests).
std::array<int64_t, 7> count_codes(const FloatVolume& codes);

}  // namespace ssc
