// AVX-512 dense 3x3x3 convolutions, stride 1, float32, by Winograd
// F(2x2, 3x3) over (y, x) per kz plane: 16 multiplications for a 2x2 block of
// outputs of a 3x3 window instead of 36, so 2.25x fewer FMAs for the same
// outputs.
//
// Tiles. Output x pairs with x + d (d = dilation) and output line y with
// y + d: tile T = (b, p) along x with x0 = 2d*b + p (tile_x), and likewise the
// lower line y0 = 2d*(y / 2d) + y % d of y's pair, so tiles are fixed by the
// absolute position, never by a call's rows. Per valid kz plane a tile reads
// the 4x4 inputs e[r][j] = in[z][y0 - pad + r*d][x0 - pad + j*d] (zero outside
// the grid) and stages, with the 1-D transform
//   t(e0, e1, e2, e3) = (e0 - e2, e1 + e2, e2 - e1, e1 - e3)
// applied along x to every row r (X[r] = t(e[r][.])) and then along y to
// every column (V[.][j] = t(X[.][j])), the 16 values V[i][j]. The weights of
// plane kz, G[i][j] = sum over ky, kx of F[i][ky] F[j][kx] g[ky][kx] with
// F = (1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1), are packed once
// (pack_conv_weights_wino, [3][16][cin][cout]); 16 GEMMs over (plane, input
// channel) give M[i][j] = sum V[i][j] G[i][j], and with
//   o0(m0, m1, m2, m3) = (m0 + m1) + m2,   o1(m0, m1, m2, m3) = (m1 - m2) - m3
// the output of member (a, k) (line y0 + a*d, x0 + k*d) is
// o_a(Z[0..3]) with Z[i] = o_k(M[i][0..3]), + bias, + residual, ReLU.
//
// Own taps. o0 reads m0..m2 and o1 m1..m3, and t's first three values read
// e0..e2, its last three e1..e3: so member (a, k) reads M[i][j] only for
// i in a..a+2, j in k..k+2, which read the inputs of rows a..a+2 and columns
// k..k+2 only, its own 3x3 window. An output depends on its own receptive
// field alone (what the frustum's required masks and the far field's erosion
// assume of every conv), whatever the rest of its tile holds, and is computed
// by one fixed sequence of operations (each M[i][j] one FMA chain over
// (plane, input channel) in increasing order): independent of the call's rows
// and of the thread count. Over a constant window every V but V[1][1] is +0,
// so every member gives M[1][1] exactly: the far field's constant row (one
// output over a constant window) has the bits of every constant row.
//
// Lines together. A call's output line and its partner line (y0 and y0 + d)
// share the tile; the kernel computes a pair once when the call holds both
// whole lines, or when the call says so (ConvKernelArgs::wino_pair: its rows
// lie on lower lines and the rows wino_pair_offset further are the partner
// line's);
// otherwise it computes the tile and keeps its own line's outputs.
//
// A call is cut into segments on one output line (as line_segment does); the tiles
// covering a segment are staged per valid kz plane as [plane][16][tile][cin]
// in chunks that fit conv_wino_stage_floats; a micro-tile of MR tiles x NV
// vectors of output channels runs each GEMM with the shared FMA core
// (fma_terms), keeps M in scratch, and stores the outputs of its tiles that
// the call owns.
//
// Same target pragma and internal linkage as conv_avx512.cpp.
#include <immintrin.h>

#include <cassert>
#include <cstdint>
#include <type_traits>

#include "kernels/conv_dispatch.h"

#pragma GCC push_options
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq,fma")

