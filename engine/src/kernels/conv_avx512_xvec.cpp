// AVX-512 dense convolutions with few output channels (cout <= 16), float32,
// vectorised along x instead of along the output channels.
//
// The channel-vector kernels (conv_avx512.cpp) hold 16 output channels in a
// zmm; with 8 output channels half of every vector is idle and such layers
// (EdgeNet-D's 240-grid 8 -> 8 convolutions) run at about 10% of the FMA
// peak, and 16-channel ones broadcast one input value per FMA. Here a zmm
// holds 16 consecutive output rows of one output channel. For an output
// segment on one grid line, the x-range each valid (kz, ky) input line
// contributes is staged transposed into the call's scratch, row (line,
// parity, channel) holding x contiguous (with stride 2, even and odd input x
// in two rows, so that 16 consecutive outputs read 16 consecutive staged
// values), zeros where x leaves the grid. A tile of R vectors (16R rows) x C
// channels then runs
//   acc[r][c] += stage[line, par(q), i][j0 + 16r + pos(q) ...] * w[k, i, c0 + c]
// (q = kx*dilation): R vector loads and C weight broadcasts for R*C FMAs
// (R=4, C=6: 10 loads for 24 FMAs). Every output still sums over (valid line,
// kx, i) in increasing order with one FMA chain and adds exact zeros where x
// leaves the grid, as the staged channel-vector path does: the same bits
// (tested), whatever the grouping of rows. The epilogue transposes the tile
// back in 8x8 blocks and adds the residual and ReLU as it stores.
//
// Same target pragma and internal linkage as conv_avx512.cpp.
#include <immintrin.h>

#include <cstdint>
#include <cstring>

#include "kernels/conv_dispatch.h"

namespace ssc::engine {
namespace {
// Floats per staged row for a segment of `run` outputs whose taps reach `qpos`
// staged positions further: the reads (16-row vectors) and the 16-position
// stores of the last staged block, rounded to whole vectors.
inline int64_t xvec_pitch(int64_t run, int64_t qpos) { return (run + qpos + 16 + 15) & ~int64_t(15); }
}  // namespace
}  // namespace ssc::engine

#pragma GCC push_options
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq,fma")
// g++ 12's _mm512_permutexvar_ps and _mm512_srli_epi32 pass an
// _mm512_undefined_*() vector (`__Y = __Y`) as their unused merge source,
// which -Wmaybe-uninitialized reports at every inlined call.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"

