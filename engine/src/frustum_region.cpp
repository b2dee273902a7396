// The evaluated region of the frustum policy, from SSCNet's evaluation codes.
#include "ssc/frustum.h"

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

MaskOptions mask_options(const FrustumOptions& o) {
  MaskOptions m = o.mask;
  m.dims = kGrid240;  // the codes are defined on SSCNet's 0.02 m grid
  m.voxel_size = 0.02f;
  return m;
}

}  // namespace

FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const SceneBin& scene,
                             const FrustumOptions& options) {
  const int factor = block_factor(options);
  if (!(scene.labels.dims == kGrid240)) fail(label_for(options), "ground truth is not on the 240x144x240 grid");
  const FloatVolume codes = compute_eval_codes(depth, intrinsics, scene, kGrid240.x / factor, mask_options(options));
  FrustumRegion r;
  r.room_known = true;
  r.mask = LabelVolume(options.output_grid, 0);
  for (size_t i = 0; i < codes.data.size(); ++i) {
    const float c = codes.data[i];
    // Union of ssc eval's SC (-1 <= c < 0) and SSC (|c| < 1 or c == -1) regions.
    const bool scored = c >= -1.0f && c < 1.0f;
    if (scored || (options.include_free && c == 1.0f)) {
      r.mask.data[i] = 1;
      ++r.active;
    }
  }
  return r;
}

FrustumRegion frustum_region(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                             const std::array<float, 3>& origin, const FrustumOptions& options) {
  const int f = block_factor(options);
  // No room: every voxel is inside it and none is above the ceiling (ceiling_row
  // of an all-empty volume is the top row).
  const LabelVolume room(kGrid240, 0);
  const FloatVolume codes = compute_mask_codes(depth, intrinsics, pose, origin, room, mask_options(options));
  FrustumRegion r;
  r.room_known = false;
  r.mask = LabelVolume(options.output_grid, 0);
  const GridDims o = options.output_grid;
  int64_t active = 0;
#pragma omp parallel for schedule(static) reduction(+ : active)
  for (int z = 0; z < o.z; ++z)
    for (int y = 0; y < o.y; ++y)
      for (int x = 0; x < o.x; ++x) {
        bool seen = false;
        for (int dz = 0; dz < f && !seen; ++dz)
          for (int dy = 0; dy < f && !seen; ++dy)
            for (int dx = 0; dx < f && !seen; ++dx) {
              const float c = codes.at(x * f + dx, y * f + dy, z * f + dz);
              seen = c == mask_code::surface || c == mask_code::free_space || c == mask_code::occluded;
            }
        if (seen) {
          r.mask.at(x, y, z) = 1;
          ++active;
        }
      }
  r.active = active;
  return r;
}

}  // namespace ssc
