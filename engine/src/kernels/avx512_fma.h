// The AVX-512 FMA core and micro-tile ladder the channel-vector paths share
// (conv_avx512.cpp, conv_avx512_wino.cpp). Included inside each file's anonymous namespace
// after its #pragma GCC target, like rows_gather.h; no standard headers here.

// The low n lanes (all 16 for n >= 16).
inline __mmask16 low_mask(int n) { return n >= 16 ? __mmask16(0xffff) : __mmask16((1u << n) - 1u); }

// acc[t][v] += sum_{i < n} b[t*RS + i] * w[i*cout + 16v ..]: one FMA chain per
// accumulator, terms in increasing i (RS: the row stride of the broadcast
// source, in floats; the last vector of the block masked by m).
template <int MR, int NV, int RS>
inline __attribute__((always_inline)) void fma_terms(const float* b, const float* w, int n, int64_t cout,
                                                     __mmask16 m, __m512 (&acc)[MR][NV]) {
#pragma GCC unroll 2
  for (int i = 0; i < n; ++i) {
    __m512 wv[NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV - 1; ++v) wv[v] = _mm512_loadu_ps(w + 16 * v);
    wv[NV - 1] = _mm512_maskz_loadu_ps(m, w + 16 * (NV - 1));
#pragma GCC unroll 32
    for (int t = 0; t < MR; ++t) {
      const __m512 x = _mm512_set1_ps(b[t * RS + i]);
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[t][v] = _mm512_fmadd_ps(wv[v], x, acc[t][v]);
    }
    w += cout;
  }
}

// Rows [0, n) as micro-tiles of MR rows, then 16, 12, 8, 6, 4, 2, 1 (those
// below MR): body(std::integral_constant<int, R>, first row) per tile.
template <int MR, class F>
inline __attribute__((always_inline)) void for_micro_tiles(int64_t n, F&& body) {
  int64_t j = 0;
  auto go = [&](auto r) {
    constexpr int R = decltype(r)::value;
    if constexpr (R > 0 && R <= MR)
      for (; n - j >= R; j += R) body(r, j);
  };
  go(std::integral_constant<int, MR>{});
  go(std::integral_constant<int, (MR > 16 ? 16 : 0)>{});
  go(std::integral_constant<int, (MR > 12 ? 12 : 0)>{});
  go(std::integral_constant<int, (MR > 8 ? 8 : 0)>{});
  go(std::integral_constant<int, (MR > 6 ? 6 : 0)>{});
  go(std::integral_constant<int, 4>{});
  go(std::integral_constant<int, 2>{});
  go(std::integral_constant<int, 1>{});
}
