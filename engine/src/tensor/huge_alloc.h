// An allocator for the large per-plan arrays (neighbour tables, row lookups,
// voxel lists): blocks of 4 MiB and more are 2 MiB aligned and advised to
// transparent huge pages, so a new frustum plan faults in one page per 2 MiB
// instead of one per 4 KiB (~10 us each on these machines). Smaller blocks are
// plain malloc. Stateless: all instances are equal.
#pragma once
#include <sys/mman.h>

#include <cstddef>
#include <cstdlib>
#include <new>

namespace ssc::engine {

template <class T>
struct HugeAlloc {
  using value_type = T;
  static constexpr size_t kHugeFrom = size_t(4) << 20;
  static constexpr size_t kHugePage = size_t(2) << 20;
  HugeAlloc() = default;
  template <class U>
  HugeAlloc(const HugeAlloc<U>&) noexcept {}
  T* allocate(size_t n) {
    const size_t bytes = n * sizeof(T);
    void* p = nullptr;
    if (bytes >= kHugeFrom) {
      p = std::aligned_alloc(kHugePage, (bytes + kHugePage - 1) / kHugePage * kHugePage);
      if (p) madvise(p, bytes, MADV_HUGEPAGE);
    } else {
      p = std::malloc(bytes ? bytes : 1);
    }
    if (!p) throw std::bad_alloc();
    return static_cast<T*>(p);
  }
  void deallocate(T* p, size_t) noexcept { std::free(p); }
  template <class U>
  bool operator==(const HugeAlloc<U>&) const noexcept { return true; }
};

}  // namespace ssc::engine
