// The AVX-512 FMA core the channel-vector paths share (conv_avx512.cpp,
// conv_avx512_wino.cpp). Included inside each file's anonymous namespace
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
