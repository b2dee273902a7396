// AVX-512 dense 3x3x3 convolutions, stride 1, float32, by Winograd
// F(2x2x2, 3x3x3): 64 multiplications for a 2x2x2 block of outputs of a
// 3x3x3 window instead of 216, so 27/8 fewer FMAs for the same outputs.
//
// Tiles. Output x pairs with x + d (d = dilation), output line y with y + d
// and plane z with z + d: tile T = (b, p) along x with x0 = 2d*b + p
// (tile_x), and likewise the base line y0 = 2d*(y / 2d) + y % d and plane z0
// of y's and z's groups (wino_group, conv_kernel.h), so tiles are fixed by
// the absolute position, never by a call's rows. A tile reads the 4x4x4
// inputs e[q][r][j] = in[z0 - pad + q*d][y0 - pad + r*d][x0 - pad + j*d] (zero
// outside the grid) and stages, with the 1-D transform
//   t(e0, e1, e2, e3) = (e0 - e2, e1 + e2, e2 - e1, e1 - e3)
// applied along x, then y, then z, the 64 values V[i][j][l] (i along z, j
// along y, l along x). The weights G[i][j][l] = sum over kz, ky, kx of
// F[i][kz] F[j][ky] F[l][kx] g[kz][ky][kx] with
// F = (1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1) are packed once
// (pack_conv_weights_wino, [64][cin][cout]); 64 GEMMs over the input
// channels give M[i][j][l] = sum V[i][j][l] G[i][j][l], and with
//   o0(m0, m1, m2, m3) = (m0 + m1) + m2,   o1(m0, m1, m2, m3) = (m1 - m2) - m3
// the output of member (az, ay, k) (plane z0 + az*d, line y0 + ay*d, x0 + k*d)
// is o_az over i of o_ay over j of o_k over l of M, + bias, + residual, ReLU.
//
// Own taps. o0 reads m0..m2 and o1 m1..m3, and t's first three values read
// e0..e2, its last three e1..e3, along each axis: so member (az, ay, k) reads
// M[i][j][l] only for i in az..az+2, j in ay..ay+2, l in k..k+2, which read the
// inputs of planes az..az+2, rows ay..ay+2 and columns k..k+2 only, its own
// 3x3x3 window. An output depends on its own receptive field alone (what the
// frustum's required masks and the far field's erosion assume of every conv),
// whatever the rest of its tile holds, and is computed by one fixed sequence
// of operations (each M[i][j][l] one FMA chain over the input channels in
// increasing order): independent of the call's rows and of the thread count.
// Over a constant window every V but V[1][1][1] is +0, so every member gives
// M[1][1][1] exactly: the far field's constant row (one output over a
// constant window) has the bits of every constant row.
//
// Groups together. The four lines of a tile group share its tiles; the kernel
// computes a group once when the call holds all its lines inside the grid
// whole, or when the call says so (ConvKernelArgs::wino_grouped: its rows lie on
// base lines and the rows wino_member_offset further are the other members');
// otherwise it computes the tile and keeps its own line's outputs.
//
// A call is cut into segments on one output line (as line_segment does); the
// tiles covering a segment are staged as [64][tile][cin] in chunks of
// conv_wino_stage_tiles; a micro-tile of MR tiles x NV vectors of output
// channels runs each component's GEMM with the shared FMA core (fma_terms),
// keeps M in scratch, and stores the outputs of its tiles that the call owns.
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

// Floats between two components of the stage (nT tiles of `width` floats) or
// of M: a cache line more than the data, so that the 64 components' streams
// (4 KiB apart at 16 tiles x 64 channels) do not share one L1 set.
inline int64_t comp_stride(int64_t nT, int64_t width) { return nT * width + 16; }

// What the staging reads outside the grid: zeros for up to 256 channels.
alignas(64) const float kZeros[256] = {};

// Output x of tile T's member k (0 or 1), dilation d.
inline int64_t tile_x(int64_t T, int k, int d) { return 2 * d * (T / d) + T % d + k * d; }

