// Feature matrices: rows = active voxels (in their CoordSet's row order),
// channels contiguous. A view may be a channel slice of a wider matrix
// (stride > channels), which is how concat avoids copies.
#pragma once
#include <cstdint>
#include <vector>

#include "tensor/coord_set.h"

namespace ssc::engine {

struct FeatureView {
  float* data = nullptr;
  int64_t rows = 0;
  int channels = 0;
  int64_t stride = 0;
  float* row(int64_t r) const { return data + r * stride; }
};

struct ConstFeatureView {
  const float* data = nullptr;
  int64_t rows = 0;
  int channels = 0;
  int64_t stride = 0;
  ConstFeatureView() = default;
  ConstFeatureView(const float* d, int64_t r, int c, int64_t s) : data(d), rows(r), channels(c), stride(s) {}
  ConstFeatureView(const FeatureView& v) : data(v.data), rows(v.rows), channels(v.channels), stride(v.stride) {}
  const float* row(int64_t r) const { return data + r * stride; }
};

// An owning sparse tensor: the test and API currency.
struct SparseTensor {
  CoordSetPtr set;
  int channels = 0;
  std::vector<float> features;  // set->size() x channels

  SparseTensor() = default;
  SparseTensor(CoordSetPtr s, int c) : set(std::move(s)), channels(c), features(size_t(set->size() * c), 0.f) {}
  int64_t rows() const { return set->size(); }
  float* row(int64_t r) { return features.data() + r * channels; }
  const float* row(int64_t r) const { return features.data() + r * channels; }
  FeatureView view() { return {features.data(), rows(), channels, channels}; }
  ConstFeatureView view() const { return {features.data(), rows(), channels, channels}; }
};

// Dense NCDHW [channels][z][y][x] <-> rows. Inactive voxels become `fill`.
// threads > 1: split over fixed row chunks (each voxel written by one thread).
void gather_dense(const float* dense, int channels, const CoordSet& set, FeatureView out, int threads = 1);
void scatter_dense(ConstFeatureView in, const CoordSet& set, float* dense, float fill, int threads = 1);
// scatter_dense with fill 0 that also writes 0 where keep[voxel] is 0 (keep:
// set.dims().count() bytes, or null for none): one pass over the dense
// volume, each voxel written once, by one thread.
void scatter_dense_kept(ConstFeatureView in, const CoordSet& set, const uint8_t* keep, float* dense, int threads = 1);
// scatter_dense_kept at the listed voxels only (increasing linear indices),
// for a dense volume that is already 0 everywhere else. Full sets and sets
// with a dense lookup only.
void scatter_dense_at(ConstFeatureView in, const CoordSet& set, const uint8_t* keep, const std::vector<int32_t>& voxels,
                      float* dense, int threads = 1);

}  // namespace ssc::engine