namespace ssc::engine {
namespace {

#include "kernels/avx512_fma.h"

inline int64_t min64(int64_t x, int64_t y) { return x < y ? x : y; }

// Whether a chunk runs its GEMMs plane by plane (wino_chunk): a component's
// weights for one plane are `plane_bytes` (CIN x the block's output
// channels), nT the chunk's tiles. Measured (docs/performance.md, session
// 10): 64 -> 64 (16 KiB a plane, three planes the size of L1) 13-25% less time at
// 60x36x60 (bench_conv k3_c64_wino), 32 -> 32 on 120-voxel lines (4 KiB, 60
// tiles) 12-20% less in SSCNet's conv2_2; 32 -> 32 and 32 -> 64 on 60-voxel
// lines and 16 -> 32 on 120-voxel ones 2-12% slower in plane order, so they
// keep the component order.
inline bool plane_outer(int64_t plane_bytes, int64_t nT) {
  return plane_bytes >= 16384 || (plane_bytes >= 4096 && nT >= 48);
}

// Output x of tile T's member k (0 or 1), dilation d.
inline int64_t tile_x(int64_t T, int k, int d) { return 2 * d * (T / d) + T % d + k * d; }

struct T4 {
  __m512 v[4];
};
inline T4 transform(__m512 e0, __m512 e1, __m512 e2, __m512 e3) {
  return T4{{_mm512_sub_ps(e0, e2), _mm512_add_ps(e1, e2), _mm512_sub_ps(e2, e1), _mm512_sub_ps(e1, e3)}};
}

// Stages tiles [T0, T0 + nT) of one kz plane (input rows `rows[r]`, x = 0,
// null = outside the grid): U[i*4 + j][t][CIN].
template <int CIN>
void stage_plane(const float* const rows[4], int64_t in_stride, int64_t in_x, int d, int pad, int64_t T0, int64_t nT,
                 float* U) {
  const int64_t cs = nT * CIN;  // floats between components
  for (int64_t t = 0; t < nT; ++t) {
    const int64_t xs = tile_x(T0 + t, 0, d) - pad;
    int64_t off[4];
    bool in[4];
    for (int j = 0; j < 4; ++j) {
      const int64_t x = xs + int64_t(j) * d;
      in[j] = x >= 0 && x < in_x;
      off[j] = in[j] ? x * in_stride : 0;  // no pointer outside a row is formed
    }
    float* u = U + t * CIN;
#pragma GCC unroll 4
    for (int c = 0; c < CIN; c += 16) {
      T4 X[4];
#pragma GCC unroll 4
      for (int r = 0; r < 4; ++r) {
        __m512 e[4];
#pragma GCC unroll 4
        for (int j = 0; j < 4; ++j)
          e[j] = rows[r] && in[j] ? _mm512_loadu_ps(rows[r] + off[j] + c) : _mm512_setzero_ps();
        X[r] = transform(e[0], e[1], e[2], e[3]);
      }
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) {
        const T4 V = transform(X[0].v[j], X[1].v[j], X[2].v[j], X[3].v[j]);
#pragma GCC unroll 4
        for (int i = 0; i < 4; ++i) _mm512_storeu_ps(u + (i * 4 + j) * cs + c, V.v[i]);
      }
    }
  }
}

// M[(c*nT + t)*64 + channel] for component c of MR tiles (chunk tiles t0..)
// x one channel block (c0, width): the chain over the valid planes
// [p0, p1), continued from M when p0 > 0 (a float stored and loaded is the
// same float, so over [0, 1), [1, 2), [2, 3) it is the chain over [0, 3)).
template <int MR, int NV, int CIN>
void wino_component(const ConvKernelArgs& a, const float* U, int64_t nT, const int* kz, int p0, int p1, int c,
                    int64_t t0, int c0, __mmask16 m, float* M) {
  const int64_t cout = a.cout;
  float* dst = M + (int64_t(c) * nT + t0) * 64;
  __m512 acc[MR][NV];
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[t][v] = p0 == 0 ? _mm512_setzero_ps() : _mm512_loadu_ps(dst + t * 64 + 16 * v);
  for (int p = p0; p < p1; ++p)
    fma_terms<MR, NV, CIN>(U + ((int64_t(p) * 16 + c) * nT + t0) * CIN,
                           a.weights_wino + ((int64_t(kz[p]) * 16 + c) * CIN) * cout + c0, CIN, cout, m, acc);
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) _mm512_storeu_ps(dst + t * 64 + 16 * v, acc[t][v]);
}