// Component l of t(e0, e1, e2, e3), from the two inputs it reads.
inline __m512 tcomp(int l, const float* e0, const float* e1, const float* e2, const float* e3) {
  switch (l) {
    case 0: return _mm512_sub_ps(_mm512_loadu_ps(e0), _mm512_loadu_ps(e2));
    case 1: return _mm512_add_ps(_mm512_loadu_ps(e1), _mm512_loadu_ps(e2));
    case 2: return _mm512_sub_ps(_mm512_loadu_ps(e2), _mm512_loadu_ps(e1));
    default: return _mm512_sub_ps(_mm512_loadu_ps(e1), _mm512_loadu_ps(e3));
  }
}
inline void transform(__m512& e0, __m512& e1, __m512& e2, __m512& e3) {
  const __m512 a = _mm512_sub_ps(e0, e2), b = _mm512_add_ps(e1, e2), c = _mm512_sub_ps(e2, e1),
               f = _mm512_sub_ps(e1, e3);
  e0 = a, e1 = b, e2 = c, e3 = f;
}

// Stages tiles [T0, T0 + nT) (input rows `rows[q][r]`, x = 0, null = outside
// the grid): component (i*4 + j)*4 + l of tile t at U[component * cs + t * CIN].
template <int CIN>
void stage_tiles(const float* const rows[4][4], int64_t in_stride, int64_t in_x, int d, int pad, int64_t T0,
                 int64_t nT, float* U) {
  const int64_t cs = comp_stride(nT, CIN);
  for (int64_t t = 0; t < nT; ++t) {
    const int64_t xs = tile_x(T0 + t, 0, d) - pad;
    // Every input of the tile: a pointer into its row, or into kZeros.
    const float* p[4][4][4];
    for (int j = 0; j < 4; ++j) {
      const int64_t x = xs + int64_t(j) * d;
      const bool in = x >= 0 && x < in_x;
      for (int q = 0; q < 4; ++q)
        for (int r = 0; r < 4; ++r) p[q][r][j] = in && rows[q][r] ? rows[q][r] + x * in_stride : kZeros;
    }
    float* u = U + t * CIN;
#pragma GCC unroll 4
    for (int c = 0; c < CIN; c += 16) {
#pragma GCC unroll 4
      for (int l = 0; l < 4; ++l) {
        __m512 X[4][4];  // [q][r]: component l along x, then along y (r -> j), then z (q -> i)
#pragma GCC unroll 4
        for (int q = 0; q < 4; ++q)
#pragma GCC unroll 4
          for (int r = 0; r < 4; ++r) X[q][r] = tcomp(l, p[q][r][0] + c, p[q][r][1] + c, p[q][r][2] + c, p[q][r][3] + c);
#pragma GCC unroll 4
        for (int q = 0; q < 4; ++q) transform(X[q][0], X[q][1], X[q][2], X[q][3]);
#pragma GCC unroll 4
        for (int j = 0; j < 4; ++j) {
          transform(X[0][j], X[1][j], X[2][j], X[3][j]);
#pragma GCC unroll 4
          for (int i = 0; i < 4; ++i) _mm512_storeu_ps(u + ((i * 4 + j) * 4 + l) * cs + c, X[i][j]);
        }
      }
    }
  }
}

// M[c * comp_stride(nT, 64) + t*64 + channel] for component c of MR tiles (chunk tiles t0..)
// x one channel block (c0, width): one FMA chain over the input channels.
template <int MR, int NV, int CIN>
void wino_component(const ConvKernelArgs& a, const float* U, int64_t nT, int c, int64_t t0, int c0, __mmask16 m,
                    float* M) {
  const int64_t cout = a.cout;
  float* dst = M + int64_t(c) * comp_stride(nT, 64) + t0 * 64;
  __m512 acc[MR][NV];
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) acc[t][v] = _mm512_setzero_ps();
  fma_terms<MR, NV, CIN>(U + int64_t(c) * comp_stride(nT, CIN) + t0 * CIN, a.weights_wino + int64_t(c) * CIN * cout + c0, CIN,
                         cout, m, acc);