namespace ssc::engine {
namespace {

#include "kernels/dense_lines.h"

inline int64_t min64(int64_t x, int64_t y) { return x < y ? x : y; }

// The staged rows of one segment: row (l, par, i) has P floats.
struct Stage {
  float* base;
  int64_t P;
  int cin, npar;
  float* row(int l, int par, int i) const { return base + ((int64_t(l) * npar + par) * cin + i) * P; }
};

// Exchanges register-index bit rb with lane bit lb across NR registers: an
// element whose register has bit rb = v and whose lane has bit lb = u moves to
// the register with bit rb = u, lane bit lb = v (other bits unchanged). A
// transpose is a sequence of such exchanges.
template <int NR>
inline __attribute__((always_inline)) void swap_bits(__m512 (&z)[NR], int rb, int lb) {
  const __m512i lane = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
  const __m512i bit = _mm512_set1_epi32(1 << lb);
  const __m512i from_b = _mm512_slli_epi32(_mm512_and_si512(_mm512_srli_epi32(lane, lb), _mm512_set1_epi32(1)), 4);
  const __m512i lo = _mm512_or_si512(_mm512_andnot_si512(bit, lane), from_b);
  const __m512i hi = _mm512_or_si512(_mm512_or_si512(lane, bit), from_b);
#pragma GCC unroll 16
  for (int r = 0; r < NR; ++r) {
    if (r >> rb & 1) continue;
    const int s = r | (1 << rb);
    const __m512 a = z[r], b = z[s];
    z[r] = _mm512_permutex2var_ps(a, lo, b);
    z[s] = _mm512_permutex2var_ps(a, hi, b);
  }
}

// Stores 16 staged values of one channel for local input x = xl0 .. xl0 + 15.
template <int S>
inline __attribute__((always_inline)) void put16(const Stage& st, int l, int i, int64_t xl0, __m512 v) {
  if constexpr (S == 1) {
    _mm512_storeu_ps(st.row(l, 0, i) + xl0, v);
  } else {
    // Elements 0, 2, .. have parity xl0 & 1 and start at position xl0 >> 1;
    // elements 1, 3, .. the other parity, from (xl0 + 1) >> 1.
    const __m512i split = _mm512_set_epi32(15, 13, 11, 9, 7, 5, 3, 1, 14, 12, 10, 8, 6, 4, 2, 0);
    const __m512 e = _mm512_permutexvar_ps(split, v);
    const int p = int(xl0 & 1);
    _mm256_storeu_ps(st.row(l, p, i) + (xl0 >> 1), _mm512_castps512_ps256(e));
    _mm256_storeu_ps(st.row(l, p ^ 1, i) + ((xl0 + 1) >> 1), _mm512_extractf32x8_ps(e, 1));
  }
}

inline __mmask16 low_mask(int64_t n) { return n >= 16 ? __mmask16(0xffff) : n <= 0 ? 0 : __mmask16((1u << n) - 1u); }

// Stages input x in [xs, xs + L) of every valid line (zeros outside the grid):
// row (l, par, i) position pos holds channel i of x = xs + S*pos + par, and is
// zero from its last value up to P.
template <int S>
void stage_lines(const ConvKernelArgs& a, const DenseLine* lines, int nlines, int64_t xs, int64_t L,
                 const Stage& st) {
  const int64_t in_x = a.dense->in_x, is = a.in_stride;
  const int cin = a.cin;
  const int64_t v0 = xs < 0 ? 0 : xs, v1 = xs + L < in_x ? xs + L : in_x;  // inside the grid
  const __m512 zero = _mm512_setzero_ps();
  for (int l = 0; l < nlines; ++l) {
    // Zeros first, in whole vectors (P is a multiple of 16); the values below
    // overwrite what they cover.
    for (int par = 0; par < S; ++par) {
      const int64_t p0 = v1 > v0 ? (v0 - xs - par + S - 1) / S : 0;
      const int64_t p1 = v1 > v0 ? (v1 - xs - par + S - 1) / S : 0;
      for (int i = 0; i < cin; ++i) {
        float* r = st.row(l, par, i);
        for (int64_t p = 0; p < p0; p += 16) _mm512_storeu_ps(r + p, zero);
        for (int64_t p = p1 & ~int64_t(15); p < st.P; p += 16) _mm512_storeu_ps(r + p, zero);
      }
    }
    const float* line = a.in + lines[l].off;
    int64_t x = v0;
    // Blocks of 16 positions, the last one partial: zeros past v1 (the
    // masked loads), stored within P (xvec_pitch leaves room).
    if (cin % 16 == 0) {
      for (; x < v1; x += 16) {
        const int64_t n = min64(16, v1 - x);
        for (int c0 = 0; c0 < cin; c0 += 16) {
          __m512 z[16];
#pragma GCC unroll 16
          for (int t = 0; t < 16; ++t) z[t] = t < n ? _mm512_loadu_ps(line + (x + t) * is + c0) : zero;
          // z[position][channel] -> z[channel][position]
          swap_bits<16>(z, 0, 0);
          swap_bits<16>(z, 1, 1);
          swap_bits<16>(z, 2, 2);
          swap_bits<16>(z, 3, 3);
#pragma GCC unroll 16
          for (int c = 0; c < 16; ++c) put16<S>(st, l, c0 + c, x - xs, z[c]);
        }
      }
    } else if (cin == 8 && is == 8) {
      // 16 positions x 8 channels are 128 consecutive floats: register k
      // holds positions 2k, 2k + 1. Register bits (p1, p2, p3) and lane bits
      // (c0, c1, c2, p0) become registers (c0, c1, c2), lanes (p1, p2, p3, p0);
      // then each register's lanes are put in position order.
      const __m512i order = _mm512_set_epi32(15, 7, 14, 6, 13, 5, 12, 4, 11, 3, 10, 2, 9, 1, 8, 0);
      for (; x < v1; x += 16) {
        const int64_t n = min64(16, v1 - x) * 8;  // floats
        __m512 z[8];
#pragma GCC unroll 8
        for (int k = 0; k < 8; ++k) z[k] = _mm512_maskz_loadu_ps(low_mask(n - 16 * k), line + x * 8 + 16 * k);
        swap_bits<8>(z, 0, 0);
        swap_bits<8>(z, 1, 1);
        swap_bits<8>(z, 2, 2);
#pragma GCC unroll 8
        for (int c = 0; c < 8; ++c) put16<S>(st, l, c, x - xs, _mm512_permutexvar_ps(order, z[c]));
      }
    } else if (cin == 1 && is == 1) {
      for (; x < v1; x += 16) put16<S>(st, l, 0, x - xs, _mm512_maskz_loadu_ps(low_mask(v1 - x), line + x));
    }
    for (; x < v1; ++x) {  // other channel counts and slices
      const int64_t xl = x - xs;
      const int par = S == 2 ? int(xl & 1) : 0;
      const int64_t pos = S == 2 ? xl >> 1 : xl;
      const float* src = line + x * is;
      for (int i = 0; i < cin; ++i) st.row(l, par, i)[pos] = src[i];
    }
  }
}

// The 8x8 transpose of v[0..7] (v[c][t] -> v[t][c]).
inline __attribute__((always_inline)) void transpose8(__m256 (&v)[8]) {
  const __m256 t0 = _mm256_unpacklo_ps(v[0], v[1]), t1 = _mm256_unpackhi_ps(v[0], v[1]);
  const __m256 t2 = _mm256_unpacklo_ps(v[2], v[3]), t3 = _mm256_unpackhi_ps(v[2], v[3]);
  const __m256 t4 = _mm256_unpacklo_ps(v[4], v[5]), t5 = _mm256_unpackhi_ps(v[4], v[5]);
  const __m256 t6 = _mm256_unpacklo_ps(v[6], v[7]), t7 = _mm256_unpackhi_ps(v[6], v[7]);
  const __m256 s0 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
  const __m256 s1 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
  const __m256 s2 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
  const __m256 s3 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
  const __m256 s4 = _mm256_shuffle_ps(t4, t6, _MM_SHUFFLE(1, 0, 1, 0));
  const __m256 s5 = _mm256_shuffle_ps(t4, t6, _MM_SHUFFLE(3, 2, 3, 2));
  const __m256 s6 = _mm256_shuffle_ps(t5, t7, _MM_SHUFFLE(1, 0, 1, 0));
  const __m256 s7 = _mm256_shuffle_ps(t5, t7, _MM_SHUFFLE(3, 2, 3, 2));
  v[0] = _mm256_permute2f128_ps(s0, s4, 0x20);
  v[1] = _mm256_permute2f128_ps(s1, s5, 0x20);
  v[2] = _mm256_permute2f128_ps(s2, s6, 0x20);
  v[3] = _mm256_permute2f128_ps(s3, s7, 0x20);
  v[4] = _mm256_permute2f128_ps(s0, s4, 0x31);
  v[5] = _mm256_permute2f128_ps(s1, s5, 0x31);
  v[6] = _mm256_permute2f128_ps(s2, s6, 0x31);
  v[7] = _mm256_permute2f128_ps(s3, s7, 0x31);
}

// The single store of a tile (rows o.., `rows` of them; channels c0..c0+C):
// + residual, ReLU (NaN -> 0, as v > 0 ? v : 0), as store_acc in conv_avx512.cpp.
template <int R, int C>
inline __attribute__((always_inline)) void store_tile(const ConvKernelArgs& a, const __m512 (&acc)[R][C], int64_t o,
                                                      int rows, int c0) {
  alignas(64) float t[8][16 * R];
#pragma GCC unroll 8
  for (int c = 0; c < 8; ++c)
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) _mm512_store_ps(&t[c][16 * r], c < C ? acc[r][c] : _mm512_setzero_ps());
  const __mmask8 m = __mmask8((1u << C) - 1u);
  const __m256 zero = _mm256_setzero_ps();
  for (int b = 0; 8 * b < rows; ++b) {
    __m256 v[8];
#pragma GCC unroll 8
    for (int c = 0; c < 8; ++c) v[c] = _mm256_load_ps(&t[c][8 * b]);
    transpose8(v);
    const int n = rows - 8 * b < 8 ? rows - 8 * b : 8;
    for (int u = 0; u < n; ++u) {
      const int64_t row = o + 8 * b + u;
      __m256 y = v[u];
      if (a.residual) y = _mm256_add_ps(y, _mm256_maskz_loadu_ps(m, a.residual + row * a.residual_stride + c0));
      if (a.relu) y = _mm256_maskz_mov_ps(_mm256_cmp_ps_mask(y, zero, _CMP_GT_OQ), y);
      _mm256_mask_storeu_ps(a.out + row * a.out_stride + c0, m, y);
    }
  }
}

// Rows o.. (`rows` <= 16R, staged rows j0..) x channels c0..c0+C.
template <int R, int C, int S>
void xtile(const ConvKernelArgs& a, const Stage& st, const DenseLine* lines, int nlines, int ks, int d, int64_t j0,
           int64_t o, int rows, int c0) {
  __m512 acc[R][C];
#pragma GCC unroll 8
  for (int c = 0; c < C; ++c) {
    const __m512 b = a.bias ? _mm512_set1_ps(a.bias[c0 + c]) : _mm512_setzero_ps();
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) acc[r][c] = b;
  }
  const int cin = a.cin;
  const int64_t cout = a.cout, P = st.P;
  for (int l = 0; l < nlines; ++l) {
    for (int kx = 0; kx < ks; ++kx) {
      const int q = kx * d;
      const float* x = st.row(l, S == 2 ? (q & 1) : 0, 0) + j0 + (S == 2 ? (q >> 1) : q);
      const float* w = a.weights + int64_t(lines[l].k0 + kx) * cin * cout + c0;
#pragma GCC unroll 2
      for (int i = 0; i < cin; ++i, x += P, w += cout) {
        __m512 xv[R];
#pragma GCC unroll 4
        for (int r = 0; r < R; ++r) xv[r] = _mm512_loadu_ps(x + 16 * r);
#pragma GCC unroll 8
        for (int c = 0; c < C; ++c) {
          const __m512 wb = _mm512_set1_ps(w[c]);
#pragma GCC unroll 4
          for (int r = 0; r < R; ++r) acc[r][c] = _mm512_fmadd_ps(xv[r], wb, acc[r][c]);
        }
      }
    }
  }
  store_tile<R, C>(a, acc, o, rows, c0);
}