inline __m512 out_member(int k, __m512 m0, __m512 m1, __m512 m2, __m512 m3) {
  return k == 0 ? _mm512_add_ps(_mm512_add_ps(m0, m1), m2) : _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
}

// The outputs one segment stores: call rows [o, o + run) are output x
// [ox0, ox0 + run) of member line `member` (0 lower, 1 upper) of the pair;
// with `both` (member 0), rows [o + wino_pair_offset, ...) are the upper
// line's.
struct Segment {
  int64_t o, ox0, run;
  int member;
  bool both;
};

// The outputs of chunk tiles [0, nT) (absolute T0..) that the segment stores,
// from their components in M, + bias, + residual, ReLU.
template <int NV>
void wino_store(const ConvKernelArgs& a, const float* M, int64_t nT, int64_t T0, const Segment& seg, int c0,
                __mmask16 m) {
  const int d = a.dense->dilation;
  const bool relu = a.relu;
  const int64_t cs = nT * 64, partner = wino_pair_offset(*a.dense);
  for (int64_t t = 0; t < nT; ++t)
    for (int k = 0; k < 2; ++k) {
      const int64_t x = tile_x(T0 + t, k, d);
      if (x < seg.ox0 || x >= seg.ox0 + seg.run) continue;
      const float* mt = M + t * 64;
      for (int am = 0; am < 2; ++am) {
        if (!seg.both && am != seg.member) continue;
        const int64_t row = seg.o + (x - seg.ox0) + (seg.both && am == 1 ? partner : 0);
        float* out = a.out + row * a.out_stride + c0;
        const float* res = a.residual ? a.residual + row * a.residual_stride + c0 : nullptr;
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) {
          const __mmask16 mv = v == NV - 1 ? m : __mmask16(0xffff);
          __m512 z[4];
          for (int i = 0; i < 4; ++i) {
            const float* mi = mt + (i * 4) * cs + 16 * v;
            z[i] = out_member(k, _mm512_loadu_ps(mi), _mm512_loadu_ps(mi + cs), _mm512_loadu_ps(mi + 2 * cs),
                              _mm512_loadu_ps(mi + 3 * cs));
          }
          __m512 y = out_member(am, z[0], z[1], z[2], z[3]);
          if (a.bias) y = _mm512_add_ps(y, _mm512_maskz_loadu_ps(mv, a.bias + c0 + 16 * v));
          if (res) y = _mm512_add_ps(y, _mm512_maskz_loadu_ps(mv, res + 16 * v));
          if (relu) y = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(y, _mm512_setzero_ps(), _CMP_GT_OQ), y);  // NaN -> 0
          _mm512_mask_storeu_ps(out + 16 * v, mv, y);
        }
      }
    }
}

// Chunk tiles [0, nT) (absolute T0..) x one channel block: each component
// over every tile (its weights, 1/16 of the layer's, stay in cache across the
// tiles) as micro-tiles of MR tiles, then smaller; then the outputs.
template <int MR, int NV, int CIN>
void wino_chunk(const ConvKernelArgs& a, const float* U, int64_t nT, const int* kz, int nplanes, int64_t T0,
                const Segment& seg, int c0, int width, float* M) {
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  // Component by component, each micro-tile's chain over all the planes; or,
  // where plane_outer says so, each plane over all the chunk's micro-tiles
  // before the next (its weights stay in L1 across them), the chains
  // continued through M: the same FMAs in the same order.
  const bool by_plane = plane_outer(int64_t(CIN) * 16 * NV * 4, nT);
  for (int c = 0; c < 16; ++c) {
    if (by_plane) {
      for (int p = 0; p < nplanes; ++p)
        for_micro_tiles<MR>(nT, [&](auto r, int64_t t) {
          wino_component<decltype(r)::value, NV, CIN>(a, U, nT, kz, p, p + 1, c, t, c0, m, M);
        });
    } else {
      for_micro_tiles<MR>(nT, [&](auto r, int64_t t) {
        wino_component<decltype(r)::value, NV, CIN>(a, U, nT, kz, 0, nplanes, c, t, c0, m, M);
      });
    }
  }
  wino_store<NV>(a, M, nT, T0, seg, c0, m);
}