#pragma GCC unroll 32
  for (int t = 0; t < MR; ++t)
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) _mm512_storeu_ps(dst + t * 64 + 16 * v, acc[t][v]);
}

inline __m512 out_member(int k, __m512 m0, __m512 m1, __m512 m2, __m512 m3) {
  return k == 0 ? _mm512_add_ps(_mm512_add_ps(m0, m1), m2) : _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
}

// The outputs one segment stores: call rows [o, o + run) are output x
// [ox0, ox0 + run) of the group's member (my, mz); `store` holds bit
// ay + 2*az for each member whose rows the segment stores, at `offset[b]`
// rows from its own.
struct Segment {
  int64_t o, ox0, run;
  unsigned store;
  int64_t offset[4];
};

// The outputs of chunk tiles [0, nT) (absolute T0..) that the segment stores,
// from their components in M, + bias, + residual, ReLU.
template <int NV>
void wino_store(const ConvKernelArgs& a, const float* M, int64_t nT, int64_t T0, const Segment& seg, int c0,
                __mmask16 m) {
  const int d = a.dense->dilation;
  const bool relu = a.relu;
  const int64_t cs = comp_stride(nT, 64);
  for (int64_t t = 0; t < nT; ++t)
    for (int k = 0; k < 2; ++k) {
      const int64_t x = tile_x(T0 + t, k, d);
      if (x < seg.ox0 || x >= seg.ox0 + seg.run) continue;
      const float* mt = M + t * 64;
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) {
        const __mmask16 mv = v == NV - 1 ? m : __mmask16(0xffff);
        __m512 zx[4][4];  // [i][j]: o_k over l
        for (int i = 0; i < 4; ++i)
          for (int j = 0; j < 4; ++j) {
            const float* mi = mt + ((i * 4 + j) * 4) * cs + 16 * v;
            zx[i][j] = out_member(k, _mm512_loadu_ps(mi), _mm512_loadu_ps(mi + cs), _mm512_loadu_ps(mi + 2 * cs),
                                  _mm512_loadu_ps(mi + 3 * cs));
          }
        const __m512 bias = a.bias ? _mm512_maskz_loadu_ps(mv, a.bias + c0 + 16 * v) : _mm512_setzero_ps();
        for (int ay = 0; ay < 2; ++ay) {
          if (!(seg.store & (0x5u << ay))) continue;  // neither (ay, 0) nor (ay, 1)
          __m512 zy[4];
          for (int i = 0; i < 4; ++i) zy[i] = out_member(ay, zx[i][0], zx[i][1], zx[i][2], zx[i][3]);
          for (int az = 0; az < 2; ++az) {
            const int b = ay + 2 * az;
            if (!(seg.store >> b & 1u)) continue;
            const int64_t row = seg.o + (x - seg.ox0) + seg.offset[b];
            float* out = a.out + row * a.out_stride + c0;
            __m512 y = out_member(az, zy[0], zy[1], zy[2], zy[3]);
            if (a.bias) y = _mm512_add_ps(y, bias);
            if (a.residual)
              y = _mm512_add_ps(y, _mm512_maskz_loadu_ps(mv, a.residual + row * a.residual_stride + c0 + 16 * v));
            if (relu) y = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(y, _mm512_setzero_ps(), _CMP_GT_OQ), y);  // NaN -> 0
            _mm512_mask_storeu_ps(out + 16 * v, mv, y);
          }
        }
      }
    }
}

// Chunk tiles [0, nT) (absolute T0..) x one channel block: each component
// over every tile (its weights, 1/64 of the layer's, stay in cache across the
// tiles) as micro-tiles of MR tiles, then smaller; then the outputs.
template <int MR, int NV, int CIN>
void wino_chunk(const ConvKernelArgs& a, const float* U, int64_t nT, int64_t T0, const Segment& seg, int c0,
                int width, float* M) {
  const __mmask16 m = low_mask(width - 16 * (NV - 1));
  for (int c = 0; c < 64; ++c)
    for_micro_tiles<MR>(nT, [&](auto r, int64_t t) {
      wino_component<decltype(r)::value, NV, CIN>(a, U, nT, c, t, c0, m, M);
    });
  wino_store<NV>(a, M, nT, T0, seg, c0, m);
}

