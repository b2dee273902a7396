// AVX-512 dense 3x3x3 convolutions, stride 1, float32, by Winograd F(2,3)
// along x: 4 multiplications for 2 outputs of a 3-tap line instead of 6, so
// 1.5x fewer FMAs for the same outputs.
//
// Output x pairs with its neighbour into a tile of outputs (x0, x0 + d)
// (d = dilation; tile T = (b, p) with x0 = 2d*b + p, so tiles are fixed by the
// absolute x, never by a call's rows). Its four inputs along each (kz, ky)
// input line are e_j = in[x0 - pad + j*d], j = 0..3, zero outside the grid, and
//   U0 = e0 - e2, U1 = e1 + e2, U2 = e2 - e1, U3 = e1 - e3          (staged)
//   G0 = g0, G1 = (g0 + g1 + g2)/2, G2 = (g0 - g1 + g2)/2, G3 = g2  (pack_conv_weights_wino)
//   M_c = sum over valid lines l, input channels i of U_c * G_c      (4 GEMMs)
//   y(x0) = (M0 + M1) + M2,   y(x0 + d) = (M1 - M2) - M3
// then + bias, + residual, ReLU, as the other paths. y(x0) reads only U0..U2,
// that is e0..e2: output x0's own taps; y(x0 + d) reads U1..U3, e1..e3: its
// own taps. So an output depends only on its own receptive field (what the
// frustum's required masks and the far field's erosion assume of every conv),
// whatever the tile partner's input holds, and is computed by one fixed
// sequence of operations (each M_c one FMA chain over (line, i) in increasing
// order): independent of the call's rows and of the thread count. Over a
// constant window (e0 = e1 = e2 = e3 = c) U0 = U2 = U3 = +0, so both
// members give M1 exactly: the far field's constant row (one output over a
// constant window) has the bits of every constant row of the layer. The bits
// differ from the direct paths' within float rounding (tested against the
// reference).
//
// A call is cut into segments on one output line (line_segment); the tiles
// covering a segment are staged, per valid (kz, ky) input line, as
// [line][c][tile][cin] (packed or sliced inputs), in chunks that fit
// conv_wino_stage_floats, and a micro-tile of MR tiles x NV vectors of output
// channels runs each of the four GEMMs with the shared FMA core (fma_terms:
// NV weight loads and MR broadcasts per MR*NV FMAs), keeps M_c on the stack,
// and stores the outputs of its tiles that lie in the segment.
//
// Same target pragma and internal linkage as conv_avx512.cpp.
#include <immintrin.h>

#include <cstdint>
#include <type_traits>

#include "kernels/conv_dispatch.h"

#pragma GCC push_options
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq,fma")

namespace ssc::engine {
namespace {

#include "kernels/avx512_fma.h"
#include "kernels/dense_lines.h"

inline int64_t min64(int64_t x, int64_t y) { return x < y ? x : y; }

// Output x of tile T's member k (0 or 1), dilation d.
inline int64_t tile_x(int64_t T, int k, int d) { return 2 * d * (T / d) + T % d + k * d; }

// Stages tiles [T0, T0 + nT) of one input line (at `line`, x = 0): U[c][t][CIN].
template <int CIN>
void stage_line(const float* line, int64_t in_stride, int64_t in_x, int d, int pad, int64_t T0, int64_t nT,
                float* U) {
  for (int64_t t = 0; t < nT; ++t) {
    const int64_t xs = tile_x(T0 + t, 0, d) - pad;
    const float* src[4];
    bool in[4];
    for (int j = 0; j < 4; ++j) {
      const int64_t x = xs + int64_t(j) * d;
      in[j] = x >= 0 && x < in_x;
      src[j] = in[j] ? line + x * in_stride : line;  // no pointer outside the line is formed
    }
    float* u = U + t * CIN;
    const int64_t cs = nT * CIN;  // floats between components
#pragma GCC unroll 4
    for (int c = 0; c < CIN; c += 16) {
      __m512 e[4];
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) e[j] = in[j] ? _mm512_loadu_ps(src[j] + c) : _mm512_setzero_ps();
      _mm512_storeu_ps(u + c, _mm512_sub_ps(e[0], e[2]));
      _mm512_storeu_ps(u + cs + c, _mm512_add_ps(e[1], e[2]));
      _mm512_storeu_ps(u + 2 * cs + c, _mm512_sub_ps(e[2], e[1]));
      _mm512_storeu_ps(u + 3 * cs + c, _mm512_sub_ps(e[1], e[3]));
    }
  }
}

// The outputs of a segment: call rows [o, o + run) are output x [ox0, ox0 + run).
struct Segment {
  int64_t o, ox0, run;
};

// Component c of MR tiles (chunk tiles t0..) x one channel block (c0, width),
// into M[(c*nT + t)*64 + channel].
template <int MR, int NV, int CIN>
void wino_component(const ConvKernelArgs& a, const float* U, int64_t nT, const DenseLine* lines, int nlines, int c,
                    int64_t t0, int c0, __mmask16 m, float* M) {
  const int64_t cout = a.cout;
  float* dst = M + (int64_t(c) * nT + t0) * 64;
  __m512 acc[MR][NV];
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[t][v] = _mm512_setzero_ps();
  for (int l = 0; l < nlines; ++l)
    fma_terms<MR, NV, CIN>(U + ((int64_t(l) * 4 + c) * nT + t0) * CIN,
                           a.weights_wino + ((int64_t(lines[l].k0 / 3) * 4 + c) * CIN) * cout + c0, CIN, cout, m, acc);
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) _mm512_store_ps(dst + t * 64 + 16 * v, acc[t][v]);
}