template <int CIN>
void wino_call(const ConvKernelArgs& a) {
  const DenseConvGeometry& g = *a.dense;
  const int d = g.dilation, pad = g.padding;
  constexpr int64_t kTiles = conv_wino_stage_tiles(CIN);
  float* const stage = a.scratch;
  float* const M = a.scratch + conv_wino_stage_floats(CIN) - 16 * kTiles * 64;
  const int64_t X = g.out_x;
  // Whether output line L (linear, z*out_y + y) lies whole in the call.
  auto whole = [&](int64_t L) { return L * X >= g.row0 && (L + 1) * X <= g.row0 + a.n_out; };
  for (int64_t o = 0; o < a.n_out;) {
    const int64_t lin = g.row0 + o;
    const int64_t ox0 = lin % X, L = lin / X, oy = L % g.out_y, oz = L / g.out_y;
    const int64_t run = min64(a.n_out - o, X - ox0);
    const int member = int(oy % (2 * d) / d);
    const int64_t y0 = oy - int64_t(member) * d;
    Segment seg{o, ox0, run, member, false};
    if (a.wino_pair) {  // the contract: a lower line whose partner is in the grid
      assert(member == 0 && y0 + d < g.out_y);
      seg.both = true;
    } else if (y0 + d < g.out_y && whole(L - member * d) && whole(L - member * d + d)) {
      if (member == 1) {  // the lower line's segment stored this line
        o += run;
        continue;
      }
      seg.both = true;
    }
    int kz[3];
    const float* rows[3][4];
    int nplanes = 0;
    for (int k = 0; k < 3; ++k) {
      const int64_t iz = oz - pad + int64_t(k) * d;
      if (iz < 0 || iz >= g.in_z) continue;
      kz[nplanes] = k;
      for (int r = 0; r < 4; ++r) {
        const int64_t iy = y0 - pad + int64_t(r) * d;
        rows[nplanes][r] = iy >= 0 && iy < g.in_y ? a.in + (iz * g.in_y + iy) * g.in_x * a.in_stride : nullptr;
      }
      ++nplanes;
    }
    // The tiles covering the segment: whole blocks of d tiles (2d outputs),
    // in chunks of whole blocks that the stage holds for 3 planes.
    const int64_t T_lo = ox0 / (2 * d) * d, T_hi = (ox0 + run - 1) / (2 * d) * d + d;
    const int64_t chunk = kTiles / d * d;
    for (int64_t Tc = T_lo; Tc < T_hi; Tc += chunk) {
      const int64_t nT = min64(chunk, T_hi - Tc);
      for (int p = 0; p < nplanes; ++p)
        stage_plane<CIN>(rows[p], a.in_stride, g.in_x, d, pad, Tc, nT, stage + int64_t(p) * 16 * nT * CIN);
      for (int c0 = 0; c0 < a.cout; c0 += 64) {
        const int width = int(min64(64, a.cout - c0));
        switch ((width + 15) / 16) {
          case 1: wino_chunk<24, 1, CIN>(a, stage, nT, kz, nplanes, Tc, seg, c0, width, M); break;
          case 2: wino_chunk<12, 2, CIN>(a, stage, nT, kz, nplanes, Tc, seg, c0, width, M); break;
          case 3: wino_chunk<8, 3, CIN>(a, stage, nT, kz, nplanes, Tc, seg, c0, width, M); break;
          default: wino_chunk<6, 4, CIN>(a, stage, nT, kz, nplanes, Tc, seg, c0, width, M); break;
        }
      }
    }
    o += run;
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
