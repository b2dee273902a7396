// Portable convolution kernel (no ISA-specific code; what conv_kernel() runs
// when the CPU has neither AVX-512 nor AVX2+FMA, or under SSC_ISA=portable).
//
// Register blocking in plain C++ that the compiler vectorises at the baseline
// ISA: a block of kRows output rows x kCols output channels is accumulated in
// a local array over the whole reduction (offset k, then input channel i),
// then bias / residual / ReLU are applied on the single store.
//
// Row independence (the contract): each row's sum starts at its bias and adds
// its own (k, i) terms in increasing order, skipping -1 entries; nothing a row
// computes depends on the other rows of its block or call, on the block's
// position, or on how the caller tiled the rows. (The previous Eigen version
// chose its strategy and GEMM blocking per call, so a row could differ in the
// last bits depending on its neighbours.)
#include "kernels/conv_kernel.h"
#include "kernels/conv_dispatch.h"

#include <algorithm>
#include <cstring>

namespace ssc::engine {

namespace {
constexpr int kRows = 4;   // output rows per block
constexpr int kCols = 16;  // output channels per block

// One block: rows o0..o0+rows-1, channels c0..c0+W-1 (W == kCols, or the tail
// width when Tail). The same arithmetic, in the same order, for every row.
template <bool Tail>
void block(const ConvKernelArgs& a, int64_t o0, int rows, int c0, int width) {
  const int W = Tail ? width : kCols;
  float acc[kRows][kCols];
  for (int t = 0; t < kRows; ++t)
    for (int c = 0; c < W; ++c) acc[t][c] = a.bias ? a.bias[c0 + c] : 0.f;
  const int K = a.K, cin = a.cin;
  const int64_t cout = a.cout;
  for (int k = 0; k < K; ++k) {
    const float* src[kRows];
    bool any = false;
    for (int t = 0; t < kRows; ++t) {
      int64_t r = -1;
      if (t < rows) r = a.nbr ? int64_t(a.nbr[(o0 + t) * K + k]) : o0 + t;
      src[t] = r >= 0 ? a.in + r * a.in_stride : nullptr;
      any |= r >= 0;
    }
    if (!any) continue;
    const float* w = a.weights + int64_t(k) * cin * cout + c0;
    for (int i = 0; i < cin; ++i, w += cout) {
      for (int t = 0; t < kRows; ++t) {
        if (!src[t]) continue;
        const float x = src[t][i];
        float* s = acc[t];
        for (int c = 0; c < W; ++c) s[c] += x * w[c];
      }
    }
  }
  for (int t = 0; t < rows; ++t) {
    float* o = a.out + (o0 + t) * a.out_stride + c0;
    const float* r = a.residual ? a.residual + (o0 + t) * a.residual_stride + c0 : nullptr;
    for (int c = 0; c < W; ++c) {
      float v = acc[t][c];
      if (r) v += r[c];
      if (a.relu) v = v > 0.f ? v : 0.f;
      o[c] = v;
    }
  }
}
}  // namespace

size_t conv_kernel_scratch_floats(int cin, int K, int cout) {
  // No kernel needs scratch any more (the fast ones use a stack panel, this
  // one local arrays); a small positive size keeps callers' buffers valid.
  (void)cin, (void)K, (void)cout;
  return 64;
}

void conv_kernel(const ConvKernelArgs& a) {
  // An ISA-specific kernel (AVX-512 / AVX2) when the CPU has it; see conv_dispatch.h.
  if (const ConvKernelFn f = conv_kernel_fast()) return f(a);
  for (int64_t o0 = 0; o0 < a.n_out; o0 += kRows) {
    const int rows = int(std::min<int64_t>(kRows, a.n_out - o0));
    for (int c0 = 0; c0 < a.cout; c0 += kCols) {
      const int width = std::min(kCols, a.cout - c0);
      if (width == kCols) block<false>(a, o0, rows, c0, width);
      else block<true>(a, o0, rows, c0, width);
    }
  }
}

void conv_kernel_reference(const ConvKernelArgs& a) {
  for (int64_t o = 0; o < a.n_out; ++o) {
    for (int c = 0; c < a.cout; ++c) {
      double acc = a.bias ? a.bias[c] : 0.0;
      for (int k = 0; k < a.K; ++k) {
        const int64_t r = a.nbr ? a.nbr[o * a.K + k] : o;
        if (r < 0) continue;
        for (int i = 0; i < a.cin; ++i)
          acc += double(a.in[r * a.in_stride + i]) * double(a.weights[(int64_t(k) * a.cin + i) * a.cout + c]);
      }
      float v = float(acc);
      if (a.residual) v += a.residual[o * a.residual_stride + c];
      if (a.relu) v = v > 0.f ? v : 0.f;
      a.out[o * a.out_stride + c] = v;
    }
  }
}

std::vector<float> pack_conv_weights(const float* w, int cout, int cin, int kernel) {
  const int K = kernel * kernel * kernel;
  std::vector<float> p(size_t(K) * size_t(cin) * size_t(cout));
  for (int co = 0; co < cout; ++co)
    for (int ci = 0; ci < cin; ++ci)
      for (int k = 0; k < K; ++k)
        p[(size_t(k) * cin + ci) * cout + co] = w[(size_t(co) * cin + ci) * K + k];
  return p;
}

std::vector<float> pack_deconv_weights(const float* w, int cin, int cout, int kernel) {
  const int K = kernel * kernel * kernel;
  std::vector<float> p(size_t(K) * size_t(cin) * size_t(cout));
  for (int ci = 0; ci < cin; ++ci)
    for (int co = 0; co < cout; ++co)
      for (int k = 0; k < K; ++k)
        p[(size_t(k) * cin + ci) * cout + co] = w[(size_t(ci) * cout + co) * K + k];
  return p;
}

}  // namespace ssc::engine
