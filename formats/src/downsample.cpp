// Label downsampling 240 -> 60 (protocol section 6) and block means of the TSDF.
#include <array>
#include <numeric>

#include "ssc/formats/error.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"

namespace ssc {

namespace {

GridDims coarse_dims(const char* what, GridDims fine, int factor) {
  if (factor < 1 || fine.x % factor || fine.y % factor || fine.z % factor || fine.count() == 0)
    throw Error(std::string(what) + ": grid " + dims_text(fine) + " is not divisible by factor " +
                std::to_string(factor));
  return {fine.x / factor, fine.y / factor, fine.z / factor};
}

// SSCNet's mode(): for each position n, count the equal values after n; the
// first n whose count beats the best so far wins. So the most frequent value
// wins, ties go to the one seen first, and if no value occurs twice the
// result is 0. `take` says which values take part (modeLargerZero skips 0 and 255).
template <class Take>
uint8_t sscnet_mode(const uint8_t* vals, int n, Take take) {
  std::array<int, 256> count{};
  for (int i = 0; i < n; ++i) ++count[vals[i]];
  uint8_t best = 0;
  int best_count = 0;  // "count after the first occurrence" = total - 1
  std::array<bool, 256> seen{};
  for (int i = 0; i < n; ++i) {
    const uint8_t v = vals[i];
    if (!take(v) || seen[v]) continue;
    seen[v] = true;
    if (count[v] - 1 > best_count) {
      best = v;
      best_count = count[v] - 1;
    }
  }
  return best;
}

}  // namespace

LabelVolume downsample_labels(const LabelVolume& fine12, int factor) {
  const GridDims fd = fine12.dims;
  const GridDims cd = coarse_dims("downsample_labels", fd, factor);
  if (fine12.data.size() != size_t(fd.count())) throw Error("downsample_labels: data size does not match the grid");
  LabelVolume out(cd, 0);
  const int block = factor * factor * factor;
  // SSCNet: zero_count > 0.95 * f^3 (a float threshold); 61 of 64 for f = 4.
  const float empty_threshold = static_cast<float>(0.95 * factor * factor * factor);
  const int64_t ncoarse = cd.count();
#pragma omp parallel
  {
    std::vector<uint8_t> vals(static_cast<size_t>(block));
#pragma omp for schedule(static)
    for (int64_t i = 0; i < ncoarse; ++i) {
      const int x = static_cast<int>(i % cd.x), y = static_cast<int>((i / cd.x) % cd.y),
                z = static_cast<int>(i / (int64_t(cd.x) * cd.y));
      int n = 0, zero_count = 0;
      // SSCNet's loop order: x outer, then y, then z inner.
      for (int tx = x * factor; tx < (x + 1) * factor; ++tx)
        for (int ty = y * factor; ty < (y + 1) * factor; ++ty)
          for (int tz = z * factor; tz < (z + 1) * factor; ++tz) {
            const uint8_t v = fine12.data[size_t(fd.index(tx, ty, tz))];
            vals[size_t(n++)] = v;
            if (v == 0 || v == 255) ++zero_count;
          }
      uint8_t label;
      if (static_cast<float>(zero_count) > empty_threshold)
        label = sscnet_mode(vals.data(), n, [](uint8_t) { return true; });
      else
        label = sscnet_mode(vals.data(), n, [](uint8_t v) { return v > 0 && v < 255; });
      out.data[size_t(i)] = label;
    }
  }
  return out;
}

FloatVolume block_mean_tsdf(const FloatVolume& unflipped, int factor) {
  const GridDims fd = unflipped.dims;
  const GridDims cd = coarse_dims("block_mean_tsdf", fd, factor);
  if (unflipped.data.size() != size_t(fd.count())) throw Error("block_mean_tsdf: data size does not match the grid");
  FloatVolume out(cd, 0.0f);
  const int64_t ncoarse = cd.count();
  const double block = double(factor) * factor * factor;
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < ncoarse; ++i) {
    const int x = static_cast<int>(i % cd.x), y = static_cast<int>((i / cd.x) % cd.y),
              z = static_cast<int>(i / (int64_t(cd.x) * cd.y));
    // SSCNet: std::accumulate(..., 0.0) / size, a double sum in x, y, z loop order.
    double sum = 0.0;
    for (int tx = x * factor; tx < (x + 1) * factor; ++tx)
      for (int ty = y * factor; ty < (y + 1) * factor; ++ty)
        for (int tz = z * factor; tz < (z + 1) * factor; ++tz) sum += unflipped.data[size_t(fd.index(tx, ty, tz))];
    out.data[size_t(i)] = static_cast<float>(sum / block);
  }
  return out;
}

LabelVolume scene_labels(const LabelVolume& raw36, int factor, int rank, const Taxonomy& taxonomy) {
  if (rank < 1 || rank > 4) throw Error("rank must be 1..4, got " + std::to_string(rank));
  LabelVolume l = raw36;
  map36to12_inplace(l);
  if (factor != 1) l = downsample_labels(l, factor);
  taxonomy.cast_inplace(l, rank);
  return l;
}

}  // namespace ssc
