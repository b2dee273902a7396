// Run-time instruction-set detection for the convolution kernels, so that one
// binary uses AVX-512 where the CPU (and the OS, through XCR0) supports it and
// falls back to AVX2+FMA or the portable path elsewhere.
//
// SSC_ISA=avx512|avx2|portable (environment) caps the choice for tests and
// benchmarks. Asking for an ISA the machine lacks, or an unknown name, is an
// ssc::Error naming the variable and the value.
#pragma once
#include <string>

namespace ssc::engine {

enum class Isa { portable = 0, avx2 = 1, avx512 = 2 };

struct CpuFeatures {
  bool avx2_fma = false;     // AVX2 + FMA, with YMM state enabled by the OS
  bool avx512 = false;       // AVX-512 F/BW/VL/DQ, with ZMM/opmask state enabled by the OS
  bool avx512_bf16 = false;  // AVX512_BF16 (reported only; no kernel uses it yet)
};

// What this CPU supports (queried once).
const CpuFeatures& cpu_features();
// The best ISA this CPU supports.
Isa best_isa();
bool isa_supported(Isa isa);
// best_isa() capped by SSC_ISA, read once per process.
Isa selected_isa();
// Parses "avx512" / "avx2" / "portable"; anything else is an ssc::Error.
Isa parse_isa(const std::string& name);
const char* isa_name(Isa isa);

}  // namespace ssc::engine