template <int CIN>
void wino_call(const ConvKernelArgs& a) {
  const DenseConvGeometry& g = *a.dense;
  const int d = g.dilation, pad = g.padding;
  constexpr int64_t kTiles = conv_wino_stage_tiles(CIN);
  float* const stage = a.scratch;
  float* const M = a.scratch + 64 * comp_stride(kTiles, CIN);
  const int64_t X = g.out_x;
  // Whether output line L (linear, z*out_y + y) lies whole in the call.
  auto whole = [&](int64_t L) { return L * X >= g.row0 && (L + 1) * X <= g.row0 + a.n_out; };
  for (int64_t o = 0; o < a.n_out;) {
    const int64_t lin = g.row0 + o;
    const int64_t ox0 = lin % X, L = lin / X;
    const int64_t run = min64(a.n_out - o, X - ox0);
    const WinoGroup w = wino_group(g, L);
    const int own = w.my + 2 * w.mz;
    Segment seg{o, ox0, run, 1u << own, {}};
    bool group = a.wino_grouped;
    if (a.wino_grouped) {  // the contract: a base line with another member in the grid
      assert(own == 0 && w.present != 1u);
    } else if (w.present != 1u) {
      group = true;
      for (int b = 0; b < 4; ++b)
        if (w.present >> b & 1u) group = group && whole(w.base_line + wino_member_offset(g, b & 1, b >> 1) / X);
      if (group && own != 0) {  // the base line's segment stored this line
        o += run;
        continue;
      }
    }
    const int64_t own_offset = wino_member_offset(g, w.my, w.mz);
    for (int b = 0; b < 4; ++b) seg.offset[b] = wino_member_offset(g, b & 1, b >> 1) - own_offset;
    if (group) seg.store = w.present;
    const float* rows[4][4];
    const int64_t y0 = w.base_line % g.out_y, z0 = w.base_line / g.out_y;
    for (int q = 0; q < 4; ++q) {
      const int64_t iz = z0 - pad + int64_t(q) * d;
      for (int r = 0; r < 4; ++r) {
        const int64_t iy = y0 - pad + int64_t(r) * d;
        rows[q][r] = iz >= 0 && iz < g.in_z && iy >= 0 && iy < g.in_y
                         ? a.in + (iz * g.in_y + iy) * g.in_x * a.in_stride
                         : nullptr;
      }
    }
    // The tiles covering the segment: whole blocks of d tiles (2d outputs),
    // in chunks of whole blocks that the stage holds.
    const int64_t T_lo = ox0 / (2 * d) * d, T_hi = (ox0 + run - 1) / (2 * d) * d + d;
    const int64_t chunk = kTiles / d * d;
    for (int64_t Tc = T_lo; Tc < T_hi; Tc += chunk) {
      const int64_t nT = min64(chunk, T_hi - Tc);
      stage_tiles<CIN>(rows, a.in_stride, g.in_x, d, pad, Tc, nT, stage);
      for (int c0 = 0; c0 < a.cout; c0 += 64) {
        const int width = int(min64(64, a.cout - c0));
        switch ((width + 15) / 16) {
          case 1: wino_chunk<24, 1, CIN>(a, stage, nT, Tc, seg, c0, width, M); break;
          case 2: wino_chunk<12, 2, CIN>(a, stage, nT, Tc, seg, c0, width, M); break;
          case 3: wino_chunk<8, 3, CIN>(a, stage, nT, Tc, seg, c0, width, M); break;
          default: wino_chunk<6, 4, CIN>(a, stage, nT, Tc, seg, c0, width, M); break;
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
