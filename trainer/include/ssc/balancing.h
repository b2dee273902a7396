// SSCNet's per-scene loss weights and data balancing at 60^3 (protocol section 7).
#pragma once
#include <cstdint>

#include "ssc/formats/volume.h"

namespace ssc {

struct BalanceOptions {
  // Empty-occluded voxels sampled per occupied voxel (the CGS paper: N occupied
  // : 2N empty-occluded).
  float empty_ratio = 2.0f;
  uint64_t seed = 0;
  // A 60-voxel is occluded when its block-mean unflipped TSDF is below this.
  float occluded_below = -0.5f;
};

struct LossWeights {
  FloatVolume weight;              // 1 = in the loss, 0 = not; same grid as the labels
  int64_t occupied = 0;            // voxels with 0 < label < 255 (weight 1)
  int64_t empty_occluded = 0;      // candidates: label 0 and occluded
  int64_t empty_sampled = 0;       // of those, how many got weight 1
};

// labels: 12-class (or any rank) ids at the label grid, 255 = outside the room
// (ignored); block_tsdf: block_mean_tsdf() of the unflipped TSDF, same grid.
// Occupied voxels weigh 1; of the empty occluded in-room voxels,
// min(floor(empty_ratio * occupied), candidates) distinct ones drawn with a
// std::mt19937_64 seeded by `seed` weigh 1 (partial Fisher-Yates over the
// candidates in linear voxel order); visible free space and 255 weigh 0.
// Deterministic for a seed. Mismatched grids or a negative/NaN ratio are an
// ssc::Error.
LossWeights compute_loss_weights(const LabelVolume& labels, const FloatVolume& block_tsdf,
                                 const BalanceOptions& options = {});

}  // namespace ssc
