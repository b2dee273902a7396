// AVX-512 evaluation of one 4x4x4 block's voxel codes for block_region
// (visibility.cpp): 16 voxels (one z plane of the block) per vector, the
// same IEEE operations per lane as project_voxel_row and
// VoxelGeometry::code_from (no contraction: fp-contract=off below), the
// quad's depth bounds from its corners' depths, and for voxels whose
// nearest pixel has no depth VoxelGeometry::analytic's first test: missing
// depth (-2) unless the projection lies within kQuadEdge of a pixel quad's
// centre. Everything else that code_from leaves pending is handed back
// (BlockCodes::pending) for the scalar analytic and rays.
//
// Compiled for AVX-512 via #pragma GCC target after the standard headers,
// like the convolution kernels; called only when block_codes_available().
#include <immintrin.h>

#include <cfloat>
#include <cstdint>
#include <vector>

#include "kernels/cpu_features.h"
#include "visibility_block.h"

namespace ssc::detail {

bool block_codes_available() { return engine::selected_isa() == engine::Isa::avx512; }

}  // namespace ssc::detail

#pragma GCC push_options
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq")
#pragma GCC optimize("fp-contract=off")
// g++ 12's masked intrinsics (_mm512_maskz_cvttps_epi32, _mm512_min_epi32, ...)
// pass an _mm512_undefined_*() vector (`__Y = __Y`) as their unused merge
// source, which -W(maybe-)uninitialized reports at every inlined call.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"

