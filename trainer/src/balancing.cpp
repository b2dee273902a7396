#include "ssc/balancing.h"

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "ssc/formats/error.h"

namespace ssc {

LossWeights compute_loss_weights(const LabelVolume& labels, const FloatVolume& block_tsdf, const BalanceOptions& o) {
  if (!(labels.dims == block_tsdf.dims) || labels.data.size() != size_t(labels.dims.count()) ||
      block_tsdf.data.size() != labels.data.size())
    throw Error("loss weights: the label grid and the block TSDF grid differ");
  if (!std::isfinite(o.empty_ratio) || o.empty_ratio < 0.0f || o.empty_ratio > 1e6f)
    throw Error("loss weights: empty_ratio must be a finite number >= 0");
  LossWeights w;
  w.weight = FloatVolume(labels.dims, 0.0f);
  std::vector<int64_t> candidates;
  const int64_t n = labels.dims.count();
  for (int64_t i = 0; i < n; ++i) {
    const uint8_t l = labels.data[size_t(i)];
    if (l > 0 && l < 255) {
      w.weight.data[size_t(i)] = 1.0f;
      ++w.occupied;
    } else if (l == 0 && block_tsdf.data[size_t(i)] < o.occluded_below) {
      candidates.push_back(i);
    }
  }
  w.empty_occluded = int64_t(candidates.size());
  const double want = std::floor(double(o.empty_ratio) * double(w.occupied));
  const int64_t take = std::min<int64_t>(int64_t(candidates.size()), int64_t(want));
  // Partial Fisher-Yates with explicit index arithmetic (std::uniform_int_distribution
  // is not specified bit-for-bit across standard libraries; this is).
  std::mt19937_64 rng(o.seed);
  for (int64_t k = 0; k < take; ++k) {
    const uint64_t range = uint64_t(candidates.size()) - uint64_t(k);
    // Rejection sampling for an unbiased index in [0, range).
    const uint64_t limit = UINT64_MAX - UINT64_MAX % range;
    uint64_t r;
    do r = rng();
    while (r >= limit);
    const size_t j = size_t(k) + size_t(r % range);
    std::swap(candidates[size_t(k)], candidates[j]);
    w.weight.data[size_t(candidates[size_t(k)])] = 1.0f;
  }
  w.empty_sampled = take;
  return w;
}

}  // namespace ssc
