// AVX2+FMA implementation of the conv_kernel contract (see conv_kernel.h), the
// fallback for CPUs without AVX-512. Same structure as conv_avx512.cpp (read
// its header for the design): output-stationary MR x NV register tiles of ymm
// accumulators (12 of the 16 ymm registers), fused bias / residual / ReLU on
// store, masked channel tails (vmaskmov), and a stack panel of the gathered
// input rows in 8-float chunks, with offsets where the whole micro-tile is -1
// dropped; for cin == 1 a pair is 8 consecutive offsets filled by a gather.
//
//   cout <= 8:  MR=12, NV=1    cout <= 16: MR=6, NV=2
//   cout <= 24: MR=4,  NV=3    otherwise:  MR=6, NV=2 (16-channel blocks)
//
// Compiled for AVX2 via #pragma GCC target after all standard headers, in an
// anonymous namespace, so nothing AVX2-only leaks to other callers.
#include <immintrin.h>

#include <cstdint>

#include "kernels/conv_dispatch.h"

#pragma GCC push_options
#pragma GCC target("avx2,fma")

namespace ssc::engine {
namespace {

#include "kernels/rows_gather.h"

constexpr int kChunk = 8;          // panel row width in floats (one ymm)
constexpr int kPanelFloats = 6144;  // 24 KiB on the stack
constexpr int kMaxPairs = kPanelFloats / (4 * kChunk);

struct Pair {
  const float* w;  // packed weights at (k, i0): w + i*cout + c
  int n;           // reduction terms in this pair (<= 8)
};

inline int64_t min64(int64_t x, int64_t y) { return x < y ? x : y; }
inline __m256i low_mask(int n) {
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

template <int MR>
struct PanelFill {
  const ConvKernelArgs& a;
  int64_t o0;
  int rows;
  int k = 0, c = 0;

  bool done() const { return k >= a.K; }

  int fill(float* panel, Pair* pairs, int max_pairs) {
    if (a.cin == 1 && a.nbr) return fill_cin1(panel, pairs, max_pairs);
    const int cin = a.cin, K = a.K;
    const int nchunk = (cin + kChunk - 1) / kChunk;
    int np = 0;
    while (k < K && np < max_pairs) {
      const float* src[MR];
      bool any = false;
#pragma GCC unroll 32
      for (int t = 0; t < MR; ++t) {
        int64_t r = -1;
        if (t < rows) r = a.nbr ? int64_t(a.nbr[(o0 + t) * K + k]) : o0 + t;
        src[t] = r >= 0 ? a.in + r * a.in_stride : nullptr;
        any |= r >= 0;
      }
      if (!any) {
        ++k;
        c = 0;
        continue;
      }
      for (; c < nchunk && np < max_pairs; ++c) {
        const int n = cin - c * kChunk < kChunk ? cin - c * kChunk : kChunk;
        const __m256i m = low_mask(n);
        float* dst = panel + int64_t(np) * MR * kChunk;
#pragma GCC unroll 32
        for (int t = 0; t < MR; ++t) {
          const __m256 v = src[t] ? _mm256_maskload_ps(src[t] + c * kChunk, m) : _mm256_setzero_ps();
          _mm256_store_ps(dst + t * kChunk, v);
        }
        pairs[np++] = Pair{a.weights + (int64_t(k) * cin + c * kChunk) * a.cout, n};
      }
      if (c == nchunk) {
        ++k;
        c = 0;
      }
    }
    return np;
  }

  int fill_cin1(float* panel, Pair* pairs, int max_pairs) {
    const int K = a.K;
    int np = 0;
    while (k < K && np < max_pairs) {
      const int n = K - k < kChunk ? K - k : kChunk;
      const __m256i m = low_mask(n);
      float* dst = panel + int64_t(np) * MR * kChunk;
      int any = 0;
#pragma GCC unroll 32
      for (int t = 0; t < MR; ++t) {
        __m256 v = _mm256_setzero_ps();
        if (t < rows) {
          const int32_t* e = a.nbr + (o0 + t) * K + k;
          const __m256i idx = _mm256_maskload_epi32(e, m);
          const __m256i valid = _mm256_and_si256(m, _mm256_cmpgt_epi32(idx, _mm256_set1_epi32(-1)));
          any |= _mm256_movemask_ps(_mm256_castsi256_ps(valid));
          if (a.in_stride == 1) {
            v = _mm256_mask_i32gather_ps(v, a.in, idx, _mm256_castsi256_ps(valid), 4);
          } else {
            alignas(32) float tmp[kChunk] = {};
            for (int l = 0; l < n; ++l)
              if (e[l] >= 0) tmp[l] = a.in[int64_t(e[l]) * a.in_stride];
            v = _mm256_load_ps(tmp);
          }
        }
        _mm256_store_ps(dst + t * kChunk, v);
      }
      if (any) pairs[np++] = Pair{a.weights + int64_t(k) * a.cout, n};
      k += n;
    }
    return np;
  }
};

// acc[t][v] = bias (or 0) for the block's channels c0.., last vector masked by m.
template <int MR, int NV>
inline __attribute__((always_inline)) void init_acc(const ConvKernelArgs& a, int c0, __m256i m,
                                                    __m256 (&acc)[MR][NV]) {
  const __m256i full = _mm256_set1_epi32(-1);
  __m256 b[NV];
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) {
    const __m256i mv = v == NV - 1 ? m : full;
    b[v] = a.bias ? _mm256_maskload_ps(a.bias + c0 + 8 * v, mv) : _mm256_setzero_ps();
  }
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[t][v] = b[v];
}

// The single store of a micro-tile: + residual, ReLU, masked last vector.
template <int MR, int NV>
inline __attribute__((always_inline)) void store_acc(const ConvKernelArgs& a, int64_t o0, int rows, int c0,
                                                     __m256i m, const __m256 (&acc)[MR][NV]) {
  const __m256i full = _mm256_set1_epi32(-1);
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t) {
    if (t >= rows) break;
    float* o = a.out + (o0 + t) * a.out_stride + c0;
    const float* r = a.residual ? a.residual + (o0 + t) * a.residual_stride + c0 : nullptr;
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const __m256i mv = v == NV - 1 ? m : full;
      __m256 x = acc[t][v];
      if (r) x = _mm256_add_ps(x, _mm256_maskload_ps(r + 8 * v, mv));
      if (a.relu) x = _mm256_max_ps(x, _mm256_setzero_ps());
      _mm256_maskstore_ps(o + 8 * v, mv, x);
    }
  }
}

