// AVX-512 implementation of the conv_kernel contract (see conv_kernel.h).
//
// Output-stationary register blocking: a micro-tile of MR output rows x NV zmm
// vectors of output channels lives in MR*NV accumulators (24 of the 32 zmm
// registers) for the whole reduction over the kernel offsets and input
// channels, and bias / residual / ReLU are applied when it is stored, so each
// output is written once. cout is covered by blocks of 16*NV channels (16, 32,
// 48 or 64, then one remainder block); the last vector of a block is loaded
// and stored with a mask, so there are no scalar channel tails.
//
//   cout <= 16: MR=24, NV=1    cout <= 32: MR=12, NV=2
//   cout <= 48: MR=8,  NV=3    otherwise:  MR=6,  NV=4 (64-channel blocks)
//
// The reduction is fed from a small "panel" on the stack: for each (kernel
// offset k, 16-channel chunk of cin) pair, the MR input rows named by the
// neighbour table are copied into panel[pair][row][16] (masked loads; a -1
// entry or a padding row becomes zeros). The micro-kernel then broadcasts
// panel elements at compile-time displacements from one base register, which
// keeps the 24 row pointers out of the general registers, and walks the
// packed weights [K][cin][cout] with one pointer (stride cout). Offsets where
// every row of the micro-tile is -1 are dropped from the panel (sparse sets,
// transposed maps). For cin == 1 the pairs are 16 consecutive offsets instead
// (conv1_1-like layers: 7^3 offsets x 1 channel), filled with a gather.
//
// Row independence: every row's sum runs over its (k, i) terms in increasing
// order; dropping an offset only removes exact zeros. So a row's result does
// not depend on which rows share its micro-tile or call, as the contract asks.
//
// The ISA-specific code is compiled for AVX-512 via #pragma GCC target after
// all standard headers, and lives in an anonymous namespace (internal
// linkage), so no AVX-512 instance of a shared inline function can leak to
// callers on other CPUs.
#include <immintrin.h>

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "kernels/conv_dispatch.h"

namespace ssc::engine {
namespace {
// Whether the staged dense path's one-vector (<= 16 output channels) tiles
// share broadcasts across a line's kx taps (see the staged path's header):
// the one rule the kernel and conv_avx512_shares_kx_taps follow.
constexpr bool kx_taps_shared(int stride, int kernel, int dilation, int cout) {
  return stride == 1 && kernel == 3 && (dilation == 1 || dilation == 2) && cout <= 16;
}
}  // namespace
}  // namespace ssc::engine

#pragma GCC push_options
// avx512bf16: only the bf16 intrinsics of the dense path emit its instructions
// (g++ 12 generates none from float code), and that path runs only on CPUs
// that have them (conv_kernel_uses_bf16).
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq,fma,avx512bf16")

namespace ssc::engine {
namespace {

#include "kernels/rows_gather.h"
#include "kernels/dense_lines.h"
#include "kernels/avx512_fma.h"

constexpr int kChunk = 16;            // panel row width in floats (one zmm)
constexpr int kPanelFloats = 6144;    // 24 KiB on the stack: fits L1 beside the weight stream
constexpr int kMaxPairs = kPanelFloats / (6 * kChunk);

struct Pair {
  const float* w;  // packed weights at (k, i0), cout-major: w + i*cout + c
  int n;           // reduction terms in this pair (<= 16)
};

inline int64_t min64(int64_t x, int64_t y) { return x < y ? x : y; }

// Fills the panel from reduction position (k, c) onwards; returns the number of
// pairs and advances (k, c). c counts 16-channel chunks (or, when cin == 1,
// the cursor is on k alone).
// Holds a copy of the arguments: intrinsic stores may alias anything, so
// fields read through a reference would be reloaded after every panel store.
template <int MR>
struct PanelFill {
  const ConvKernelArgs a;
  int64_t o0;
  int rows;
  int k = 0, c = 0;

  bool done() const { return k >= a.K; }

