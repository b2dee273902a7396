// Dense voxel volumes in SSCNet's linear order.
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace ssc {

// Grid size in voxels. SSCNet's linear index is (z*y_size + y)*x_size + x
// (x fastest); grid y is height. As a C-order array the shape is (z, y, x).
struct GridDims {
  int x = 0, y = 0, z = 0;
  int64_t count() const { return int64_t(x) * y * z; }
  int64_t index(int ix, int iy, int iz) const { return (int64_t(iz) * y + iy) * x + ix; }
  bool contains(int ix, int iy, int iz) const {
    return ix >= 0 && iy >= 0 && iz >= 0 && ix < x && iy < y && iz < z;
  }
  friend bool operator==(const GridDims&, const GridDims&) = default;
};

// "XxYxZ", as errors and tables print a grid.
inline std::string dims_text(const GridDims& d) {
  return std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z);
}

inline constexpr GridDims kGrid240{240, 144, 240};  // 0.02 m voxels, the SSCNet input grid
inline constexpr GridDims kGrid60{60, 36, 60};      // 0.08 m voxels, the label / output grid

namespace detail {
// Advises the whole 2 MiB pages inside [p, p + bytes) to transparent huge
// pages; a no-op for ranges that hold none. Done before the first touch, a
// fresh buffer then faults in one page per 2 MiB instead of one per 4 KiB
// (about 10 us each on the project's VMs: 8 MiB of labels cost ~20 ms).
void advise_huge_pages(const void* p, size_t bytes) noexcept;
// Grows v's capacity to n elements and advises it before resize or assign
// touch it (a non-empty v's old elements are copied first: those pages are
// touched before the advice, so it pays off for fresh vectors).
template <class T>
void reserve_huge(std::vector<T>& v, size_t n) {
  if (v.capacity() >= n) return;
  v.reserve(n);
  advise_huge_pages(v.data(), n * sizeof(T));
}
}  // namespace detail

template <class T>
struct Volume {
  GridDims dims;
  std::vector<T> data;

  Volume() = default;
  Volume(GridDims d, T fill) : dims(d) {
    detail::reserve_huge(data, static_cast<size_t>(d.count()));
    data.assign(static_cast<size_t>(d.count()), fill);
  }
  T& at(int x, int y, int z) { return data[static_cast<size_t>(dims.index(x, y, z))]; }
  const T& at(int x, int y, int z) const { return data[static_cast<size_t>(dims.index(x, y, z))]; }
};

using LabelVolume = Volume<uint8_t>;  // class ids; 255 = outside the room
using FloatVolume = Volume<float>;    // F-TSDF, codes, probabilities

}  // namespace ssc
