// The FMA-peak probe shared by `ssc bench` and bench_conv (ssc/fma_peak.h).
#include "ssc/fma_peak.h"

#include <immintrin.h>
#include <omp.h>
#include <time.h>

#include <algorithm>
#include <chrono>

#include "kernels/cpu_features.h"

namespace ssc {

namespace {

__attribute__((target("avx512f,fma"))) float fma_loop_512(int64_t iters) {
  __m512 acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm512_set1_ps(float(j) * 1e-3f);
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (int64_t i = 0; i < iters; ++i) {
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_fmadd_ps(acc[j], a, b);
  }
  __m512 s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm512_add_ps(s, acc[j]);
  alignas(64) float t[16];
  _mm512_store_ps(t, s);
  return t[0] + t[15];
}

__attribute__((target("avx2,fma"))) float fma_loop_256(int64_t iters) {
  __m256 acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm256_set1_ps(float(j) * 1e-3f);
  const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
  for (int64_t i = 0; i < iters; ++i) {
#pragma GCC unroll 12
    for (int j = 0; j < 12; ++j) acc[j] = _mm256_fmadd_ps(acc[j], a, b);
  }
  alignas(32) float t[8];
  __m256 s = acc[0];
  for (int j = 1; j < 12; ++j) s = _mm256_add_ps(s, acc[j]);
  _mm256_store_ps(t, s);
  return t[0] + t[7];
}

double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

volatile float g_sink = 0.f;  // keeps the loops' results alive

}  // namespace

FmaPeak measure_fma_peak(int threads, FmaWidth width, int64_t iters, int reps) {
  using engine::Isa;
  FmaPeak best;
  best.threads = std::max(1, threads);
  const bool has512 = engine::isa_supported(Isa::avx512), has256 = engine::isa_supported(Isa::avx2);
  bool wide = false;
  if (width == FmaWidth::avx512) {
    if (!has512) return best;
    wide = true;
  } else if (width == FmaWidth::avx2) {
    if (!has256) return best;
  } else {
    if (!has512 && !has256) return best;
    wide = has512;
  }
  best.bits = wide ? 512 : 256;
  const int th = best.threads;
  const double flops = double(iters) * (wide ? 16 * 16 : 12 * 8) * 2.0 * th;
  for (int rep = 0; rep < std::max(1, reps); ++rep) {
    const auto t0 = std::chrono::steady_clock::now();
    const double c0 = cpu_seconds();
#pragma omp parallel num_threads(th)
    {
      const float s = wide ? fma_loop_512(iters) : fma_loop_256(iters);
#pragma omp critical
      g_sink = g_sink + s;
    }
    const double cpu = (cpu_seconds() - c0) / th;
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (wall > 0) best.wall_gflops = std::max(best.wall_gflops, flops / wall * 1e-9);
    if (cpu > 0) best.cpu_gflops = std::max(best.cpu_gflops, flops / cpu * 1e-9);
  }
  return best;
}

}  // namespace ssc