// acc[t][v] += sum_{i < n} b[t*RS + i] * w[i*cout + 8v ..] (RS: row stride of
// the broadcast source in floats): the FMA core of every path.
template <int MR, int NV, int RS>
inline __attribute__((always_inline)) void fma_terms(const float* b, const float* w, int n, int64_t cout, __m256i m,
                                                     __m256 (&acc)[MR][NV]) {
  for (int i = 0; i < n; ++i) {
    __m256 wv[NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV - 1; ++v) wv[v] = _mm256_loadu_ps(w + 8 * v);
    wv[NV - 1] = _mm256_maskload_ps(w + 8 * (NV - 1), m);
#pragma GCC unroll 32
    for (int t = 0; t < MR; ++t) {
      const __m256 x = _mm256_broadcast_ss(b + t * RS + i);
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[t][v] = _mm256_fmadd_ps(wv[v], x, acc[t][v]);
    }
    w += cout;
  }
}

template <int MR, int NV>
inline __attribute__((always_inline)) void accumulate(const float* panel, const Pair* pairs, int np, int64_t cout,
                                                      int c0, __m256i m, __m256 (&acc)[MR][NV]) {
  for (int p = 0; p < np; ++p)
    fma_terms<MR, NV, kChunk>(panel + int64_t(p) * MR * kChunk, pairs[p].w + c0, pairs[p].n, cout, m, acc);
}

template <int MR, int NV>
void tile_block(const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width, float* panel, Pair* pairs,
                int max_pairs, bool panel_ready, int ready_np) {
  const __m256i m = low_mask(width - 8 * (NV - 1));
  __m256 acc[MR][NV];
  init_acc<MR, NV>(a, c0, m, acc);
  if (panel_ready) {
    accumulate<MR, NV>(panel, pairs, ready_np, a.cout, c0, m, acc);
  } else {
    PanelFill<MR> f{a, o0, rows};
    while (!f.done()) {
      const int np = f.fill(panel, pairs, max_pairs);
      accumulate<MR, NV>(panel, pairs, np, a.cout, c0, m, acc);
    }
  }
  store_acc<MR, NV>(a, o0, rows, c0, m, acc);
}

template <int MR>
void block_dispatch(int nv, const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width, float* panel,
                    Pair* pairs, int max_pairs, bool ready, int np) {
  switch (nv) {
    case 1: return tile_block<MR, 1>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
    case 2:
      if constexpr (MR * 2 <= 12) return tile_block<MR, 2>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
      break;
    case 3:
      if constexpr (MR * 3 <= 12) return tile_block<MR, 3>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
      break;
  }
}

