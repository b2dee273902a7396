// The evaluated region of the frustum policy, from SSCNet's evaluation codes.
#include "ssc/frustum.h"

#include <cstdint>
#include <string>

#include "ssc/formats/error.h"

namespace ssc {
namespace {

std::string label_for(const FrustumOptions& o) { return o.mask.name.empty() ? std::string("frustum") : o.mask.name; }

// Block factor from the 240 grid to the output grid; the same on every axis.
int block_factor(const FrustumOptions& o) {
  const GridDims g = o.output_grid;
  for (int f : {1, 2, 4, 8})
    if (g.x * f == kGrid240.x && g.y * f == kGrid240.y && g.z * f == kGrid240.z) return f;
  fail(label_for(o), "output grid " + std::to_string(g.x) + "x" + std::to_string(g.y) + "x" + std::to_string(g.z) +
                         " is not 240x144x240 divided by 1, 2, 4 or 8");
}

// The voxels with mask 1 (the mask holds 0 and 1). A local sum: summed into
// FrustumRegion::active the loop stays scalar (the int64_t store may alias
// the mask's bytes, which are unsigned char).
int64_t ones(const LabelVolume& mask) {
  int64_t n = 0;
  for (uint8_t v : mask.data) n += v;
  return n;
}

MaskOptions mask_options(const FrustumOptions& o) {
  MaskOptions m = o.mask;
  m.dims = kGrid240;  // the codes are defined on SSCNet's 0.02 m grid
  m.voxel_size = 0.02f;
  return m;
}

}  // namespace

// Both regions are decided block by block by ssc::block_region (visibility.h),
// which equals thresholding the block means of compute_eval_codes /
// compute_mask_codes (the definition; tests/scenes/test_region_fast.cpp checks
// it voxel for voxel) without computing the full code volume.
FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const SceneBin& scene,
                             const FrustumOptions& options) {
  const int factor = block_factor(options);
  if (!(scene.labels.dims == kGrid240)) fail(label_for(options), "ground truth is not on the 240x144x240 grid");
  FrustumRegion r;
  r.room_known = true;
  // Union of ssc eval's SC (-1 <= c < 0) and SSC (|c| < 1 or c == -1) regions
  // on the block means c: -1 <= c < 1; with include_free also c == 1.
  r.mask = block_region(depth, intrinsics, scene.pose, scene.origin, &scene.labels, factor,
                        options.include_free ? BlockRule::scored_or_free : BlockRule::scored, mask_options(options));
  r.active = ones(r.mask);
  return r;
}

FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                             const std::array<float, 3>& origin, const FrustumOptions& options) {
  const int f = block_factor(options);
  // No room: every voxel is inside it and none is above the ceiling (ceiling_row
  // of an all-empty volume is the top row).
  FrustumRegion r;
  r.room_known = false;
  r.mask = block_region(depth, intrinsics, pose, origin, nullptr, f, BlockRule::observed, mask_options(options));
  r.active = ones(r.mask);
  return r;
}

}  // namespace ssc