  // The next micro-tile's rows for offset k: the table makes the addresses
  // unpredictable for the hardware prefetchers, so fetch them one tile ahead.
  void prefetch_next(int kk) const {
    const int64_t lines = (int64_t(a.cin) * 4 + 63) / 64;
#pragma GCC unroll 32
    for (int t = 0; t < MR; ++t) {
      const int32_t r = a.nbr[(o0 + MR + t) * a.K + kk];
      if (r < 0) continue;
      const char* p = reinterpret_cast<const char*>(a.in + int64_t(r) * a.in_stride);
      for (int64_t l = 0; l < lines; ++l) _mm_prefetch(p + 64 * l, _MM_HINT_T0);
    }
  }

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
      if (a.nbr && c == 0 && o0 + 2 * MR <= a.n_out) prefetch_next(k);
      if (!any) {
        ++k;
        c = 0;
        continue;
      }
      for (; c < nchunk && np < max_pairs; ++c) {
        const int n = cin - c * kChunk < kChunk ? cin - c * kChunk : kChunk;
        const __mmask16 m = low_mask(n);
        float* dst = panel + int64_t(np) * MR * kChunk;
#pragma GCC unroll 32
        for (int t = 0; t < MR; ++t) {
          const __m512 v = src[t] ? _mm512_maskz_loadu_ps(m, src[t] + c * kChunk) : _mm512_setzero_ps();
          _mm512_store_ps(dst + t * kChunk, v);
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

  // cin == 1: a pair is up to 16 consecutive offsets; row t's panel entries
  // are in[nbr[o, k..k+15]]. Scalar loads stored straight into the panel
  // (measured faster here than vgatherdps, ~23 cycles per zmm gather on this
  // Zen 5, and than assembling a vector, whose store-forwarding fails). The
  // micro-tile's part of the table is read row by row (sequentially), then
  // pairs where every row is -1 are squeezed out.
  int fill_cin1(float* panel, Pair* pairs, int max_pairs) {
    const int K = a.K;
    const int64_t left = (int64_t(K - k) + kChunk - 1) / kChunk;
    const int np_all = int(min64(left, max_pairs));
    const int k_end = int(min64(K, int64_t(k) + int64_t(np_all) * kChunk));
    int32_t any[kMaxPairs] = {};
    const float* in = a.in;
    const int64_t stride = a.in_stride;
    for (int t = 0; t < MR; ++t) {
      float* dst = panel + t * kChunk;
      if (t >= rows) {
        for (int p = 0; p < np_all; ++p) _mm512_store_ps(dst + int64_t(p) * MR * kChunk, _mm512_setzero_ps());
        continue;
      }
      const int32_t* e = a.nbr + (o0 + t) * K;
      if (o0 + MR + t < a.n_out) _mm_prefetch(reinterpret_cast<const char*>(e + int64_t(MR) * K + k), _MM_HINT_T0);
      for (int kk = k, p = 0; kk < k_end; kk += kChunk, ++p) {
        const int n = k_end - kk < kChunk ? k_end - kk : kChunk;
        float* d = dst + int64_t(p) * MR * kChunk;
        int32_t valid = 0;
        for (int l = 0; l < n; ++l) {
          const int32_t r = e[kk + l];
          valid |= ~r;  // sign bit clear for r >= 0
          d[l] = r >= 0 ? in[int64_t(r) * stride] : 0.f;
        }
        any[p] |= valid < 0;  // some r >= 0 (its complement has the sign bit)
      }
    }
    int np = 0;
    for (int p = 0; p < np_all; ++p) {
      const int kk = k + p * kChunk;
      if (!any[p]) continue;
      if (np != p) {
        const float* from = panel + int64_t(p) * MR * kChunk;
        float* to = panel + int64_t(np) * MR * kChunk;
        for (int j = 0; j < MR * kChunk; j += 16) _mm512_store_ps(to + j, _mm512_load_ps(from + j));
      }
      pairs[np++] = Pair{a.weights + int64_t(kk) * a.cout, k_end - kk < kChunk ? k_end - kk : kChunk};
    }
    k = k_end;
    return np;
  }
};

// acc[t][v] = bias (or 0) for the block's channels c0.., last vector masked by m.
template <int MR, int NV>
inline __attribute__((always_inline)) void init_acc(const ConvKernelArgs& a, int c0, __mmask16 m,
                                                    __m512 (&acc)[MR][NV]) {
  __m512 b[NV];
#pragma GCC unroll 8
  for (int v = 0; v < NV; ++v) {
    const __mmask16 mv = v == NV - 1 ? m : __mmask16(0xffff);
    b[v] = a.bias ? _mm512_maskz_loadu_ps(mv, a.bias + c0 + 16 * v) : _mm512_setzero_ps();
  }
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[t][v] = b[v];
}

// The single store of a micro-tile: + residual, ReLU, masked last vector.
template <int MR, int NV>
inline __attribute__((always_inline)) void store_acc(const ConvKernelArgs& a, int64_t o0, int rows, int c0,
                                                     __mmask16 m, const __m512 (&acc)[MR][NV]) {
  float* const out = a.out + o0 * a.out_stride + c0;
  const int64_t out_stride = a.out_stride, res_stride = a.residual_stride;
  const float* const res = a.residual ? a.residual + o0 * a.residual_stride + c0 : nullptr;
  const bool relu = a.relu;
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t) {
    if (t >= rows) break;
    float* o = out + t * out_stride;
    const float* r = res ? res + t * res_stride : nullptr;
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) {
      const __mmask16 mv = v == NV - 1 ? m : __mmask16(0xffff);
      __m512 x = acc[t][v];
      if (r) x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(mv, r + 16 * v));
      if (relu) x = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(x, _mm512_setzero_ps(), _CMP_GT_OQ), x);  // NaN -> 0, as v > 0 ? v : 0
      _mm512_mask_storeu_ps(o + 16 * v, mv, x);
    }
  }
}

// acc[t][v] += sum over the panel's pairs; the block's channels start at c0 and
// its last vector is masked by m.
template <int MR, int NV>
inline __attribute__((always_inline)) void accumulate(const float* panel, const Pair* pairs, int np, int64_t cout,
                                                      int c0, __mmask16 m, __m512 (&acc)[MR][NV]) {
  for (int p = 0; p < np; ++p)
    fma_terms<MR, NV, kChunk>(panel + int64_t(p) * MR * kChunk, pairs[p].w + c0, pairs[p].n, cout, m, acc);
}

