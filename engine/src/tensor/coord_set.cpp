#include "tensor/coord_set.h"

#include <algorithm>
#include <atomic>
#include <string>

#include "ssc/formats/error.h"

namespace ssc::engine {

static uint64_t next_set_id() {
  static std::atomic<uint64_t> counter{1};
  return counter.fetch_add(1);
}

void HashGrid::reserve(size_t expected) {
  size_t cap = 16;
  while (cap < 2 * expected + 2) cap *= 2;
  if (cap <= keys_.size()) return;
  std::vector<uint64_t> old_keys = std::move(keys_);
  std::vector<int32_t> old_values = std::move(values_);
  keys_.assign(cap, kEmpty);
  values_.assign(cap, -1);
  mask_ = cap - 1;
  size_ = 0;
  for (size_t i = 0; i < old_keys.size(); ++i)
    if (old_keys[i] != kEmpty) insert(old_keys[i], old_values[i]);
}

void HashGrid::grow() { reserve(keys_.size() ? keys_.size() : 8); }

bool HashGrid::insert(uint64_t key, int32_t value) {
  if (key == kEmpty) throw Error("hash grid: the reserved key cannot be inserted");
  if (2 * (size_ + 1) > keys_.size()) grow();
  for (uint64_t slot = hash(key) & mask_;; slot = (slot + 1) & mask_) {
    if (keys_[slot] == key) return false;
    if (keys_[slot] == kEmpty) {
      keys_[slot] = key;
      values_[slot] = value;
      ++size_;
      return true;
    }
  }
}

void CoordSet::check_dims(GridDims dims) {
  if (dims.x <= 0 || dims.y <= 0 || dims.z <= 0 || dims.x > kMaxAxis || dims.y > kMaxAxis || dims.z > kMaxAxis ||
      dims.count() > int64_t(INT32_MAX))
    throw Error("coordinate set: grid " + dims_text(dims) + " is empty or too large (at most 2^31-1 voxels)");
}

CoordSetPtr CoordSet::full(GridDims dims) {
  check_dims(dims);
  auto s = std::shared_ptr<CoordSet>(new CoordSet());
  s->dims_ = dims;
  s->full_ = true;
  s->id_ = next_set_id();
  return s;
}

void CoordSet::index_rows(Lookup lookup) {
  if (lookup == Lookup::automatic && dims_.count() <= kDenseLookupVoxels) {
    rows_.assign(size_t(dims_.count()), -1);
    for (size_t r = 0; r < linear_.size(); ++r) rows_[size_t(linear_[r])] = int32_t(r);
    return;
  }
  hash_.reserve(linear_.size());
  for (size_t r = 0; r < linear_.size(); ++r) {
    const Coord c = coord(int64_t(r));
    hash_.insert(pack_coord(c.x, c.y, c.z), int32_t(r));
  }
}

CoordSetPtr CoordSet::from_mask(GridDims dims, const uint8_t* mask, Lookup lookup) {
  check_dims(dims);
  const int64_t n = dims.count();
  int64_t active = 0;
  for (int64_t i = 0; i < n; ++i) active += mask[i] != 0;
  if (active == n) return full(dims);
  auto s = std::shared_ptr<CoordSet>(new CoordSet());
  s->dims_ = dims;
  s->id_ = next_set_id();
  s->linear_.reserve(size_t(active));
  for (int64_t i = 0; i < n; ++i)
    if (mask[i]) s->linear_.push_back(i);
  s->index_rows(lookup);
  return s;
}

CoordSetPtr CoordSet::from_coords(GridDims dims, std::vector<Coord> coords) {
  check_dims(dims);
  std::vector<int64_t> lin;
  lin.reserve(coords.size());
  for (const Coord& c : coords) {
    if (!dims.contains(c.x, c.y, c.z))
      throw Error("coordinate set: voxel (" + std::to_string(c.x) + "," + std::to_string(c.y) + "," +
                  std::to_string(c.z) + ") is outside the grid");
    lin.push_back(dims.index(c.x, c.y, c.z));
  }
  std::sort(lin.begin(), lin.end());
  if (std::adjacent_find(lin.begin(), lin.end()) != lin.end())
    throw Error("coordinate set: a voxel is listed twice");
  if (int64_t(lin.size()) == dims.count()) return full(dims);
  auto s = std::shared_ptr<CoordSet>(new CoordSet());
  s->dims_ = dims;
  s->id_ = next_set_id();
  s->linear_.assign(lin.begin(), lin.end());
  s->index_rows(Lookup::automatic);
  return s;
}

std::vector<uint8_t> CoordSet::mask() const {
  std::vector<uint8_t> m(size_t(dims_.count()), full_ ? 1 : 0);
  if (!full_)
    for (int64_t l : linear_) m[size_t(l)] = 1;
  return m;
}

bool CoordSet::same_voxels(const CoordSet& o) const {
  if (!(dims_ == o.dims_)) return false;
  if (full_ || o.full_) return full_ == o.full_;
  return linear_ == o.linear_;
}

}  // namespace ssc::engine