template <int MR, int NV>
void run(const ConvKernelArgs& a) {
  alignas(64) float panel[kPanelFloats];
  Pair pairs[kMaxPairs];
  const int max_pairs = kPanelFloats / (MR * kChunk);
  const int block = 8 * NV;
  const int64_t most_pairs = (a.cin == 1 && a.nbr) ? (a.K + kChunk - 1) / kChunk
                                                  : int64_t(a.K) * ((a.cin + kChunk - 1) / kChunk);
  const bool fits = most_pairs <= max_pairs;
  for (int64_t o0 = 0; o0 < a.n_out; o0 += MR) {
    const int rows = int(min64(MR, a.n_out - o0));
    int np = 0;
    bool ready = false;
    if (a.cout > block && fits) {
      PanelFill<MR> f{a, o0, rows};
      np = f.fill(panel, pairs, max_pairs);
      ready = f.done();
    }
    for (int c0 = 0; c0 < a.cout; c0 += block) {
      const int width = int(min64(block, a.cout - c0));
      const int nv = (width + 7) / 8;
      block_dispatch<MR>(nv, a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
    }
  }
}

// ---- Packed inputs with 16, 32 or 64 channels: runs of consecutive rows and
// the identity table are read in place (as in conv_avx512.cpp, see there);
// other offsets are copied into a [row][CIN] panel slot. Used where it
// measured faster (see conv_kernel_avx2).
template <int MR, int NV, int CIN>
void rows_block(const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width, float* panel) {
  constexpr int kSlots = kPanelFloats / (MR * CIN);
  constexpr int kBatch = 64;
  static_assert(kSlots >= 1, "panel too small");
  const __m256i m = low_mask(width - 8 * (NV - 1));
  __m256 acc[MR][NV];
  init_acc<MR, NV>(a, c0, m, acc);
  const int K = a.K;
  const int64_t cout = a.cout;
  const float* bases[kBatch];
  const float* ws[kBatch];
  int k = 0;
  while (k < K) {
    const int np = gather_row_offsets<MR, CIN, kSlots, kBatch>(a, o0, rows, k, panel, false, 0, bases, ws);
    for (int p = 0; p < np; ++p) fma_terms<MR, NV, CIN>(bases[p], ws[p] + c0, CIN, cout, m, acc);
  }
  store_acc<MR, NV>(a, o0, rows, c0, m, acc);
}

template <int MR, int NV, int CIN>
void run_rows(const ConvKernelArgs& a) {
  alignas(64) float panel[kPanelFloats];
  constexpr int block = 8 * NV;
  for (int64_t o0 = 0; o0 < a.n_out; o0 += MR) {
    const int rows = int(min64(MR, a.n_out - o0));
    for (int c0 = 0; c0 < a.cout; c0 += block) {
      const int width = int(min64(block, a.cout - c0));
      switch ((width + 7) / 8) {
        case 1: rows_block<MR, 1, CIN>(a, o0, rows, c0, width, panel); break;
        case 2:
          if constexpr (NV >= 2) rows_block<MR, 2, CIN>(a, o0, rows, c0, width, panel);
          break;
        default:
          if constexpr (NV >= 3) rows_block<MR, 3, CIN>(a, o0, rows, c0, width, panel);
          break;
      }
    }
  }
}

template <int CIN>
void run_rows_for_cout(const ConvKernelArgs& a) {
  if (a.cout <= 8) run_rows<12, 1, CIN>(a);
  else if (a.cout <= 16) run_rows<6, 2, CIN>(a);
  else if (a.cout <= 24) run_rows<4, 3, CIN>(a);
  else run_rows<6, 2, CIN>(a);
}

}  // namespace

void conv_kernel_avx2(const ConvKernelArgs& a) {
  if (a.n_out <= 0 || a.cout <= 0) return;
  if (a.wino_grouped) return conv_ungroup(a, &conv_kernel_avx2);
  if (a.dense) return conv_dense_via_table(a, &conv_kernel_avx2);
  // The in-place path where it measured faster than the panel path on this
  // machine (bench_conv --isa avx2, alternated): 64 input channels (3x3x3
  // and 1x1) and the identity table; 3x3x3 with 16 or 32 channels ran about
  // 30% slower in place, so they keep the panel.
  if (a.in_stride == a.cin && (a.nbr || a.K == 1)) {
    const bool identity = !a.nbr;
    switch (a.cin) {
      case 16:
        if (identity) return run_rows_for_cout<16>(a);
        break;
      case 32:
        if (identity) return run_rows_for_cout<32>(a);
        break;
      case 64: return run_rows_for_cout<64>(a);
      default: break;
    }
  }
  if (a.cout <= 8) run<12, 1>(a);
  else if (a.cout <= 16) run<6, 2>(a);
  else if (a.cout <= 24) run<4, 3>(a);
  else run<6, 2>(a);
}

}  // namespace ssc::engine

#pragma GCC pop_options
