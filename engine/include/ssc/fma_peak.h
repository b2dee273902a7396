// This machine's fp32 FMA peak, measured: a loop of independent FMAs (16
// accumulators of 512 bits, or 12 of 256 bits) on `threads` OpenMP threads,
// best of `reps` runs of `iters` iterations (~0.1 s each at the defaults).
// `ssc bench` and `bench_conv` measure the peak they compare against with
// this one function, so their "fraction of peak" figures are comparable.
//
//   ssc::FmaPeak p = ssc::measure_fma_peak(2);  // p.cpu_gflops: by CPU time
#pragma once
#include <cstdint>

namespace ssc {

enum class FmaWidth { widest, avx512, avx2 };

struct FmaPeak {
  double wall_gflops = 0;  // FLOPs (2 per lane per FMA) / wall time, all threads together
  double cpu_gflops = 0;   // the same over process CPU time / threads: what the cores did
                           // when they ran, steadier on a loaded machine
  int threads = 0;
  int bits = 0;            // 512, 256, or 0 when the CPU has neither (both figures 0)
};

// widest = 512-bit when the CPU and OS support AVX-512, else 256-bit (AVX2+FMA),
// else nothing is run. Asking for a width the CPU lacks gives bits = 0.
FmaPeak measure_fma_peak(int threads, FmaWidth width = FmaWidth::widest, int64_t iters = 10'000'000, int reps = 5);

}  // namespace ssc
