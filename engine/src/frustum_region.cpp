// The evaluated region of the frustum policy, from SSCNet's evaluation codes.
#include "ssc/frustum.h"

#include <cstdint>
#include <cstdio>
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
  fail(label_for(o), "output grid " + dims_text(g) + " is not 240x144x240 divided by 1, 2, 4 or 8");
}

// The voxels with mask 1 (the mask holds 0 and 1). A local sum: summed into
// FrustumRegion::active the loop stays scalar (the int64_t store may alias
// the mask's bytes, which are unsigned char).
int64_t ones(const LabelVolume& mask) {
  const uint8_t* m = mask.data.data();
  const size_t size = mask.data.size();
  int64_t n = 0;
#pragma omp simd reduction(+ : n)
  for (size_t i = 0; i < size; ++i) n += m[i];
  return n;
}

MaskOptions mask_options(const FrustumOptions& o) {
  MaskOptions m = o.mask;
  m.dims = kGrid240;  // the codes are defined on SSCNet's 0.02 m grid
  m.voxel_size = 0.02f;
  return m;
}

// Whether every code is a block mean of mask codes, in [-5, 1] (NaN is not).
// Comparisons as 0/1 integers combined with | and no early exit, so that the
// loop vectorises (no-trapping-math: both comparisons of every lane are made).
__attribute__((optimize("no-trapping-math"))) bool codes_valid(const float* c, size_t n) {
  int32_t bad = 0;
#pragma omp simd reduction(| : bad)
  for (size_t i = 0; i < n; ++i) bad |= int32_t(c[i] < -5.0f) | int32_t(!(c[i] <= 1.0f));
  return bad == 0;
}

// The region rule on valid codes, -1 <= c < top, into m; returns the ones.
__attribute__((optimize("no-trapping-math"))) int64_t threshold_codes(const float* __restrict c, size_t n, float top,
                                                                      uint8_t* __restrict m) {
  int64_t ones = 0;
#pragma omp simd reduction(+ : ones)
  for (size_t i = 0; i < n; ++i) {
    const int32_t in = int32_t(c[i] >= -1.0f) & int32_t(c[i] < top);
    m[i] = uint8_t(in);
    ones += in;
  }
  return ones;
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

FrustumRegion frustum_region_from_codes(const FloatVolume& codes, const FrustumOptions& options) {
  const std::string who = label_for(options);
  block_factor(options);  // the output grids the other two take
  const GridDims g = options.output_grid;
  if (!(codes.dims == g))
    fail(who, "mask codes are " + dims_text(codes.dims) + " but the model's output grid is " + dims_text(g));
  const size_t n = size_t(g.count());
  if (codes.data.size() != n) fail(who, "mask code data does not match its dimensions");
  FrustumRegion r;
  r.room_known = true;
  r.mask = LabelVolume(g, 0);
  const float* c = codes.data.data();
  if (!codes_valid(c, n)) {
    size_t i = 0;
    while (i + 1 < n && c[i] >= -5.0f && c[i] <= 1.0f) ++i;
    char value[32];
    std::snprintf(value, sizeof value, "%.9g", double(c[i]));  // nan, inf, 1.00000012
    fail(who, std::string("mask code ") + value + " at voxel " + std::to_string(i) +
                  " is not a mean of evaluation codes (-5..1)");
  }
  r.active = threshold_codes(c, n, options.include_free ? 2.0f : 1.0f, r.mask.data.data());  // include_free: also c == 1
  return r;
}

}  // namespace ssc