// One micro-tile (rows o0.., MR of them, `rows` real) x one channel block.
template <int MR, int NV>
void tile_block(const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width, float* panel, Pair* pairs,
                int max_pairs, bool panel_ready, int ready_np) {
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  __m512 acc[MR][NV];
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
      if constexpr (MR * 2 <= 24) return tile_block<MR, 2>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
      break;
    case 3:
      if constexpr (MR * 3 <= 24) return tile_block<MR, 3>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
      break;
    case 4:
      if constexpr (MR * 4 <= 24) return tile_block<MR, 4>(a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
      break;
  }
}

template <int MR, int NV>
void run(const ConvKernelArgs& a) {
  alignas(64) float panel[kPanelFloats];
  Pair pairs[kMaxPairs];
  const int max_pairs = kPanelFloats / (MR * kChunk);
  const int block = 16 * NV;
  const int64_t most_pairs = (a.cin == 1 && a.nbr) ? (a.K + kChunk - 1) / kChunk
                                                  : int64_t(a.K) * ((a.cin + kChunk - 1) / kChunk);
  const bool fits = most_pairs <= max_pairs;
  for (int64_t o0 = 0; o0 < a.n_out; o0 += MR) {
    const int rows = int(min64(MR, a.n_out - o0));
    // When the whole reduction fits one panel, fill it once and reuse it for
    // every channel block of this micro-tile.
    int np = 0;
    bool ready = false;
    if (a.cout > block && fits) {
      PanelFill<MR> f{a, o0, rows};
      np = f.fill(panel, pairs, max_pairs);
      ready = f.done();
    }
    for (int c0 = 0; c0 < a.cout; c0 += block) {
      const int width = int(min64(block, a.cout - c0));
      const int nv = (width + 15) / 16;
      block_dispatch<MR>(nv, a, o0, rows, c0, width, panel, pairs, max_pairs, ready, np);
    }
  }
}

// ---- Row-major inputs with 16, 32 or 64 channels (in_stride == cin) --------
// The common case of the SSC networks: the input rows are packed, so a tile's
// MR rows for offset k are often MR consecutive rows of the input (a dense
// grid away from its borders, or the identity table of a 1x1 conv). Then the
// micro-kernel broadcasts straight from the input at compile-time
// displacements t*CIN + i from one base pointer, and nothing is copied. Only
// offsets whose rows are not consecutive (borders, sparse sets, the tile that
// wraps to the next grid line, the last partial tile) are copied into a panel
// slot with the same [row][CIN] layout (zeros for -1). Either way each row
// sums its (k, i) terms in increasing order with one FMA chain per output
// vector, exactly as the panel path does, so results stay bitwise
// independent of how rows are grouped.
template <int MR, int NV, int CIN>
inline __attribute__((always_inline)) void accumulate_rows(const float* const* bases, const float* const* ws, int np,
                                                           int64_t cout, int c0, __mmask16 m,
                                                           __m512 (&acc)[MR][NV]) {
  for (int p = 0; p < np; ++p) fma_terms<MR, NV, CIN>(bases[p], ws[p] + c0, CIN, cout, m, acc);
}

template <int MR, int NV, int CIN>
void rows_block(const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width, float* panel) {
  constexpr int kSlots = kPanelFloats / (MR * CIN);
  constexpr int kBatch = 64;
  static_assert(kSlots >= 1, "panel too small");
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  __m512 acc[MR][NV];
  init_acc<MR, NV>(a, c0, m, acc);
  const int K = a.K;
  const int64_t cout = a.cout;
  const int32_t* const e = a.nbr ? a.nbr + o0 * K : nullptr;
  const bool full = rows == MR;
  // Bit k set: the tile's rows for offset k are e[k], e[k] + 1, ... (a run).
  // Found with vector compares over each row's contiguous entries, which is
  // cheaper than MR strided scalar compares per offset when MR is 24 (16
  // output channels; measured no gain, even a loss, at MR <= 12).
  constexpr bool vector_test = MR >= 24;
  uint64_t runs = 0;
  if (vector_test && e && full && K <= 64) {
    for (int k0 = 0; k0 < K; k0 += 16) {
      const __mmask16 km = low_mask(K - k0);
      const __m512i r0 = _mm512_maskz_loadu_epi32(km, e + k0);
      __mmask16 ok = _mm512_mask_cmpge_epi32_mask(km, r0, _mm512_setzero_si512());
      for (int t = 1; t < MR && ok; ++t) {
        const __m512i rt = _mm512_maskz_loadu_epi32(km, e + int64_t(t) * K + k0);
        ok &= _mm512_cmpeq_epi32_mask(rt, _mm512_add_epi32(r0, _mm512_set1_epi32(t)));
      }
      runs |= uint64_t(ok) << k0;
    }
  }
  const float* bases[kBatch];
  const float* ws[kBatch];
  int k = 0;
  while (k < K) {
    const int np = gather_row_offsets<MR, CIN, kSlots, kBatch>(a, o0, rows, k, panel, vector_test && K <= 64, runs, bases, ws);
    accumulate_rows<MR, NV, CIN>(bases, ws, np, cout, c0, m, acc);
  }
  store_acc<MR, NV>(a, o0, rows, c0, m, acc);
}