// The outputs of chunk tiles [0, nT) (absolute T0..) that lie in the segment,
// from their components in M, + bias, + residual, ReLU.
template <int NV>
void wino_store(const ConvKernelArgs& a, const float* M, int64_t nT, int64_t T0, const Segment& seg, int c0,
                __mmask16 m) {
  const int d = a.dense->dilation;
  const bool relu = a.relu;
  for (int64_t t = 0; t < nT; ++t)
    for (int k = 0; k < 2; ++k) {
      const int64_t x = tile_x(T0 + t, k, d);
      if (x < seg.ox0 || x >= seg.ox0 + seg.run) continue;
      const int64_t row = seg.o + (x - seg.ox0);
      float* out = a.out + row * a.out_stride + c0;
      const float* res = a.residual ? a.residual + row * a.residual_stride + c0 : nullptr;
      const float* mt = M + t * 64;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) {
        const __mmask16 mv = v == NV - 1 ? m : __mmask16(0xffff);
        const __m512 m0 = _mm512_load_ps(mt + 16 * v), m1 = _mm512_load_ps(mt + nT * 64 + 16 * v),
                     m2 = _mm512_load_ps(mt + 2 * nT * 64 + 16 * v), m3 = _mm512_load_ps(mt + 3 * nT * 64 + 16 * v);
        __m512 y = k == 0 ? _mm512_add_ps(_mm512_add_ps(m0, m1), m2) : _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
        if (a.bias) y = _mm512_add_ps(y, _mm512_maskz_loadu_ps(mv, a.bias + c0 + 16 * v));
        if (res) y = _mm512_add_ps(y, _mm512_maskz_loadu_ps(mv, res + 16 * v));
        if (relu) y = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(y, _mm512_setzero_ps(), _CMP_GT_OQ), y);  // NaN -> 0
        _mm512_mask_storeu_ps(out + 16 * v, mv, y);
      }
    }
}

// Chunk tiles [0, nT) (absolute T0..) x one channel block: each component
// over every tile (its weights, a quarter of the layer's, stay in cache across
// the tiles) as micro-tiles of MR tiles, then smaller; then the outputs.
template <int MR, int NV, int CIN>
void wino_chunk(const ConvKernelArgs& a, const float* U, int64_t nT, const DenseLine* lines, int nlines, int64_t T0,
                const Segment& seg, int c0, int width, float* M) {
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  for (int c = 0; c < 4; ++c) {
    for_micro_tiles<MR>(nT, [&](auto r, int64_t t) {
      wino_component<decltype(r)::value, NV, CIN>(a, U, nT, lines, nlines, c, t, c0, m, M);
    });
  }
  wino_store<NV>(a, M, nT, T0, seg, c0, m);
}

template <int CIN>
void wino_call(const ConvKernelArgs& a) {
  const DenseConvGeometry& g = *a.dense;
  const int d = g.dilation, pad = g.padding;
  float* const stage = a.scratch;
  constexpr int64_t kTiles = conv_wino_stage_tiles(CIN);
  alignas(64) float M[4 * kTiles * 64];
  DenseLine lines[kMaxDenseKernel * kMaxDenseKernel];
  for (int64_t o = 0; o < a.n_out;) {
    const LineSegment ls = line_segment(a, 1, o, lines);
    const Segment seg{o, ls.ox0, ls.run};
    const int nlines = ls.nlines;
    // The tiles covering the segment: whole blocks of d tiles (2d outputs),
    // in chunks of whole blocks that the stage holds for 9 lines (>= 8 tiles:
    // at least one block).
    const int64_t T_lo = ls.ox0 / (2 * d) * d, T_hi = (ls.ox0 + ls.run - 1) / (2 * d) * d + d;
    const int64_t chunk = kTiles / d * d;
    for (int64_t Tc = T_lo; Tc < T_hi; Tc += chunk) {
      const int64_t nT = min64(chunk, T_hi - Tc);
      for (int l = 0; l < nlines; ++l)
        stage_line<CIN>(a.in + lines[l].off, a.in_stride, g.in_x, d, pad, Tc, nT, stage + int64_t(l) * 4 * nT * CIN);
      for (int c0 = 0; c0 < a.cout; c0 += 64) {
        const int width = int(min64(64, a.cout - c0));
        switch ((width + 15) / 16) {
          case 1: wino_chunk<24, 1, CIN>(a, stage, nT, lines, nlines, Tc, seg, c0, width, M); break;
          case 2: wino_chunk<12, 2, CIN>(a, stage, nT, lines, nlines, Tc, seg, c0, width, M); break;
          case 3: wino_chunk<8, 3, CIN>(a, stage, nT, lines, nlines, Tc, seg, c0, width, M); break;
          default: wino_chunk<6, 4, CIN>(a, stage, nT, lines, nlines, Tc, seg, c0, width, M); break;
        }
      }
    }
    o += ls.run;
  }
}

}  // namespace

void conv_avx512_wino(const ConvKernelArgs& a) {
  switch (a.cin) {
    case 16: return wino_call<16>(a);
    case 32: return wino_call<32>(a);
    case 64: return wino_call<64>(a);
    case 128: return wino_call<128>(a);
    default: return wino_call<256>(a);
  }
}

}  // namespace ssc::engine

#pragma GCC pop_options

namespace ssc::engine {

bool conv_avx512_has_wino_path(const ConvKernelArgs& a) {
  if (!a.dense || !a.weights_wino || !a.scratch || a.nbr || a.in_stride < a.cin || a.K != 27) return false;
  const DenseConvGeometry& g = *a.dense;
  return conv_wino_serves(a.cin, a.cout, g.kernel, g.stride, g.dilation);
}

}  // namespace ssc::engine