// Up to 24 accumulators: R = 4 vectors (64 rows) for C <= 6, 3 for C = 7, 8.
template <int C>
constexpr int kMaxR = C >= 7 ? 3 : 4;

template <int C, int S>
void xpass(const ConvKernelArgs& a, const Stage& st, const DenseLine* lines, int nlines, int ks, int d, int64_t o,
           int64_t n, int c0) {
  constexpr int RM = kMaxR<C>;
  for (int64_t j = 0; j < n;) {
    const int rows = int(min64(n - j, 16 * RM));
    switch ((rows + 15) / 16) {
      case 1: xtile<1, C, S>(a, st, lines, nlines, ks, d, j, o + j, rows, c0); break;
      case 2: xtile<2, C, S>(a, st, lines, nlines, ks, d, j, o + j, rows, c0); break;
      case 3: xtile<3, C, S>(a, st, lines, nlines, ks, d, j, o + j, rows, c0); break;
      default:
        if constexpr (RM >= 4) xtile<4, C, S>(a, st, lines, nlines, ks, d, j, o + j, rows, c0);
        break;
    }
    j += rows;
  }
}

// Channel passes: 7 or 8 channels as one (R = 3), otherwise passes of 6
// (R = 4) and the rest (16 -> 6, 6, 4).
template <int S>
void xpasses(const ConvKernelArgs& a, const Stage& st, const DenseLine* lines, int nlines, int ks, int d, int64_t o,
             int64_t n) {
  for (int c0 = 0; c0 < a.cout;) {
    const int left = a.cout - c0;
    const int C = left == 8 || left == 7 ? left : left > 6 ? 6 : left;
    switch (C) {
      case 1: xpass<1, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 2: xpass<2, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 3: xpass<3, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 4: xpass<4, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 5: xpass<5, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 6: xpass<6, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      case 7: xpass<7, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
      default: xpass<8, S>(a, st, lines, nlines, ks, d, o, n, c0); break;
    }
    c0 += C;
  }
}