template <int MR, int NV, int CIN>
void run_rows(const ConvKernelArgs& a) {
  alignas(64) float panel[kPanelFloats];
  constexpr int block = 16 * NV;
  for (int64_t o0 = 0; o0 < a.n_out; o0 += MR) {
    const int rows = int(min64(MR, a.n_out - o0));
    for (int c0 = 0; c0 < a.cout; c0 += block) {
      const int width = int(min64(block, a.cout - c0));
      switch ((width + 15) / 16) {
        case 1: rows_block<MR, 1, CIN>(a, o0, rows, c0, width, panel); break;
        case 2:
          if constexpr (NV >= 2) rows_block<MR, 2, CIN>(a, o0, rows, c0, width, panel);
          break;
        case 3:
          if constexpr (NV >= 3) rows_block<MR, 3, CIN>(a, o0, rows, c0, width, panel);
          break;
        default:
          if constexpr (NV >= 4) rows_block<MR, 4, CIN>(a, o0, rows, c0, width, panel);
          break;
      }
    }
  }
}

template <int CIN>
void run_rows_for_cout(const ConvKernelArgs& a) {
  if (a.cout <= 16) run_rows<24, 1, CIN>(a);
  else if (a.cout <= 32) run_rows<12, 2, CIN>(a);
  else if (a.cout <= 48) run_rows<8, 3, CIN>(a);
  else run_rows<6, 4, CIN>(a);
}

// ---- Dense grids with one input channel (SSCNet's conv1_1, EdgeNet-D's conv1)
// The call says the geometry (ConvKernelArgs::dense) instead of a table, so
// the taps are computed: for output rows on one grid line (same oy, oz) the
// valid (kz, ky) pairs name input lines, and output row ox + t reads input
// x = (ox + t)*stride - padding + kx*dilation, i.e. a fixed step of
// stride*in_stride floats per row. The micro-kernel broadcasts straight from
// the input at displacements t*STEP (STEP = 1 or 2 floats, compile time): no
// table, no panel, one weight vector load per MR rows. Rows whose x taps
// leave the grid (the first and last few of each line) are done one at a
// time over their valid kx range. Every row sums its valid taps in increasing
// k with one FMA chain, as the table kernels do (which add 0 for a -1), so the
// result does not depend on how rows are grouped.
constexpr int64_t kStageFloats = 16384;  // 64 KiB: conv1_1's 49 lines x 246 floats fit

// acc[t] += the KS taps of one input line for one input channel, broadcasts
// shared across taps: input x = r feeds output rows t with t*STEP + kx = r
// (KS - 1 + STEP of them per broadcast over a tile) instead of one. Row t
// still adds its taps in increasing kx: the same bits as the loop over kx.
template <int MR, int STEP, int KS>
inline __attribute__((always_inline)) void line_shared_taps(const float* p, const float* w, int64_t cout,
                                                            __mmask16 m, __m512 (&acc)[MR][1]) {
  __m512 wv[KS];
#pragma GCC unroll 11
  for (int kx = 0; kx < KS; ++kx) wv[kx] = _mm512_maskz_loadu_ps(m, w + int64_t(kx) * cout);
#pragma GCC unroll 64
  for (int r = 0; r < (MR - 1) * STEP + KS; ++r) {
    const __m512 x = _mm512_set1_ps(p[r]);
#pragma GCC unroll 11
    for (int kx = 0; kx < KS; ++kx) {
      const int t = (r - kx) / STEP;
      if (r >= kx && (r - kx) % STEP == 0 && t < MR) acc[t][0] = _mm512_fmadd_ps(wv[kx], x, acc[t][0]);
    }
  }
}

template <int MR, int NV, int STEP>
void dense_rows(const ConvKernelArgs& a, const float* src, const DenseLine* lines, int nlines, int kx_lo, int kx_hi,
                int64_t xoff, int64_t kxstep, int64_t o, int c0, int width) {
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  __m512 acc[MR][NV];
  init_acc<MR, NV>(a, c0, m, acc);
  const int64_t cout = a.cout;
  // SSCNet's conv1_1 (7 taps along x, one output vector): one broadcast per
  // FMA in the loop below, a seventh of that shared.
  const bool shared = NV == 1 && MR + 7 + 1 <= 32 && kxstep == 1 && kx_lo == 0 && kx_hi == 6;
  for (int l = 0; l < nlines; ++l) {
    const float* p = src + (lines[l].off + xoff + int64_t(kx_lo) * kxstep);
    const float* w = a.weights + int64_t(lines[l].k0 + kx_lo) * cout + c0;
    if constexpr (NV == 1 && MR + 7 + 1 <= 32) {
      if (shared) {
        line_shared_taps<MR, STEP, 7>(p, w, cout, m, acc);
        continue;
      }
    }
    for (int kx = kx_lo; kx <= kx_hi; ++kx, p += kxstep, w += cout) fma_terms<MR, NV, STEP>(p, w, 1, cout, m, acc);
  }
  store_acc<MR, NV>(a, o, MR, c0, m, acc);
}

