// The evaluated region for the `frustum` execution policy (ssc::RunOptions::region):
// a uint8 mask at the output grid, derived from SSCNet's evaluation codes
// (ssc/visibility.h, computed with Embree on the 240x144x240 grid and averaged
// over each block of the output grid, as `ssc eval` does). See docs/infer.md.
// The first two decide the blocks with ssc::block_region, which gives exactly
// that mask without computing the full-resolution codes (docs/preprocess.md);
// the third thresholds codes computed earlier.
//
//   ssc::FrustumRegion r = ssc::frustum_region(depth, intr, bin, {});          // what ssc eval scores
//   ssc::FrustumRegion r = ssc::frustum_region(depth, intr, pose, origin, {}); // no ground truth
//   ssc::FrustumRegion r = ssc::frustum_region_from_codes(codes60, {});         // codes computed earlier
//   ro.policy = ssc::Policy::frustum; ro.region = &r.mask;
#pragma once
#include <array>
#include <cstdint>

#include "ssc/formats/sscnet.h"
#include "ssc/formats/volume.h"
#include "ssc/visibility.h"

namespace ssc {

struct FrustumOptions {
  // The model's output grid; must be 240x144x240 divided by 1, 2, 4 or 8 on every axis.
  GridDims output_grid = kGrid60;
  // With the ground truth: also mark the blocks whose mean code is exactly 1
  // (all free space), which `ssc eval` does not score.
  bool include_free = false;
  // Mesh thresholds, room-agreement check and the name used in errors
  // (options.dims/voxel_size are fixed to the 240 grid at 0.02 m).
  MaskOptions mask;
};

struct FrustumRegion {
  LabelVolume mask;       // output grid; 1 = evaluated, 0 = not
  bool room_known = false;  // true when built from a ground truth .bin
  int64_t active = 0;       // voxels with mask 1
  double active_fraction() const { return mask.data.empty() ? 0.0 : double(active) / double(mask.data.size()); }
};

// With the ground truth: the output voxels that `ssc eval` scores in either of
// its two regions, i.e. -1 <= code < 1 on the block-mean codes of
// compute_eval_codes (SC: -1 <= code < 0; SSC: |code| < 1 or code == -1), plus
// code == 1 with include_free. Refuses (ssc::Error) a depth frame that does not
// fall into the room (MaskOptions::min_room_agreement).
FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const SceneBin& scene,
                             const FrustumOptions& options = {});

// Without the ground truth (no room, no ceiling): the output voxels whose block
// holds at least one 240-grid voxel coded surface, free or occluded when the
// whole volume is taken as the room, i.e. the observed part of the camera
// frustum inside the volume. A voxel with one of those codes keeps it whatever
// the room is (the room only turns voxels into -4/-5), and a block with none of
// them has a mean code below -1, so this region contains what `ssc eval` would
// score for any ground truth with this pose and origin.
FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                             const std::array<float, 3>& origin, const FrustumOptions& options = {});

// From evaluation codes computed earlier at the output grid (`ssc masks --res
// 60`, i.e. compute_eval_codes(..., 60) with the same intrinsics and mask
// options, or other block-mean codes of that layout, e.g. by SSCNet's own
// rule): the same rule as the first overload, -1 <= code < 1 (<= 1 with
// include_free), so on codes from compute_eval_codes it gives that overload's
// mask bit for bit, with no depth and no ray. The codes must be this frame's;
// nothing here can check that. Refuses (ssc::Error naming options.mask.name)
// an output grid the other two refuse, codes whose grid is not the output
// grid, and a NaN or a value outside [-5, 1] (not a mean of mask codes).
FrustumRegion frustum_region_from_codes(const FloatVolume& codes, const FrustumOptions& options = {});

}  // namespace ssc