namespace ssc::detail {
namespace {

// valid_depth (d > 0 and finite) on the lanes of m: for d > 0, finite <=>
// d <= FLT_MAX; NaN fails both ordered compares.
inline __mmask16 valid_lanes(__mmask16 m, __m512 d) {
  return _mm512_mask_cmp_ps_mask(_mm512_mask_cmp_ps_mask(m, d, _mm512_setzero_ps(), _CMP_GT_OQ), d,
                                 _mm512_set1_ps(FLT_MAX), _CMP_LE_OQ);
}

// observed_row's min and max (a < b ? a : b, a > b ? a : b: the same lanes
// for NaN), and the floor of a clamped bound (finite, |x| <= w + 1: exact).
inline __m512 mn(__m512 a, __m512 b) { return _mm512_min_ps(a, b); }
inline __m512 mx(__m512 a, __m512 b) { return _mm512_max_ps(a, b); }
inline __m512i ifloor(__m512 x) {
  return _mm512_cvttps_epi32(_mm512_roundscale_ps(x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
}

// The pixel index v * w + u of each lane.
inline __m512i pixel_index(__m512i u, __m512i v, __m512i w) { return _mm512_add_epi32(_mm512_mullo_epi32(v, w), u); }

// d[v * w + u] on the lanes of m.
inline __m512 gather(__mmask16 m, __m512i u, __m512i v, __m512i w, const float* d) {
  return _mm512_mask_i32gather_ps(_mm512_setzero_ps(), m, pixel_index(u, v, w), d, 4);
}

// A voxel centre in the camera frame from its world offsets (wx, wy, wz),
// VoxelGeometry::code's sums left to right, and its projection.
struct Centre {
  __m512 x, y, z, pu, pv;
};
inline Centre camera_centre(const VoxelCamera& G, __m512 wx, __m512 wy, __m512 wz) {
  Centre c;
  c.x = _mm512_add_ps(
      _mm512_add_ps(_mm512_mul_ps(_mm512_set1_ps(G.r00), wx), _mm512_mul_ps(_mm512_set1_ps(G.r10), wy)),
      _mm512_mul_ps(_mm512_set1_ps(G.r20), wz));
  c.y = _mm512_add_ps(
      _mm512_add_ps(_mm512_mul_ps(_mm512_set1_ps(G.r01), wx), _mm512_mul_ps(_mm512_set1_ps(G.r11), wy)),
      _mm512_mul_ps(_mm512_set1_ps(G.r21), wz));
  c.z = _mm512_add_ps(
      _mm512_add_ps(_mm512_mul_ps(_mm512_set1_ps(G.r02), wx), _mm512_mul_ps(_mm512_set1_ps(G.r12), wy)),
      _mm512_mul_ps(_mm512_set1_ps(G.r22), wz));
  c.pu = _mm512_add_ps(_mm512_div_ps(_mm512_mul_ps(_mm512_set1_ps(G.fx), c.x), c.z), _mm512_set1_ps(G.cx));
  c.pv = _mm512_add_ps(_mm512_div_ps(_mm512_mul_ps(_mm512_set1_ps(G.fy), c.y), c.z), _mm512_set1_ps(G.cy));
  return c;
}

// code_from's nearest pixel (ru, rv) of the lanes of `lanes` in front of the
// camera (in_image: those whose nearest pixel is inside the image), with the
// truncations (tu, tv) and fractions (fu, fv) of the projection.
struct Nearest {
  __m512i tu, tv, ru, rv;
  __m512 fu, fv;
  __mmask16 in_image;
};
inline Nearest nearest_pixel(const VoxelCamera& G, const Centre& c, __mmask16 lanes) {
  const __m512 half = _mm512_set1_ps(0.5f), big = _mm512_set1_ps(8388608.0f);
  const __m512i zero_i = _mm512_setzero_si512(), one_i = _mm512_set1_epi32(1);
  Nearest n;
  // |pu|, |pv| < 2^23 (NaN fails), then round and floor in integers.
  __mmask16 m = _mm512_mask_cmp_ps_mask(lanes, c.z, _mm512_setzero_ps(), _CMP_GT_OQ);
  m = _mm512_mask_cmp_ps_mask(m, _mm512_abs_ps(c.pu), big, _CMP_LT_OQ);
  m = _mm512_mask_cmp_ps_mask(m, _mm512_abs_ps(c.pv), big, _CMP_LT_OQ);
  n.tu = _mm512_maskz_cvttps_epi32(m, c.pu), n.tv = _mm512_maskz_cvttps_epi32(m, c.pv);
  n.fu = _mm512_sub_ps(c.pu, _mm512_cvtepi32_ps(n.tu)), n.fv = _mm512_sub_ps(c.pv, _mm512_cvtepi32_ps(n.tv));
  n.ru = _mm512_sub_epi32(_mm512_mask_add_epi32(n.tu, _mm512_cmp_ps_mask(n.fu, half, _CMP_GE_OQ), n.tu, one_i),
                          _mm512_maskz_mov_epi32(_mm512_cmp_ps_mask(n.fu, _mm512_set1_ps(-0.5f), _CMP_LE_OQ), one_i));
  n.rv = _mm512_sub_epi32(_mm512_mask_add_epi32(n.tv, _mm512_cmp_ps_mask(n.fv, half, _CMP_GE_OQ), n.tv, one_i),
                          _mm512_maskz_mov_epi32(_mm512_cmp_ps_mask(n.fv, _mm512_set1_ps(-0.5f), _CMP_LE_OQ), one_i));
  m = _mm512_mask_cmpge_epi32_mask(m, n.ru, zero_i);
  m = _mm512_mask_cmpge_epi32_mask(m, n.rv, zero_i);
  m = _mm512_mask_cmple_epi32_mask(m, n.ru, _mm512_set1_epi32(G.w - 1));
  n.in_image = _mm512_mask_cmple_epi32_mask(m, n.rv, _mm512_set1_epi32(G.h - 1));
  return n;
}

}  // namespace

bool block_codes_avx512(const VoxelCamera& G, int sx, int sy, int sz, uint64_t live, BlockStop stop,
                        BlockCodes& out) {
  out.out_of_view = out.free_space = out.occluded = out.missing = out.pending = out.pending_valid = 0;
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i vx = _mm512_add_epi32(_mm512_set1_epi32(sx), _mm512_and_si512(lane, _mm512_set1_epi32(3)));
  const __m512i vy = _mm512_add_epi32(_mm512_set1_epi32(sy), _mm512_srli_epi32(lane, 2));
  const __m512 half = _mm512_set1_ps(0.5f), unit = _mm512_set1_ps(G.unit);
  // project_voxel_row: wy from x, wz from y, wx from z, each (i + 0.5) * unit + o - t.
  const __m512 wy = _mm512_sub_ps(
      _mm512_add_ps(_mm512_mul_ps(_mm512_add_ps(_mm512_cvtepi32_ps(vx), half), unit), _mm512_set1_ps(G.o1)),
      _mm512_set1_ps(G.ty));
  const __m512 wz = _mm512_sub_ps(
      _mm512_add_ps(_mm512_mul_ps(_mm512_add_ps(_mm512_cvtepi32_ps(vy), half), unit), _mm512_set1_ps(G.o2)),
      _mm512_set1_ps(G.tz));
  const __m512i zero_i = _mm512_setzero_si512(), one_i = _mm512_set1_epi32(1);
  const __m512i wm1 = _mm512_set1_epi32(G.w - 1), hm1 = _mm512_set1_epi32(G.h - 1), wi = _mm512_set1_epi32(G.w);
  const __m512 zero = _mm512_setzero_ps();
  const __m512 kedge = _mm512_set1_ps(kQuadEdge);
  for (int dz = 0; dz < 4; ++dz) {
    const float wxs = (float(sz + dz) + 0.5f) * G.unit + G.o0 - G.tx;
    const __m512 wx = _mm512_set1_ps(wxs);
    // ccx = r00 wx + r10 wy + r20 wz, left to right, and the same for y and z.
    const Centre cc = camera_centre(G, wx, wy, wz);
    const __m512 ccz = cc.z, pu = cc.pu, pv = cc.pv;
    _mm512_storeu_ps(out.x + 16 * dz, cc.x);
    _mm512_storeu_ps(out.y + 16 * dz, cc.y);
    _mm512_storeu_ps(out.z + 16 * dz, ccz);
    const Nearest np = nearest_pixel(G, cc, __mmask16(0xFFFF));
    const __m512i tu = np.tu, tv = np.tv, ru = np.ru, rv = np.rv;
    const __m512 fu = np.fu, fv = np.fv;
    const __mmask16 in_image = np.in_image;
    const __m512i u0 = _mm512_min_epi32(
        _mm512_max_epi32(_mm512_mask_sub_epi32(tu, _mm512_cmp_ps_mask(fu, zero, _CMP_LT_OQ), tu, one_i), zero_i), wm1);
    const __m512i v0 = _mm512_min_epi32(
        _mm512_max_epi32(_mm512_mask_sub_epi32(tv, _mm512_cmp_ps_mask(fv, zero, _CMP_LT_OQ), tv, one_i), zero_i), hm1);
    __mmask16 fr = 0, oc = 0, pend_valid = 0, dn_valid;
    if (stop == BlockStop::observed) {
      dn_valid = valid_lanes(in_image, gather(in_image, ru, rv, wi, G.d));
      pend_valid = dn_valid;  // free, occluded or decided by a ray: observed in every case
    } else {
      // The clamped quad under the projection (u0 or u1, v0 or v1; u1 =
      // min(u0 + 1, w - 1), v1 likewise: the last column's and row's right
      // and lower corners are themselves), its corners' depths gathered from
      // the depth image. On every lane inside the image the nearest pixel is
      // one of them (ru is u0 or u0 + 1, rv is v0 or v0 + 1), so its depth is
      // selected, not gathered again, and the corners' bounds hold it.
      const __m512i u1 = _mm512_min_epi32(_mm512_add_epi32(u0, one_i), wm1);
      const __m512i v1 = _mm512_min_epi32(_mm512_add_epi32(v0, one_i), hm1);
      const __m512 c00 = gather(in_image, u0, v0, wi, G.d), c10 = gather(in_image, u1, v0, wi, G.d);
      const __m512 c01 = gather(in_image, u0, v1, wi, G.d), c11 = gather(in_image, u1, v1, wi, G.d);
      const __mmask16 right = _mm512_cmpneq_epi32_mask(ru, u0), below = _mm512_cmpneq_epi32_mask(rv, v0);
      const __m512 dn =
          _mm512_mask_mov_ps(_mm512_mask_mov_ps(c00, right, c10), below, _mm512_mask_mov_ps(c01, right, c11));
      dn_valid = valid_lanes(in_image, dn);
      if (dn_valid) {
        // Nearest pixel valid: the valid corners of the quad bound the
        // surface; nearer is free, farther occluded.
        const __mmask16 k00 = valid_lanes(dn_valid, c00), k10 = valid_lanes(dn_valid, c10),
                        k01 = valid_lanes(dn_valid, c01), k11 = valid_lanes(dn_valid, c11);
        __m512 lo = _mm512_set1_ps(__builtin_inff()), hi = _mm512_set1_ps(-__builtin_inff());
        lo = _mm512_mask_min_ps(lo, k00, lo, c00), hi = _mm512_mask_max_ps(hi, k00, hi, c00);
        lo = _mm512_mask_min_ps(lo, k10, lo, c10), hi = _mm512_mask_max_ps(hi, k10, hi, c10);
        lo = _mm512_mask_min_ps(lo, k01, lo, c01), hi = _mm512_mask_max_ps(hi, k01, hi, c01);
        lo = _mm512_mask_min_ps(lo, k11, lo, c11), hi = _mm512_mask_max_ps(hi, k11, hi, c11);
        fr = _mm512_mask_cmp_ps_mask(dn_valid, ccz, lo, _CMP_LT_OQ);
        oc = _mm512_mask_cmp_ps_mask(__mmask16(dn_valid & ~fr), ccz, hi, _CMP_GT_OQ);
        pend_valid = __mmask16(dn_valid & ~fr & ~oc);
      }
    }
    // Nearest pixel without depth: missing depth unless the projection lies
    // within kQuadEdge of a pixel quad's centre in both coordinates
    // (VoxelGeometry::analytic: elsewhere no triangle can hold it).
    const __mmask16 invalid = __mmask16(in_image & ~dn_valid);
    __mmask16 miss = 0;
    if (invalid) {
      const __m512 fu0 = _mm512_roundscale_ps(pu, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
      const __m512 fv0 = _mm512_roundscale_ps(pv, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
      const __m512 du = _mm512_abs_ps(_mm512_sub_ps(_mm512_sub_ps(pu, fu0), half));
      const __m512 dv = _mm512_abs_ps(_mm512_sub_ps(_mm512_sub_ps(pv, fv0), half));
      const __mmask16 centre =
          _mm512_mask_cmp_ps_mask(_mm512_cmp_ps_mask(du, kedge, _CMP_LT_OQ), dv, kedge, _CMP_LT_OQ);
      miss = __mmask16(invalid & ~centre);
    }
    const int s = 16 * dz;
    out.out_of_view |= uint64_t(__mmask16(~in_image)) << s;
    out.free_space |= uint64_t(fr) << s;
    out.occluded |= uint64_t(oc) << s;
    out.missing |= uint64_t(miss) << s;
    out.pending |= uint64_t(__mmask16(pend_valid | (invalid & ~miss))) << s;
    out.pending_valid |= uint64_t(pend_valid) << s;
    const __mmask16 here = __mmask16(live >> s);
    if ((stop == BlockStop::observed && (here & (fr | oc | pend_valid))) ||
        (stop == BlockStop::not_free && (here & (__mmask16(~in_image) | oc | miss))))
      return true;
  }
  return false;
}

void observed_sample_avx512(const VoxelCamera& G, int i0, int n, int by, int bz, int f, uint8_t* out) {
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512 half = _mm512_set1_ps(0.5f), unit = _mm512_set1_ps(G.unit);
  const __m512i wi = _mm512_set1_epi32(G.w);
  const int c = f / 2;
  // VoxelGeometry::code: wy from x, wz from y, wx from z.
  const float wzs = (float(by * f + c) + 0.5f) * G.unit + G.o2 - G.tz;
  const float wxs = (float(bz * f + c) + 0.5f) * G.unit + G.o0 - G.tx;
  const __m512 wx = _mm512_set1_ps(wxs), wz = _mm512_set1_ps(wzs);
  for (int i = 0; i < n; i += 16) {
    const __mmask16 k = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1);
    const __m128i v8 = _mm_maskz_loadu_epi8(k, out + i);
    const __mmask16 open = _mm_mask_cmpge_epu8_mask(k, v8, _mm_set1_epi8(char(kUndecided)));
    if (!open) continue;
    const __m512i vx = _mm512_add_epi32(_mm512_mullo_epi32(_mm512_add_epi32(_mm512_set1_epi32(i0 + i), lane),
                                                           _mm512_set1_epi32(f)),
                                        _mm512_set1_epi32(c));
    const __m512 wy = _mm512_sub_ps(
        _mm512_add_ps(_mm512_mul_ps(_mm512_add_ps(_mm512_cvtepi32_ps(vx), half), unit), _mm512_set1_ps(G.o1)),
        _mm512_set1_ps(G.ty));
    const Nearest np = nearest_pixel(G, camera_centre(G, wx, wy, wz), open);
    const __mmask16 m = np.in_image;
    const __mmask16 in = valid_lanes(m, gather(m, np.ru, np.rv, wi, G.d));
    if (in) _mm_mask_storeu_epi8(out + i, in, _mm_set1_epi8(1));
  }
}

void valid_prefix_row_avx512(const float* d, int w, const uint16_t* up, uint16_t* out) {
  // Inclusive prefix sums of 32 16-bit lanes: lane i += lane i - s for s =
  // 1, 2, 4, 8, 16.
  __m512i shift[5];
  __mmask32 keep[5];
  for (int q = 0; q < 5; ++q) {
    const int sh = 1 << q;
    alignas(64) uint16_t idx[32];
    for (int i = 0; i < 32; ++i) idx[i] = uint16_t(i >= sh ? i - sh : 0);
    shift[q] = _mm512_load_si512(idx);
    keep[q] = __mmask32(0xFFFFFFFFu << sh);
  }
  out[0] = 0;
  uint16_t carry = 0;
  for (int u = 0; u < w; u += 32) {
    const int n = w - u < 32 ? w - u : 32;
    const __mmask32 k = __mmask32(n >= 32 ? 0xFFFFFFFFu : (1u << n) - 1);
    const __mmask16 k1 = __mmask16(k), k2 = __mmask16(k >> 16);
    const __mmask16 va = valid_lanes(k1, _mm512_maskz_loadu_ps(k1, d + u));
    const __mmask16 vb = valid_lanes(k2, _mm512_maskz_loadu_ps(k2, d + u + 16));
    const __mmask32 m = __mmask32(uint32_t(va) | (uint32_t(vb) << 16));
    __m512i x = _mm512_maskz_set1_epi16(m, 1);
    for (int q = 0; q < 5; ++q) x = _mm512_add_epi16(x, _mm512_maskz_permutexvar_epi16(keep[q], shift[q], x));
    x = _mm512_add_epi16(x, _mm512_set1_epi16(short(carry)));
    if (up) x = _mm512_add_epi16(x, _mm512_maskz_loadu_epi16(k, up + u + 1));
    _mm512_mask_storeu_epi16(out + u + 1, k, x);
    carry = uint16_t(carry + __builtin_popcount(uint32_t(m)));
  }
}

bool depth_span_avx512(const float* d, int u0, int u1, float lo, float hi, int& first, int& last) {
  const __m512 vlo = _mm512_set1_ps(lo), vhi = _mm512_set1_ps(hi);
  int a = -1, b = -1;
  for (int u = u0; u <= u1; u += 16) {
    const int n = u1 + 1 - u < 16 ? u1 + 1 - u : 16;
    const __mmask16 k = __mmask16(n >= 16 ? 0xFFFF : (1u << n) - 1);
    const __m512 x = _mm512_maskz_loadu_ps(k, d + u);
    const __mmask16 in = _mm512_mask_cmp_ps_mask(_mm512_mask_cmp_ps_mask(k, x, vlo, _CMP_GE_OQ), x, vhi, _CMP_LE_OQ);
    if (!in) continue;
    if (a < 0) a = u + __builtin_ctz(uint32_t(in));
    b = u + 31 - __builtin_clz(uint32_t(in));
  }
  if (a < 0) return false;
  first = a, last = b;
  return true;
}

void observed_row_avx512(const float* const* zr, const float* const* ur, const float* const* vr, int n, int w, int h,
                         const uint16_t* sat, uint8_t* out) {
  constexpr float m = kBoundsMarginPx;
  const __m512 vm = _mm512_set1_ps(m), half = _mm512_set1_ps(0.5f), lo_clamp = _mm512_set1_ps(-2.0f), uw = _mm512_set1_ps(float(w) + 1.0f),
               vh = _mm512_set1_ps(float(h) + 1.0f), zero = _mm512_setzero_ps();
  const __m512i one = _mm512_set1_epi32(1), izero = _mm512_setzero_si512(), wi = _mm512_set1_epi32(w),
                hi = _mm512_set1_epi32(h), w1 = _mm512_set1_epi32(w - 1), h1 = _mm512_set1_epi32(h - 1),
                sw = _mm512_set1_epi32(w + 1);
  // Entry row + col of the 16-bit table: 4 bytes from its address (the table
  // has an entry to spare at the end), the low 2 its own.
  const auto table = [&](__mmask16 k, __m512i row, __m512i col) {
    return _mm512_mask_i32gather_epi32(izero, k, _mm512_add_epi32(row, col), sat, 2);
  };
  const __m512i low16 = _mm512_set1_epi32(0xFFFF), exact = _mm512_set1_epi32(65535);
  // pixel_rect's clamp: !(x >= -2) ? -2 : (x > top ? top : x).
  const auto clamp = [&](__m512 x, __m512 top) { return mn(mx(x, lo_clamp), top); };
  for (int i = 0; i < n; i += 16) {
    const __mmask16 k = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1);
    __m512 b[6];
    const float* const* rows[3] = {zr, ur, vr};
    for (int q = 0; q < 3; ++q) {
      const float* const* r = rows[q];
      __m512 c[8];
      for (int j = 0; j < 4; ++j) {
        c[2 * j] = _mm512_maskz_loadu_ps(k, r[j] + i);
        c[2 * j + 1] = _mm512_maskz_loadu_ps(k, r[j] + i + 1);
      }
      b[2 * q] = mn(mn(mn(c[0], c[1]), mn(c[2], c[3])), mn(mn(c[4], c[5]), mn(c[6], c[7])));
      b[2 * q + 1] = mx(mx(mx(c[0], c[1]), mx(c[2], c[3])), mx(mx(c[4], c[5]), mx(c[6], c[7])));
    }
    const __m512 zlo = b[0], zhi = b[1], ulo = b[2], uhi = b[3], vlo = b[4], vhi = b[5];
    // pixel_rect
    const __m512 ca = clamp(_mm512_sub_ps(ulo, vm), uw), cb = clamp(_mm512_add_ps(uhi, vm), uw),
                 cc = clamp(_mm512_sub_ps(vlo, vm), vh), ce = clamp(_mm512_add_ps(vhi, vm), vh);
    const __m512i u0 = ifloor(ca), u1 = _mm512_add_epi32(ifloor(cb), one), v0 = ifloor(cc),
                  v1 = _mm512_add_epi32(ifloor(ce), one);
    const __m512i nu0 = ifloor(_mm512_add_ps(ca, half)), nu1 = ifloor(_mm512_add_ps(cb, half)),
                  nv0 = ifloor(_mm512_add_ps(cc, half)), nv1 = ifloor(_mm512_add_ps(ce, half));
    // The quads' corners, clamped to the image.
    const __m512i a0 = _mm512_max_epi32(u0, izero), a1 = _mm512_min_epi32(u1, w1), b0 = _mm512_max_epi32(v0, izero),
                  b1 = _mm512_min_epi32(v1, h1);
    const __mmask16 hits = _mm512_cmple_epi32_mask(a0, a1) & _mm512_cmple_epi32_mask(b0, b1);
    const __m512i ia0 = _mm512_min_epi32(a0, wi), ia1 = _mm512_max_epi32(_mm512_add_epi32(a1, one), izero),
                  ib0 = _mm512_mullo_epi32(_mm512_min_epi32(b0, hi), sw),
                  ib1 = _mm512_mullo_epi32(_mm512_max_epi32(_mm512_add_epi32(b1, one), izero), sw);
    const __mmask16 behind = _mm512_cmp_ps_mask(zhi, _mm512_set1_ps(kBehindZ), _CMP_LT_OQ);
    const __mmask16 near = _mm512_cmp_ps_mask(zlo, _mm512_set1_ps(kFrontZ), _CMP_NGT_UQ);  // !(zlo > kFrontZ)
    const __mmask16 off_image =
        _mm512_cmp_ps_mask(uhi, _mm512_set1_ps(-0.5f - m), _CMP_LT_OQ) |
        _mm512_cmp_ps_mask(vhi, _mm512_set1_ps(-0.5f - m), _CMP_LT_OQ) |
        _mm512_cmp_ps_mask(ulo, _mm512_set1_ps(float(w) - 0.5f + m), _CMP_GT_OQ) |
        _mm512_cmp_ps_mask(vlo, _mm512_set1_ps(float(h) - 0.5f + m), _CMP_GT_OQ);
    // Only the lanes whose verdict depends on a count read the table (the
    // others' counts stay 0 and are not used).
    const __mmask16 ka = k & hits & __mmask16(~(behind | near | off_image));
    const __m512i any = _mm512_and_si512(
        _mm512_add_epi32(_mm512_sub_epi32(_mm512_sub_epi32(table(ka, ib1, ia1), table(ka, ib0, ia1)), table(ka, ib1, ia0)),
                         table(ka, ib0, ia0)),
        low16);
    const __mmask16 any_exact = _mm512_cmple_epi32_mask(
        _mm512_mullo_epi32(_mm512_add_epi32(_mm512_sub_epi32(a1, a0), one), _mm512_add_epi32(_mm512_sub_epi32(b1, b0), one)),
        exact);
    // The nearest pixels, when inside the image.
    const __mmask16 inside = _mm512_cmp_ps_mask(_mm512_sub_ps(ulo, vm), zero, _CMP_GE_OQ) &
                             _mm512_cmp_ps_mask(_mm512_sub_ps(vlo, vm), zero, _CMP_GE_OQ) &
                             _mm512_cmp_ps_mask(_mm512_add_ps(uhi, vm), _mm512_set1_ps(float(w - 1)), _CMP_LE_OQ) &
                             _mm512_cmp_ps_mask(_mm512_add_ps(vhi, vm), _mm512_set1_ps(float(h - 1)), _CMP_LE_OQ);
    const __m512i c1 = _mm512_min_epi32(nu1, w1), d1 = _mm512_min_epi32(nv1, h1);
    const __m512i e0 = _mm512_min_epi32(_mm512_max_epi32(nu0, izero), wi),
                  f0 = _mm512_min_epi32(_mm512_max_epi32(nv0, izero), hi);
    const __m512i ic1 = _mm512_max_epi32(_mm512_add_epi32(c1, one), izero), id0 = _mm512_mullo_epi32(f0, sw),
                  id1 = _mm512_mullo_epi32(_mm512_max_epi32(_mm512_add_epi32(d1, one), izero), sw);
    // (Not the lanes that are out by their count: a zero count decides only
    // up to ValidCounts::kExact pixels, as in observed_row.)
    const __mmask16 kb = ka & inside & __mmask16(~(any_exact & _mm512_cmpeq_epi32_mask(any, izero)));
    const __m512i all = _mm512_and_si512(
        _mm512_add_epi32(_mm512_sub_epi32(_mm512_sub_epi32(table(kb, id1, ic1), table(kb, id0, ic1)), table(kb, id1, e0)),
                         table(kb, id0, e0)),
        low16);
    const __m512i area = _mm512_mullo_epi32(_mm512_add_epi32(_mm512_sub_epi32(c1, nu0), one),
                                            _mm512_add_epi32(_mm512_sub_epi32(d1, nv0), one));
    const __mmask16 full = kb & _mm512_cmple_epi32_mask(area, exact) & _mm512_cmpeq_epi32_mask(all, area);
    const __mmask16 none = off_image | __mmask16(~hits) | (any_exact & _mm512_cmpeq_epi32_mask(any, izero));
    // observed_row's priorities: behind, near, none, full, else undecided.
    __m512i verdict = _mm512_set1_epi32(kUndecided);
    verdict = _mm512_mask_mov_epi32(verdict, full, one);
    verdict = _mm512_mask_mov_epi32(verdict, none, izero);
    verdict = _mm512_mask_mov_epi32(verdict, near, _mm512_set1_epi32(kUndecidedNear));
    verdict = _mm512_mask_mov_epi32(verdict, behind, izero);
    _mm512_mask_cvtepi32_storeu_epi8(out + i, k, verdict);
  }
}

int compact_runs_avx512(const float* d, int w, int n3_shift, int32_t* loc, int32_t* blk, int32_t& valid) {
  const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  const __m512i minus1 = _mm512_set1_epi32(-1), izero = _mm512_setzero_si512();
  __m512i prev = _mm512_set1_epi32(-2);  // lane 15: the previous pixel's key (none before the first)
  int n = 0;
  int32_t nvalid = 0;
  for (int u = 0; u < w; u += 16) {
    const int m = w - u < 16 ? w - u : 16;
    const __mmask16 k = __mmask16(m >= 16 ? 0xFFFF : (1u << m) - 1);
    nvalid += __builtin_popcount(unsigned(valid_lanes(k, _mm512_maskz_loadu_ps(k, d + u))));
    const __m512i i = _mm512_maskz_loadu_epi32(k, loc + u), b = _mm512_maskz_loadu_epi32(k, blk + u);
    const __mmask16 none = _mm512_cmplt_epi32_mask(i, izero);
    const __m512i key =
        _mm512_mask_mov_epi32(_mm512_add_epi32(_mm512_sll_epi32(b, _mm_cvtsi32_si128(n3_shift)), i), none, minus1);
    // Each lane's previous pixel's key: lanes 0..14 shifted up, lane 0 from prev's lane 15.
    const __m512i before = _mm512_alignr_epi32(key, prev, 15);
    const __mmask16 starts = __mmask16(_mm512_cmpneq_epi32_mask(key, before) & k);
    // (Stores at loc + n, blk + n with n <= u: only lanes already read.)
    _mm512_mask_compressstoreu_epi32(loc + n, starts, key);
    _mm512_mask_compressstoreu_epi32(blk + n, starts, _mm512_add_epi32(_mm512_set1_epi32(u), lane));
    n += __builtin_popcount(unsigned(starts));
    prev = key;
  }
  valid += nvalid;
  return n;
}

}  // namespace ssc::detail

#pragma GCC diagnostic pop
#pragma GCC pop_options