// Rows o.. (n of them, all with every x tap inside the grid) as tiles of MR,
// then 16, 8, 4, 2, 1 rows.
template <int MR, int NV, int STEP>
void dense_interior(const ConvKernelArgs& a, const float* src, const DenseLine* lines, int nlines, int ks,
                    int64_t xoff, int64_t rowstep, int64_t kxstep, int64_t o, int64_t n, int c0, int width) {
  auto go = [&](auto mr) {
    constexpr int R = decltype(mr)::value;
    while (n >= R) {
      dense_rows<R, NV, STEP>(a, src, lines, nlines, 0, ks - 1, xoff, kxstep, o, c0, width);
      o += R;
      n -= R;
      xoff += R * rowstep;
    }
  };
  go(std::integral_constant<int, MR>{});
  if constexpr (MR > 16) go(std::integral_constant<int, 16>{});
  if constexpr (MR > 8) go(std::integral_constant<int, 8>{});
  go(std::integral_constant<int, 4>{});
  go(std::integral_constant<int, 2>{});
  go(std::integral_constant<int, 1>{});
}

template <int MR, int NV, int STEP>
void dense_cin1(const ConvKernelArgs& a) {
  const DenseConvGeometry& g = *a.dense;
  const int ks = g.kernel, s = g.stride, d = g.dilation, pad = g.padding;
  const int64_t rowstep = int64_t(s) * a.in_stride, kxstep = int64_t(d) * a.in_stride;
  // Output x with every tap inside the input line: ox*s - pad >= 0 and
  // ox*s - pad + (ks-1)*d <= in_x - 1.
  const int64_t int_lo = (pad + s - 1) / s;
  const int64_t hi_num = int64_t(g.in_x) - 1 - int64_t(ks - 1) * d + pad;
  const int64_t int_hi = hi_num < 0 ? -1 : hi_num / s;
  constexpr int block = 16 * NV;
  DenseLine lines[kMaxDenseKernel * kMaxDenseKernel], staged[kMaxDenseKernel * kMaxDenseKernel];
  alignas(64) float stage[kStageFloats];
  for (int64_t o = 0; o < a.n_out;) {
    const auto [ox0, nlines, run] = line_segment(a, s, o, lines);
    // Packed input (in_stride 1): copy the segment's x-range of every valid
    // input line into a zero-padded stage, so that every row of the segment,
    // border rows included, runs as an interior row of whole MR-row tiles
    // (the border rows alone were one FMA chain each, latency-bound). The
    // zeros add exact zeros, as a table kernel's -1 entries do.
    const int64_t L = (run - 1) * s + int64_t(ks - 1) * d + 1;
    if (a.in_stride == 1 && int64_t(nlines) * L <= kStageFloats) {
      const int64_t xs = ox0 * s - pad;
      const int64_t v0 = xs < 0 ? 0 : xs, v1 = xs + L < g.in_x ? xs + L : g.in_x;
      for (int l = 0; l < nlines; ++l) {
        float* dst = stage + int64_t(l) * L;
        const float* line = a.in + lines[l].off;
        if (v1 <= v0) {
          std::memset(dst, 0, sizeof(float) * size_t(L));
        } else {
          std::memset(dst, 0, sizeof(float) * size_t(v0 - xs));
          std::memcpy(dst + (v0 - xs), line + v0, sizeof(float) * size_t(v1 - v0));
          std::memset(dst + (v1 - xs), 0, sizeof(float) * size_t(xs + L - v1));
        }
        staged[l] = DenseLine{int64_t(l) * L, lines[l].k0};
      }
      for (int c0 = 0; c0 < a.cout; c0 += block)
        dense_interior<MR, NV, STEP>(a, stage, staged, nlines, ks, 0, s, d, o, run, c0, int(min64(block, a.cout - c0)));
      o += run;
      continue;
    }
    for (int64_t j = 0; j < run;) {
      const int64_t ox = ox0 + j;
      const int64_t xoff = (ox * s - pad) * a.in_stride;
      if (ox >= int_lo && ox <= int_hi) {
        const int64_t n = min64(run - j, int_hi - ox + 1);
        for (int c0 = 0; c0 < a.cout; c0 += block)
          dense_interior<MR, NV, STEP>(a, a.in, lines, nlines, ks, xoff, rowstep, kxstep, o + j, n, c0,
                                       int(min64(block, a.cout - c0)));
        j += n;
        continue;
      }
      // A row whose x taps leave the grid: its valid kx are lo..hi.
      const int64_t x0 = ox * s - pad;
      int lo = 0, hi = ks - 1;
      while (lo < ks && x0 + int64_t(lo) * d < 0) ++lo;
      while (hi >= 0 && x0 + int64_t(hi) * d >= g.in_x) --hi;
      for (int c0 = 0; c0 < a.cout; c0 += block)
        dense_rows<1, NV, STEP>(a, a.in, lines, lo <= hi ? nlines : 0, lo, hi, xoff, kxstep, o + j, c0,
                                int(min64(block, a.cout - c0)));
      ++j;
    }
    o += run;
  }
}

template <int MR, int NV>
bool try_dense_cin1(const ConvKernelArgs& a) {
  const int64_t step = int64_t(a.dense->stride) * a.in_stride;
  if (step == 1) return dense_cin1<MR, NV, 1>(a), true;
  if (step == 2) return dense_cin1<MR, NV, 2>(a), true;
  return false;
}

