// Portable indirect-GEMM convolution. Two strategies, chosen per tile from the
// table alone (so the choice never depends on threading):
//  * im2col: gather the tile's K*cin inputs (zeros for -1) and do one GEMM
//    per chunk of offsets; best when most entries are valid (dense grids).
//  * per-offset: for each offset gather only the valid rows, GEMM with that
//    offset's [cin x cout] block, scatter-add; best for sparse sets and for
//    transposed maps (one valid offset of 8 per output).
#define EIGEN_DONT_PARALLELIZE  // threads are the executor's; Eigen must not split GEMMs
#include "kernels/conv_kernel.h"
#include "kernels/conv_dispatch.h"

#include <Eigen/Core>
#include <algorithm>
#include <cstring>

namespace ssc::engine {

namespace {
using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MapRM = Eigen::Map<RowMat, Eigen::Unaligned, Eigen::OuterStride<>>;
using CMapRM = Eigen::Map<const RowMat, Eigen::Unaligned, Eigen::OuterStride<>>;

constexpr int64_t kIm2colMaxCols = 2048;

int offsets_per_chunk(int cin, int K) {
  return int(std::clamp<int64_t>(kIm2colMaxCols / std::max(cin, 1), 1, K));
}
}  // namespace

size_t conv_kernel_scratch_floats(int cin, int K, int cout) {
  const int64_t chunk = offsets_per_chunk(cin, K);
  const int64_t im2col = kConvTileRows * chunk * cin;
  const int64_t per_offset = kConvTileRows * cin + kConvTileRows * cout + kConvTileRows;  // A, P, row ids
  return size_t(kConvTileRows * cout + std::max(im2col, per_offset) + 64);
}

static void finish_rows(const ConvKernelArgs& a, int64_t row0, int64_t rows, const float* acc) {
  for (int64_t t = 0; t < rows; ++t) {
    float* o = a.out + (row0 + t) * a.out_stride;
    const float* s = acc + t * a.cout;
    const float* r = a.residual ? a.residual + (row0 + t) * a.residual_stride : nullptr;
    for (int c = 0; c < a.cout; ++c) {
      float v = s[c];
      if (r) v += r[c];
      if (a.relu) v = v > 0.f ? v : 0.f;
      o[c] = v;
    }
  }
}

void conv_kernel(const ConvKernelArgs& a) {
  // An ISA-specific kernel (AVX-512 / AVX2) when the CPU has it; see conv_dispatch.h.
  if (const ConvKernelFn f = conv_kernel_fast()) return f(a);
  const int cin = a.cin, cout = a.cout, K = a.K;
  float* acc = a.scratch;
  float* work = a.scratch + kConvTileRows * cout;
  const Eigen::Map<const RowMat> W(a.weights, int64_t(K) * cin, cout);
  for (int64_t row0 = 0; row0 < a.n_out; row0 += kConvTileRows) {
    const int64_t rows = std::min(kConvTileRows, a.n_out - row0);
    MapRM C(acc, rows, cout, Eigen::OuterStride<>(cout));
    if (a.bias) {
      for (int64_t t = 0; t < rows; ++t) std::memcpy(acc + t * cout, a.bias, sizeof(float) * size_t(cout));
    } else {
      C.setZero();
    }
    if (!a.nbr) {  // identity table: a plain GEMM on the input rows
      CMapRM A(a.in + row0 * a.in_stride, rows, cin, Eigen::OuterStride<>(a.in_stride));
      C.noalias() += A * W;
      finish_rows(a, row0, rows, acc);
      continue;
    }
    const int32_t* nbr = a.nbr + row0 * K;
    int64_t valid = 0;
    for (int64_t e = 0; e < rows * K; ++e) valid += nbr[e] >= 0;
    if (valid == 0) {
      finish_rows(a, row0, rows, acc);
      continue;
    }
    if (2 * valid >= rows * K) {
      const int chunk = offsets_per_chunk(cin, K);
      for (int k0 = 0; k0 < K; k0 += chunk) {
        const int kc = std::min(chunk, K - k0);
        const int64_t cols = int64_t(kc) * cin;
        for (int64_t t = 0; t < rows; ++t) {
          float* dst = work + t * cols;
          for (int k = 0; k < kc; ++k) {
            const int32_t r = nbr[t * K + k0 + k];
            if (r >= 0) std::memcpy(dst + k * cin, a.in + int64_t(r) * a.in_stride, sizeof(float) * size_t(cin));
            else std::memset(dst + k * cin, 0, sizeof(float) * size_t(cin));
          }
        }
        Eigen::Map<const RowMat> A(work, rows, cols);
        C.noalias() += A * W.middleRows(int64_t(k0) * cin, cols);
      }
    } else {
      float* Abuf = work;
      float* Pbuf = work + kConvTileRows * cin;
      int32_t* ids = reinterpret_cast<int32_t*>(Pbuf + kConvTileRows * cout);
      for (int k = 0; k < K; ++k) {
        int64_t m = 0;
        for (int64_t t = 0; t < rows; ++t) {
          const int32_t r = nbr[t * K + k];
          if (r < 0) continue;
          std::memcpy(Abuf + m * cin, a.in + int64_t(r) * a.in_stride, sizeof(float) * size_t(cin));
          ids[m++] = int32_t(t);
        }
        if (m == 0) continue;
        Eigen::Map<const RowMat> A(Abuf, m, cin);
        Eigen::Map<RowMat> P(Pbuf, m, cout);
        P.noalias() = A * W.middleRows(int64_t(k) * cin, cin);
        for (int64_t j = 0; j < m; ++j) {
          float* dst = acc + int64_t(ids[j]) * cout;
          const float* src = Pbuf + j * cout;
          for (int c = 0; c < cout; ++c) dst[c] += src[c];
        }
      }
    }
    finish_rows(a, row0, rows, acc);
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