template <int S>
void xvec_dense(const ConvKernelArgs& a) {
  const DenseConvGeometry& g = *a.dense;
  const int ks = g.kernel, d = g.dilation, pad = g.padding;
  const int64_t qmax = int64_t(ks - 1) * d;
  const int64_t qpos = S == 1 ? qmax : qmax >> 1;  // the largest staged-position shift of a tap
  const int64_t budget = conv_xvec_stage_floats(a.cin, a.K);
  DenseLine lines[kMaxDenseKernel * kMaxDenseKernel];
  for (int64_t o = 0; o < a.n_out;) {
    const LineSegment seg = line_segment(a, S, o, lines);
    const int64_t ox0 = seg.ox0;
    const int nlines = seg.nlines;
    // As many rows of this line as the stage holds (at least 16: the
    // eligibility check).
    int64_t run = seg.run;
    const int64_t staged_rows = int64_t(nlines) * S * a.cin;
    if (staged_rows > 0) {
      const int64_t most = (((budget / staged_rows) & ~int64_t(15)) - qpos - 16) & ~int64_t(15);
      if (run > most) run = most;
    }
    const Stage st{a.scratch, xvec_pitch(run, qpos), a.cin, S};
    const int64_t xs = ox0 * S - pad, L = (run - 1) * S + qmax + 1;
    stage_lines<S>(a, lines, nlines, xs, L, st);
    xpasses<S>(a, st, lines, nlines, ks, d, o, run);
    o += run;
  }
}

}  // namespace

void conv_avx512_xvec(const ConvKernelArgs& a) {
  if (a.n_out <= 0) return;
  if (a.dense->stride == 1) return xvec_dense<1>(a);
  xvec_dense<2>(a);
}

}  // namespace ssc::engine

#pragma GCC diagnostic pop
#pragma GCC pop_options

namespace ssc::engine {

// Outside the target region: plain checks, callable on any CPU.
bool conv_avx512_has_xvec_path(const ConvKernelArgs& a) {
  if (!a.dense || !a.scratch || a.in_stride < a.cin || !conv_xvec_serves(a.cin, a.cout, a.K)) return false;
  const DenseConvGeometry& g = *a.dense;
  if (g.kernel > 11 || (g.stride != 1 && g.stride != 2)) return false;
  const int64_t qmax = int64_t(g.kernel - 1) * g.dilation;
  const int64_t qpos = g.stride == 1 ? qmax : qmax >> 1;
  // One 16-row segment's stage must fit.
  return int64_t(g.kernel) * g.kernel * g.stride * a.cin * xvec_pitch(16, qpos) <= conv_xvec_stage_floats(a.cin, a.K);
}

}  // namespace ssc::engine
