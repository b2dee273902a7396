// Active voxel sets: a hash grid of exact packed coordinates (sparse) or the
// whole grid (dense, no hash at all). Rows of a feature matrix are numbered in
// the set's row order, which is always increasing linear voxel index, so a
// dense set's row r is voxel r and every set has a canonical, deterministic order.
#pragma once
#include <cstddef>  // before volume.h, which uses size_t without it
#include <cstdint>
#include <memory>
#include <vector>

#include "ssc/formats/volume.h"
#include "tensor/huge_alloc.h"

namespace ssc::engine {

struct Coord {
  int32_t x = 0, y = 0, z = 0;
  friend bool operator==(const Coord&, const Coord&) = default;
};

// 21 bits per axis, so the packed key is exact (no two coordinates share a key).
inline constexpr int kCoordBits = 21;
inline constexpr int32_t kMaxAxis = (1 << kCoordBits) - 1;
inline uint64_t pack_coord(int32_t x, int32_t y, int32_t z) {
  return (uint64_t(uint32_t(z)) << (2 * kCoordBits)) | (uint64_t(uint32_t(y)) << kCoordBits) | uint64_t(uint32_t(x));
}

// Open addressing with linear probing. The stored key is the packed coordinate
// itself; the hash only picks the first slot, so lookups can never confuse two
// coordinates. Load factor <= 1/2.
class HashGrid {
 public:
  HashGrid() = default;
  explicit HashGrid(size_t expected) { reserve(expected); }
  void reserve(size_t expected);
  // Inserts key -> value; returns false (and changes nothing) if the key is present.
  bool insert(uint64_t key, int32_t value);
  // The value for key, or -1.
  int32_t find(uint64_t key) const {
    if (keys_.empty()) return -1;
    for (uint64_t slot = hash(key) & mask_;; slot = (slot + 1) & mask_) {
      const uint64_t k = keys_[slot];
      if (k == key) return values_[slot];
      if (k == kEmpty) return -1;
    }
  }
  size_t size() const { return size_; }
  size_t capacity() const { return keys_.size(); }

  static constexpr uint64_t kEmpty = ~uint64_t(0);  // never a valid packed key (bit 63 unused)
  static uint64_t hash(uint64_t k) {                  // splitmix64 finaliser
    k ^= k >> 30;
    k *= 0xbf58476d1ce4e5b9ull;
    k ^= k >> 27;
    k *= 0x94d049bb133111ebull;
    return k ^ (k >> 31);
  }

 private:
  void grow();
  std::vector<uint64_t> keys_;
  std::vector<int32_t> values_;
  uint64_t mask_ = 0;
  size_t size_ = 0;
};

class CoordSet {
 public:
  // Sparse sets on grids up to this many voxels find rows through a dense
  // table (one int32 per voxel: 33 MB for 240x144x240) instead of the hash
  // grid: one load instead of a hash and a probe, which is what makes
  // building kernel maps for a new frustum region cheap. Larger grids hash.
  static constexpr int64_t kDenseLookupVoxels = int64_t(1) << 24;
  enum class Lookup { automatic, hash };  // hash: force the hash grid (tests)

  // Every voxel of the grid; row = linear index.
  static std::shared_ptr<const CoordSet> full(GridDims dims);
  // Voxels whose mask byte is non-zero (mask has dims.count() bytes). A mask
  // with every voxel set gives a full set.
  static std::shared_ptr<const CoordSet> from_mask(GridDims dims, const uint8_t* mask,
                                                   Lookup lookup = Lookup::automatic);
  // Explicit coordinates; out-of-grid or duplicate coordinates are ssc::Error.
  // Rows are re-ordered by linear index.
  static std::shared_ptr<const CoordSet> from_coords(GridDims dims, std::vector<Coord> coords);

  GridDims dims() const { return dims_; }
  bool is_full() const { return full_; }
  int64_t size() const { return full_ ? dims_.count() : int64_t(linear_.size()); }
  uint64_t id() const { return id_; }  // unique per instance: the kernel-map cache key

  int64_t linear(int64_t row) const { return full_ ? row : linear_[size_t(row)]; }
  Coord coord(int64_t row) const {
    const int64_t l = linear(row);
    const int64_t xy = int64_t(dims_.x) * dims_.y;
    return Coord{int32_t(l % dims_.x), int32_t((l / dims_.x) % dims_.y), int32_t(l / xy)};
  }
  // Row of voxel (x, y, z), or -1 if it is outside the grid or inactive.
  int32_t find(int32_t x, int32_t y, int32_t z) const {
    if (!dims_.contains(x, y, z)) return -1;
    if (full_) return int32_t(dims_.index(x, y, z));
    if (!rows_.empty()) return rows_[size_t(dims_.index(x, y, z))];
    return hash_.find(pack_coord(x, y, z));
  }
  // find() for a voxel known to be inside the grid, with its linear index.
  int32_t find_in_grid(int64_t index, int32_t x, int32_t y, int32_t z) const {
    if (full_) return int32_t(index);
    if (!rows_.empty()) return rows_[size_t(index)];
    return hash_.find(pack_coord(x, y, z));
  }
  // Row of the voxel with this linear index (inside the grid); full sets and
  // sets with a dense lookup only.
  int32_t row_of_index(int64_t index) const { return full_ ? int32_t(index) : rows_[size_t(index)]; }
  // Non-zero byte per active voxel, dims.count() bytes.
  std::vector<uint8_t> mask() const;
  bool same_voxels(const CoordSet& other) const;
  bool dense_lookup() const { return !rows_.empty(); }

 private:
  CoordSet() = default;
  static void check_dims(GridDims dims);
  GridDims dims_{};
  bool full_ = false;
  std::vector<int64_t, HugeAlloc<int64_t>> linear_;  // sparse only, increasing
  HashGrid hash_;                // sparse, large grids: packed coord -> row
  std::vector<int32_t, HugeAlloc<int32_t>> rows_;  // sparse, grids <= kDenseLookupVoxels: voxel -> row or -1
  void index_rows(Lookup lookup);
  uint64_t id_ = 0;
};

using CoordSetPtr = std::shared_ptr<const CoordSet>;

}  // namespace ssc::engine
