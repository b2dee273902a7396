// An allocator for large arrays: blocks of at least From bytes are 2 MiB
// aligned and advised to transparent huge pages, so that their first touch
// faults in one page per 2 MiB instead of one per 4 KiB (~10 us each on these
// machines: a fresh 1 MiB buffer costs 3-4 ms, as a huge page 0.2-0.4 ms).
// Smaller blocks are 64-byte (cache-line) aligned. Stateless: all instances
// are equal; every block is released with std::free.
// The per-plan arrays (neighbour tables, row lookups, voxel lists) use the
// 4 MiB default; ScratchAlloc (1 MiB) serves the per-frame buffers a
// single-frame run touches once (outputs, region scratch), where rounding up to
// 2 MiB costs at most 1 MiB per buffer.
#pragma once
#include <cstddef>
#include <cstdlib>
#include <new>
#include <vector>

#include "ssc/formats/volume.h"  // ssc::detail::advise_huge_pages

namespace ssc::engine {

template <class T, size_t From = (size_t(4) << 20)>
struct HugeAlloc {
  using value_type = T;
  template <class U>
  struct rebind {
    using other = HugeAlloc<U, From>;
  };
  static constexpr size_t kHugeFrom = From;
  static constexpr size_t kHugePage = size_t(2) << 20;
  HugeAlloc() = default;
  template <class U>
  HugeAlloc(const HugeAlloc<U, From>&) noexcept {}
  T* allocate(size_t n) {
    const size_t bytes = n * sizeof(T);
    void* p = nullptr;
    if (bytes >= kHugeFrom) {
      // The advice covers whole 2 MiB pages: a range ending inside one (the
      // requested bytes) leaves that page out of the huge-page VMA.
      const size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
      p = std::aligned_alloc(kHugePage, rounded);
      if (p) ssc::detail::advise_huge_pages(p, rounded);  // the one rule (formats/src/huge_pages.cpp)
    } else {
      p = std::aligned_alloc(64, (bytes + 63) / 64 * 64 + (bytes ? 0 : 64));
    }
    if (!p) throw std::bad_alloc();
    return static_cast<T*>(p);
  }
  void deallocate(T* p, size_t) noexcept { std::free(p); }
  template <class U>
  bool operator==(const HugeAlloc<U, From>&) const noexcept { return true; }
};

template <class T>
using ScratchAlloc = HugeAlloc<T, (size_t(1) << 20)>;
template <class T>
using ScratchVector = std::vector<T, ScratchAlloc<T>>;

}  // namespace ssc::engine