// ---- Dense grids with packed 16/32/64-channel inputs ----------------------
// A conv between full grids (ConvKernelArgs::dense) with cin 16, 32 or 64
// (packed, or a slice of a wider matrix) and stride 1 or 2: no table. The call's rows are cut into segments on one
// output line (same oy, oz); for a segment the valid (kz, ky) pairs name
// input lines, and the x-range the segment reads from each of them is copied
// once into a zero-padded stage [line][x][CIN] (zeros where x leaves the
// grid, as the table's -1 entries). Every row of the segment is then an
// interior row: output row j, offset (line, kx) broadcasts from
// stage + line*L*CIN + (j*stride + kx*dilation)*CIN, i.e. at compile-time
// displacements t*stride*CIN from one base, so whole MR-row tiles run over
// every row, border rows included (in the table path most tiles of a 60-voxel
// line straddle a line end and go through panel copies). Each row sums its
// valid offsets in increasing k, CIN terms each, with one FMA chain, and adds
// exact zeros where the table kernels add the zeros of -1 entries: the same
// bits as through the table (tested), whatever the grouping of rows.
// The stage is the call's scratch (conv_kernel_scratch_floats reserves
// conv_dense_stage_floats(cin) for it).
//
// One exception to the table's order: with 16 or fewer output channels (one
// vector, so one broadcast per FMA), stride 1 and a 3-wide kernel, the three
// kx taps of an input line share their broadcasts: input row r's channel i
// feeds output rows r, r - d and r - 2d (weights of kx = 0, 1, 2), 3 FMAs per
// broadcast instead of 1 (bench_conv k3_c16_dense 70% -> 82% of the peak,
// cgs_reshape_dense 68% -> 78%). Each row then sums a line's terms in the
// order (i, kx) instead of (kx, i): still one chain in a fixed order per row,
// so independent of the grouping of rows, but not the table path's bits
// (conv_avx512_shares_kx_taps; tests compare within float rounding there).

// bf16 mode (ConvKernelArgs::weights_bf16): the stage holds the inputs
// rounded to bfloat16, a row = CIN/2 32-bit words of channel pairs, and one
// VDPBF16PS adds a pair of products per lane: acc[t][v] += w[2p]*x[2p] +
// w[2p+1]*x[2p+1], broadcasting row t's word p. Half the instructions of the
// float32 path for the same terms; the order over (k, p) is the same for
// every row, so rows stay independent of their grouping.
template <bool B, int CIN>
struct StageRow {
  using T = std::conditional_t<B, uint32_t, float>;
  static constexpr int kWidth = B ? CIN / 2 : CIN;  // elements per staged row
};

// acc[t] += the three kx taps of one staged input line, broadcasts shared
// (see above): row t reads rows t, t + D, t + 2D of p (CIN floats each).
template <int MR, int CIN, int D>
inline __attribute__((always_inline)) void line_shared_kx(const float* p, const float* w, int64_t cout,
                                                          __mmask16 m, __m512 (&acc)[MR][1]) {
  static_assert(MR + 3 + 1 <= 32, "registers");
  for (int i = 0; i < CIN; ++i) {
    __m512 wv[3];
#pragma GCC unroll 3
    for (int kx = 0; kx < 3; ++kx) wv[kx] = _mm512_maskz_loadu_ps(m, w + (int64_t(kx) * CIN + i) * cout);
#pragma GCC unroll 32
    for (int r = 0; r < MR + 2 * D; ++r) {
      const __m512 x = _mm512_set1_ps(p[r * CIN + i]);
#pragma GCC unroll 3
      for (int kx = 0; kx < 3; ++kx) {
        const int t = r - kx * D;
        if (t >= 0 && t < MR) acc[t][0] = _mm512_fmadd_ps(wv[kx], x, acc[t][0]);
      }
    }
  }
}

template <int MR, int NV, int CIN, int S, bool B>
void dense_tile(const ConvKernelArgs& a, const typename StageRow<B, CIN>::T* stage, const DenseLine* lines,
                int nlines, int ks, int d, int64_t j, int64_t o, int c0, int width) {
  constexpr int RW = StageRow<B, CIN>::kWidth;
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  __m512 acc[MR][NV];
  init_acc<MR, NV>(a, c0, m, acc);
  const int64_t cout = a.cout;
  for (int l = 0; l < nlines; ++l) {
    const auto* p = stage + lines[l].off + j * S * RW;
    if constexpr (B) {
      const uint32_t* w = a.weights_bf16 + int64_t(lines[l].k0) * RW * cout + c0;
      for (int kx = 0; kx < ks; ++kx, p += int64_t(d) * RW, w += RW * cout) {
        const uint32_t* wp = w;
#pragma GCC unroll 2
        for (int i = 0; i < RW; ++i, wp += cout) {
          __m512i wv[NV];
#pragma GCC unroll 8
          for (int v = 0; v < NV - 1; ++v) wv[v] = _mm512_loadu_si512(wp + 16 * v);
          wv[NV - 1] = _mm512_maskz_loadu_epi32(m, wp + 16 * (NV - 1));
#pragma GCC unroll 32
          for (int t = 0; t < MR; ++t) {
            const __m512i x = _mm512_set1_epi32(int(p[t * S * RW + i]));
#pragma GCC unroll 8
            for (int v = 0; v < NV; ++v) acc[t][v] = _mm512_dpbf16_ps(acc[t][v], __m512bh(wv[v]), __m512bh(x));
          }
        }
      }
    } else {
      const float* w = a.weights + int64_t(lines[l].k0) * CIN * cout + c0;
      if constexpr (NV == 1 && S == 1) {  // (a 16-channel remainder block of a wider cout keeps the order)
        if (kx_taps_shared(S, ks, d, a.cout)) {
          if (d == 1) line_shared_kx<MR, CIN, 1>(p, w, cout, m, acc);
          else line_shared_kx<MR, CIN, 2>(p, w, cout, m, acc);
          continue;
        }
      }
      for (int kx = 0; kx < ks; ++kx, p += int64_t(d) * CIN, w += CIN * cout)
        fma_terms<MR, NV, S * CIN>(p, w, CIN, cout, m, acc);
    }
  }
  store_acc<MR, NV>(a, o, MR, c0, m, acc);
}

