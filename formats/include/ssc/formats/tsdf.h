// F-TSDF exactly as SSCNet computes it (protocol section 4).
#pragma once
#include <array>
#include <string>

#include "ssc/formats/sscnet.h"
#include "ssc/formats/volume.h"

namespace ssc {

enum class TsdfVariant {
  sscnet,   // SSCNet's: untouched voxels start at 1.0 (-> F-TSDF 0.001 after the flip)
  edgenet,  // EdgeNet/SPAwN preprocessing: untouched voxels start at 0
};

struct TsdfOptions {
  GridDims dims = kGrid240;
  float voxel_size = 0.02f;
  int truncation_voxels = 12;  // 0.24 m at 0.02 m
  TsdfVariant variant = TsdfVariant::sscnet;
  bool flip = true;
  bool clamp = true;        // the flip's 0.001 floor (SGC drops it: clamp = false)
  float min_depth = 0.5f;   // pixels outside [min_depth, max_depth] leave voxels untouched
  float max_depth = 8.0f;
};

// Parses "sscnet" / "edgenet"; anything else is an ssc::Error.
TsdfVariant parse_tsdf_variant(const std::string& name);

struct TsdfResult {
  FloatVolume tsdf;       // flipped (the network input) unless options.flip = false
  FloatVolume unflipped;  // needed for label downsampling and loss weights
};

// The intrinsics' width/height must match the depth image (0 = take the
// image's). Throws ssc::Error for bad options (grid, voxel size, truncation).
TsdfResult compute_tsdf(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                        const std::array<float, 3>& origin, const TsdfOptions& options = {});
// The same into `out`, reusing its storage when the grid size is unchanged
// (streaming use: saves the page faults of two fresh 33 MB volumes a frame).
void compute_tsdf_into(TsdfResult& out, const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                       const std::array<float, 3>& origin, const TsdfOptions& options = {});

}  // namespace ssc

namespace ssc {

// The unflipped TSDF averaged over each factor^3 block, as SSCNet's
// DownsampleLabel computes it (double sum in x, y, z block order, / f^3, to
// float). A 60-voxel is "occluded" for the loss weights when this is < -0.5.
FloatVolume block_mean_tsdf(const FloatVolume& unflipped, int factor = 4);

}  // namespace ssc
