// ssc::detail::advise_huge_pages (declared in ssc/formats/volume.h).
#include <sys/mman.h>

#include <cstdint>

#include "ssc/formats/volume.h"

namespace ssc::detail {

void advise_huge_pages(const void* p, size_t bytes) noexcept {
  constexpr uintptr_t kHuge = uintptr_t(2) << 20;
  const uintptr_t a = reinterpret_cast<uintptr_t>(p);
  const uintptr_t lo = (a + kHuge - 1) & ~(kHuge - 1), hi = (a + bytes) & ~(kHuge - 1);
  if (p == nullptr || hi <= lo) return;
  // Advice only: where the kernel declines, the pages stay 4 KiB.
  (void)madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_HUGEPAGE);
}

}  // namespace ssc::detail