// Rows j.. of a staged segment (n of them) as tiles of MR rows, then smaller.
template <int MR, int NV, int CIN, int S, bool B>
void dense_segment(const ConvKernelArgs& a, const typename StageRow<B, CIN>::T* stage, const DenseLine* lines,
                   int nlines, int ks, int d, int64_t o, int64_t n, int c0, int width) {
  for_micro_tiles<MR>(n, [&](auto r, int64_t j) {
    dense_tile<decltype(r)::value, NV, CIN, S, B>(a, stage, lines, nlines, ks, d, j, o + j, c0, width);
  });
}

// Copies input row x (CIN values at src) into a staged row.
template <int CIN, bool B>
inline __attribute__((always_inline)) void stage_row(const float* src, typename StageRow<B, CIN>::T* dst) {
  if constexpr (B) {
#pragma GCC unroll 4
    for (int c = 0; c < CIN; c += 16)
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst + c / 2),
                          __m256i(_mm512_cvtneps_pbh(_mm512_loadu_ps(src + c))));
  } else {
    std::memcpy(dst, src, sizeof(float) * CIN);
  }
}

template <int MR, int NV, int CIN, int S, bool B>
void dense_packed(const ConvKernelArgs& a, typename StageRow<B, CIN>::T* stage) {
  using T = typename StageRow<B, CIN>::T;
  constexpr int RW = StageRow<B, CIN>::kWidth;
  const DenseConvGeometry& g = *a.dense;
  const int ks = g.kernel, d = g.dilation, pad = g.padding;
  constexpr int block = 16 * NV;
  DenseLine lines[kMaxDenseKernel * kMaxDenseKernel];
  for (int64_t o = 0; o < a.n_out;) {
    const LineSegment seg = line_segment(a, S, o, lines);
    const int64_t ox0 = seg.ox0;
    const int nlines = seg.nlines;
    // As many rows of this line as the stage holds (whole MR tiles when cut).
    int64_t run = seg.run;
    const int64_t reach = int64_t(ks - 1) * d + 1;
    constexpr int64_t kStage = conv_dense_stage_floats(CIN);  // floats, or bf16 words (half the bytes)
    const int64_t max_l = nlines ? kStage / (int64_t(nlines) * RW) : reach + int64_t(S) * run;
    if ((run - 1) * S + reach > max_l) {
      run = (max_l - reach) / S + 1;
      if (run > MR) run -= run % MR;
    }
    const int64_t L = (run - 1) * S + reach;
    const int64_t xs = ox0 * S - pad;
    const int64_t v0 = xs < 0 ? 0 : xs, v1 = xs + L < g.in_x ? xs + L : g.in_x;
    // float32, packed rows, a segment whose x-range is inside the grid: read
    // the input lines in place (the stage only supplies the zeros of the
    // borders, bf16 rounding and slices).
    const bool in_place = !B && a.in_stride == CIN && v0 == xs && v1 == xs + L;
    const T* src = stage;
    if (in_place) {
      src = reinterpret_cast<const T*>(a.in);
      for (int l = 0; l < nlines; ++l) lines[l].off += xs * CIN;
    }
    for (int l = 0; l < nlines && !in_place; ++l) {
      T* dst = stage + int64_t(l) * L * RW;
      const float* line = a.in + lines[l].off;
      if (v1 <= v0) {
        std::memset(dst, 0, sizeof(T) * size_t(L * RW));
      } else {
        std::memset(dst, 0, sizeof(T) * size_t((v0 - xs) * RW));
        if (!B && a.in_stride == CIN) {
          std::memcpy(dst + (v0 - xs) * RW, line + v0 * CIN, sizeof(float) * size_t((v1 - v0) * CIN));
        } else {  // bf16 rounding, or a channel slice of a wider matrix
          for (int64_t x = v0; x < v1; ++x) stage_row<CIN, B>(line + x * a.in_stride, dst + (x - xs) * RW);
        }
        std::memset(dst + (v1 - xs) * RW, 0, sizeof(T) * size_t((xs + L - v1) * RW));
      }
      lines[l].off = int64_t(l) * L * RW;
    }
    for (int c0 = 0; c0 < a.cout; c0 += block) {
      const int width = int(min64(block, a.cout - c0));
      switch ((width + 15) / 16) {
        case 1: dense_segment<NV == 1 ? MR : 24, 1, CIN, S, B>(a, src, lines, nlines, ks, d, o, run, c0, width); break;
        case 2:
          if constexpr (NV >= 2)
            dense_segment<NV == 2 ? MR : 12, 2, CIN, S, B>(a, src, lines, nlines, ks, d, o, run, c0, width);
          break;
        case 3:
          if constexpr (NV >= 3)
            dense_segment<NV == 3 ? MR : 8, 3, CIN, S, B>(a, src, lines, nlines, ks, d, o, run, c0, width);
          break;
        default:
          if constexpr (NV >= 4) dense_segment<MR, 4, CIN, S, B>(a, src, lines, nlines, ks, d, o, run, c0, width);
          break;
      }
    }
    o += run;
  }
}

