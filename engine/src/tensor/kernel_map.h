// Kernel maps (neighbour tables), output-stationary: for output row o and
// kernel offset k (k = (kz*ks + ky)*ks + kx, x fastest, the PyTorch weight
// order), the input row that contributes, or -1 (outside the grid, i.e. zero
// padding, or an inactive voxel, i.e. a zero feature).
//
//   forward:    input voxel  = out * stride - padding + k * dilation   (conv, pool)
//   transposed: output voxel = in  * stride - padding + k * dilation   (deconv)
//               so input = (out + padding - k*dilation) / stride when exact.
//
// A map depends only on (input set, output set, geometry), so it is built once
// and shared by every layer with the same key (KernelMapCache). Tables are
// handed out in row ranges through one interface: a sparse map stores its
// table (unless it would pass the size limit, then it recomputes ranges from
// the hash grid); a map between full grids never stores anything and computes
// any range by index arithmetic, which is as fast as reading a table.
#pragma once
#include <cstdint>
#include <array>
#include <map>
#include <memory>
#include <mutex>
#include <tuple>
#include <vector>

#include "tensor/coord_set.h"
#include "tensor/huge_alloc.h"

namespace ssc::engine {

struct MapGeometry {
  int kernel = 1, stride = 1, dilation = 1, padding = 0;
  bool transposed = false;
  int volume() const { return kernel * kernel * kernel; }
  friend bool operator==(const MapGeometry&, const MapGeometry&) = default;
  auto key() const { return std::tuple(kernel, stride, dilation, padding, transposed); }
};

// Output extent along one axis (PyTorch's formula, output_padding 0).
int64_t map_output_extent(int64_t in, const MapGeometry& g);
GridDims map_output_dims(GridDims in, const MapGeometry& g);

class KernelMap {
 public:
  // Tables larger than this are not stored but recomputed per range.
  static constexpr int64_t kDefaultStoreLimitBytes = int64_t(256) << 20;

  // A stored table is filled by `threads` OpenMP threads (fixed row chunks:
  // the table does not depend on the count).
  KernelMap(CoordSetPtr in, CoordSetPtr out, MapGeometry g, int64_t store_limit_bytes = kDefaultStoreLimitBytes,
            int threads = 1);

  const CoordSet& input() const { return *in_; }
  const CoordSet& output() const { return *out_; }
  const MapGeometry& geometry() const { return g_; }
  int volume() const { return g_.volume(); }
  int64_t rows() const { return out_->size(); }
  bool stored() const { return !table_.empty(); }
  // K == 1 and entry o is o for every row: the conv can read its input directly.
  bool identity() const { return identity_; }

  // Entries of rows [begin, end): a pointer into the stored table, or `scratch`
  // (which must hold (end - begin) * volume() entries) filled on the spot.
  const int32_t* range(int64_t begin, int64_t end, int32_t* scratch) const {
    if (!table_.empty()) return table_.data() + begin * volume();
    fill(begin, end, scratch);
    return scratch;
  }
  void fill(int64_t begin, int64_t end, int32_t* dst) const;
  // Entries that name an input row (>= 0) over the whole table: the taps a
  // conv through this map actually multiplies (profiling). Between full grids
  // it is counted per axis (validity is separable), otherwise by reading rows.
  int64_t present_entries() const;

 private:
  CoordSetPtr in_, out_;
  MapGeometry g_;
  std::vector<int32_t, HugeAlloc<int32_t>> table_;
  std::vector<int32_t> taps_[3];  // x, y, z: [out coordinate][tap] -> input coordinate or -1
  std::vector<int32_t> delta_;    // forward maps into full/dense-lookup inputs: tap -> linear offset
  bool identity_ = false;
};

using KernelMapPtr = std::shared_ptr<const KernelMap>;

// Thread-safe cache keyed by (input set id, output set id, geometry). Holding
// the sets alive through the maps keeps the ids unique.
class KernelMapCache {
 public:
  KernelMapPtr get(const CoordSetPtr& in, const CoordSetPtr& out, const MapGeometry& g, int threads = 1);
  size_t size() const;
  size_t builds() const { return builds_; }

 private:
  mutable std::mutex mutex_;
  std::map<std::tuple<uint64_t, uint64_t, std::tuple<int, int, int, int, bool>>, KernelMapPtr> maps_;
  size_t builds_ = 0;
};

}  // namespace ssc::engine
