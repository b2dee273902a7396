#include "kernels/cpu_features.h"

#include "kernels/conv_dispatch.h"

#include <cpuid.h>

#include <cstdint>
#include <cstdlib>

#include "ssc/formats/error.h"

namespace ssc::engine {

namespace {

uint64_t read_xcr0() {
  uint32_t lo = 0, hi = 0;
  // xgetbv with ecx = 0; only valid when CPUID reports OSXSAVE (checked by the caller).
  __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
  return (uint64_t(hi) << 32) | lo;
}

CpuFeatures detect() {
  CpuFeatures f;
#if defined(__x86_64__) || defined(__i386__)
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  if (!__get_cpuid(1, &eax, &ebx, &ecx, &edx)) return f;
  const bool osxsave = (ecx >> 27) & 1u;
  const bool fma = (ecx >> 12) & 1u;
  const bool avx = (ecx >> 28) & 1u;
  if (!osxsave || !avx) return f;
  const uint64_t xcr0 = read_xcr0();
  const bool ymm_state = (xcr0 & 0x6) == 0x6;            // SSE + AVX state
  const bool zmm_state = ymm_state && (xcr0 & 0xe0) == 0xe0;  // opmask + ZMM_Hi256 + Hi16_ZMM
  if (__get_cpuid_max(0, nullptr) < 7) return f;
  __cpuid_count(7, 0, eax, ebx, ecx, edx);
  const bool avx2 = (ebx >> 5) & 1u;
  const bool avx512f = (ebx >> 16) & 1u, avx512dq = (ebx >> 17) & 1u;
  const bool avx512bw = (ebx >> 30) & 1u, avx512vl = (ebx >> 31) & 1u;
  f.avx2_fma = ymm_state && avx2 && fma;
  f.avx512 = f.avx2_fma && zmm_state && avx512f && avx512dq && avx512bw && avx512vl;
  unsigned a1 = 0, b1 = 0, c1 = 0, d1 = 0;
  __cpuid_count(7, 1, a1, b1, c1, d1);
  f.avx512_bf16 = f.avx512 && ((a1 >> 5) & 1u);
#endif
  return f;
}

}  // namespace

const CpuFeatures& cpu_features() {
  static const CpuFeatures f = detect();
  return f;
}

bool isa_supported(Isa isa) {
  switch (isa) {
    case Isa::portable: return true;
    case Isa::avx2: return cpu_features().avx2_fma;
    case Isa::avx512: return cpu_features().avx512;
  }
  return false;
}

Isa best_isa() {
  if (isa_supported(Isa::avx512)) return Isa::avx512;
  if (isa_supported(Isa::avx2)) return Isa::avx2;
  return Isa::portable;
}

Isa parse_isa(const std::string& name) {
  if (name == "avx512") return Isa::avx512;
  if (name == "avx2") return Isa::avx2;
  if (name == "portable") return Isa::portable;
  fail("SSC_ISA", "unknown instruction set '" + name + "' (expected avx512, avx2 or portable)");
}

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::portable: return "portable";
    case Isa::avx2: return "avx2";
    case Isa::avx512: return "avx512";
  }
  return "?";
}

Isa selected_isa() {
  static const Isa chosen = [] {
    const char* env = std::getenv("SSC_ISA");
    if (!env || !*env) return best_isa();
    const Isa want = parse_isa(env);
    if (!isa_supported(want))
      fail("SSC_ISA", std::string("this CPU does not support ") + isa_name(want) + " (best: " + isa_name(best_isa()) + ")");
    return want;
  }();
  return chosen;
}

}  // namespace ssc::engine

namespace ssc::engine {

ConvKernelFn conv_kernel_for(Isa isa) {
  if (!isa_supported(isa)) fail("conv_kernel", std::string("this CPU does not support ") + isa_name(isa));
  switch (isa) {
    case Isa::avx512: return &conv_kernel_avx512;
    case Isa::avx2: return &conv_kernel_avx2;
    case Isa::portable: break;
  }
  return &conv_kernel;
}

ConvKernelFn conv_kernel_fast() {
  static const ConvKernelFn f = [] {
    const Isa isa = selected_isa();
    return isa == Isa::portable ? ConvKernelFn(nullptr) : conv_kernel_for(isa);
  }();
  return f;
}

}  // namespace ssc::engine