template <int CIN, int S, bool B>
void dense_packed_for_cout(const ConvKernelArgs& a) {
  auto* const stage = reinterpret_cast<typename StageRow<B, CIN>::T*>(a.scratch);
  if (a.cout <= 16) dense_packed<24, 1, CIN, S, B>(a, stage);
  else if (a.cout <= 32) dense_packed<12, 2, CIN, S, B>(a, stage);
  else if (a.cout <= 48) dense_packed<8, 3, CIN, S, B>(a, stage);
  else dense_packed<6, 4, CIN, S, B>(a, stage);
}

template <int CIN, bool B>
void dense_packed_for_stride(const ConvKernelArgs& a) {
  if (a.dense->stride == 1) return dense_packed_for_cout<CIN, 1, B>(a);
  return dense_packed_for_cout<CIN, 2, B>(a);
}

template <int CIN>
void dense_packed_any(const ConvKernelArgs& a, bool bf16) {
  if (bf16) return dense_packed_for_stride<CIN, true>(a);
  return dense_packed_for_stride<CIN, false>(a);
}

}  // namespace

void conv_kernel_avx512(const ConvKernelArgs& a) {
  if (a.n_out <= 0 || a.cout <= 0) return;
  if (a.dense) {
    const bool bf16_path = a.weights_bf16 && cpu_features().avx512_bf16 && conv_avx512_has_dense_path(a);
    if (!bf16_path && conv_avx512_has_wino_path(a)) return conv_avx512_wino(a);
    if (a.wino_grouped) return conv_ungroup(a, &conv_kernel_avx512);
    if (!bf16_path && conv_avx512_has_xvec_path(a)) return conv_avx512_xvec(a);
    if (a.cin == 1 && a.dense->kernel <= kMaxDenseKernel) {
      if (a.cout <= 16 && try_dense_cin1<24, 1>(a)) return;
      if (a.cout > 16 && try_dense_cin1<12, 2>(a)) return;
    }
    if (conv_avx512_has_dense_path(a)) {
      const bool bf16 = a.weights_bf16 && cpu_features().avx512_bf16;
      switch (a.cin) {
        case 16: return dense_packed_any<16>(a, bf16);
        case 32: return dense_packed_any<32>(a, bf16);
        case 64: return dense_packed_any<64>(a, bf16);
        case 128: return dense_packed_any<128>(a, bf16);
        default: return dense_packed_any<256>(a, bf16);
      }
    }
    return conv_dense_via_table(a, &conv_kernel_avx512);
  }
  if (a.in_stride == a.cin && (a.nbr || a.K == 1)) {
    switch (a.cin) {
      case 16: return run_rows_for_cout<16>(a);
      case 32: return run_rows_for_cout<32>(a);
      case 64: return run_rows_for_cout<64>(a);
      case 128:  // SSCNet's conv4_2 / fc12 (1x1 after the 256-channel concat)
        if (!a.nbr) return run_rows_for_cout<128>(a);
        break;
      case 256:  // SSCNet's conv4_1
        if (!a.nbr) return run_rows_for_cout<256>(a);
        break;
      default: break;
    }
  }
  if (a.cout <= 16) run<24, 1>(a);
  else if (a.cout <= 32) run<12, 2>(a);
  else if (a.cout <= 48) run<8, 3>(a);
  else run<6, 4>(a);
}

}  // namespace ssc::engine

#pragma GCC pop_options

namespace ssc::engine {

// Outside the target region: plain checks, callable on any CPU.
bool conv_avx512_shares_kx_taps(const ConvKernelArgs& a) {
  if (!conv_avx512_has_dense_path(a) || conv_avx512_has_xvec_path(a)) return false;
  if (a.weights_bf16 && cpu_features().avx512_bf16) return false;  // the bf16 path keeps the table's order
  const DenseConvGeometry& g = *a.dense;
  return kx_taps_shared(g.stride, g.kernel, g.dilation, a.cout);
}

bool conv_avx512_has_dense_path(const ConvKernelArgs& a) {
  if (!a.dense || !a.scratch || a.in_stride < a.cin) return false;
  if (!conv_dense_staged_cin(a.cin)) return false;
  const DenseConvGeometry& g = *a.dense;
  if (g.kernel > 11 || (g.stride != 1 && g.stride != 2)) return false;
  const int64_t reach = int64_t(g.kernel - 1) * g.dilation + 1;
  return int64_t(g.kernel) * g.kernel * (reach + 2) * a.cin <= conv_dense_stage_floats(a.cin);
}

}  // namespace ssc::engine
