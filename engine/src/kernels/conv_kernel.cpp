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
#include <cassert>
#include <cstring>
#include <string>

#include "ssc/formats/error.h"

namespace ssc::engine {

namespace {
// The table entry of call row o (relative) for offset k, whichever way the
// call gives its table.
inline int64_t entry(const ConvKernelArgs& a, int64_t o, int k) {
  if (a.nbr) return a.nbr[o * a.K + k];
  if (a.dense) return a.dense->tap_row(a.dense->row0 + o, k);
  return o;
}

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
      if (t < rows) r = entry(a, o0 + t, k);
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
  // The AVX-512 kernel stages a dense call's input lines: for packed
  // 16..256 channels (conv_avx512.cpp) and, transposed, for few output
  // channels (conv_avx512_xvec.cpp); nothing else needs scratch (the panels
  // are on the stack); a small positive size keeps callers' buffers valid.
  int64_t n = 64;
  if (conv_dense_staged_cin(cin)) n = conv_dense_stage_floats(cin);
  if (conv_xvec_serves(cin, cout, K)) n = std::max(n, conv_xvec_stage_floats(cin, K));
  if (K == 27 && conv_wino_serves(cin, cout, 3, 1, 1)) n = std::max(n, conv_wino_stage_floats(cin));
  return size_t(n);
}

// The portable loops over the whole call (table, identity or dense geometry,
// whose entries `entry` computes one by one).
static void portable_blocks(const ConvKernelArgs& a) {
  for (int64_t o0 = 0; o0 < a.n_out; o0 += kRows) {
    const int rows = int(std::min<int64_t>(kRows, a.n_out - o0));
    for (int c0 = 0; c0 < a.cout; c0 += kCols) {
      const int width = std::min(kCols, a.cout - c0);
      if (width == kCols) block<false>(a, o0, rows, c0, width);
      else block<true>(a, o0, rows, c0, width);
    }
  }
}

void conv_ungroup(const ConvKernelArgs& a, ConvKernelFn fn) {
  assert(a.dense && a.wino_grouped);
  const WinoGroup w = wino_group(*a.dense, a.dense->row0 / a.dense->out_x);
  ConvKernelArgs b = a;
  b.wino_grouped = false;
  DenseConvGeometry g = *a.dense;
  b.dense = &g;
  for (int m = 0; m < 4; ++m) {
    if (!(w.present >> m & 1u)) continue;
    const int64_t off = wino_member_offset(*a.dense, m & 1, m >> 1);
    g.row0 = a.dense->row0 + off;
    b.out = a.out + off * a.out_stride;
    if (a.residual) b.residual = a.residual + off * a.residual_stride;
    fn(b);
  }
}

void conv_kernel(const ConvKernelArgs& a) {
  // An ISA-specific kernel (AVX-512 / AVX2) when the CPU has it; see conv_dispatch.h.
  if (const ConvKernelFn f = conv_kernel_fast()) return f(a);
  if (a.wino_grouped) return conv_ungroup(a, &conv_kernel);
  if (a.dense) return conv_dense_via_table(a, &conv_kernel);
  portable_blocks(a);
}

// The contract as plain loops, every input value and weight passed through
// `round` first (identity for float32, the bf16 round trip for bf16 mode).
template <class Round>
static void reference_loops(const ConvKernelArgs& a, Round round) {
  for (int64_t o = 0; o < a.n_out; ++o) {
    for (int c = 0; c < a.cout; ++c) {
      double acc = a.bias ? a.bias[c] : 0.0;
      for (int k = 0; k < a.K; ++k) {
        const int64_t r = entry(a, o, k);
        if (r < 0) continue;
        for (int i = 0; i < a.cin; ++i)
          acc += double(round(a.in[r * a.in_stride + i])) *
                 double(round(a.weights[(int64_t(k) * a.cin + i) * a.cout + c]));
      }
      float v = float(acc);
      if (a.residual) v += a.residual[o * a.residual_stride + c];
      if (a.relu) v = v > 0.f ? v : 0.f;
      a.out[o * a.out_stride + c] = v;
    }
  }
}

void conv_kernel_reference(const ConvKernelArgs& a) {
  if (a.wino_grouped) return conv_ungroup(a, &conv_kernel_reference);
  reference_loops(a, [](float x) { return x; });
}

int64_t DenseConvGeometry::tap_row(int64_t o, int k) const {
  const int64_t ox = o % out_x, q = o / out_x, oy = q % out_y, oz = q / out_y;
  const int kx = k % kernel, ky = (k / kernel) % kernel, kz = k / (kernel * kernel);
  const int64_t x = ox * stride - padding + int64_t(kx) * dilation;
  const int64_t y = oy * stride - padding + int64_t(ky) * dilation;
  const int64_t z = oz * stride - padding + int64_t(kz) * dilation;
  if (x < 0 || x >= in_x || y < 0 || y >= in_y || z < 0 || z >= in_z) return -1;
  return (z * in_y + y) * in_x + x;
}

void DenseConvGeometry::fill_table(int64_t o, int64_t n, int32_t* dst) const {
  const int ks = kernel, K = ks * ks * ks;
  int32_t tx[16], ty[16], tz[16];
  for (int64_t r = o; r < o + n; ++r, dst += K) {
    const int64_t ox = r % out_x, q = r / out_x, oy = q % out_y, oz = q / out_y;
    for (int k = 0; k < ks && k < 16; ++k) {
      const int64_t x = ox * stride - padding + int64_t(k) * dilation;
      const int64_t y = oy * stride - padding + int64_t(k) * dilation;
      const int64_t z = oz * stride - padding + int64_t(k) * dilation;
      tx[k] = x >= 0 && x < in_x ? int32_t(x) : -1;
      ty[k] = y >= 0 && y < in_y ? int32_t(y) : -1;
      tz[k] = z >= 0 && z < in_z ? int32_t(z) : -1;
    }
    if (ks > 16) {  // not a shape the models use: the plain per-entry rule
      for (int k = 0; k < K; ++k) dst[k] = int32_t(tap_row(r, k));
      continue;
    }
    int k = 0;
    for (int kz = 0; kz < ks; ++kz)
      for (int ky = 0; ky < ks; ++ky)
        for (int kx = 0; kx < ks; ++kx, ++k)
          dst[k] = tz[kz] < 0 || ty[ky] < 0 || tx[kx] < 0 ? -1 : int32_t((int64_t(tz[kz]) * in_y + ty[ky]) * in_x + tx[kx]);
  }
}

void conv_dense_via_table(const ConvKernelArgs& a, ConvKernelFn fn) {
  constexpr int64_t kEntries = 16384;  // 64 KiB of table on the stack
  alignas(64) int32_t table[kEntries];
  const int K = a.K;
  if (K > kEntries) return portable_blocks(a);  // not even one row fits: entries computed one by one
  int64_t chunk = std::max<int64_t>(1, kEntries / K);
  if (chunk >= 24) chunk -= chunk % 24;  // whole micro-tiles of every kernel
  for (int64_t o = 0; o < a.n_out; o += chunk) {
    const int64_t n = std::min(chunk, a.n_out - o);
    a.dense->fill_table(a.dense->row0 + o, n, table);
    ConvKernelArgs b = a;
    b.dense = nullptr;
    b.nbr = table;
    b.n_out = n;
    b.out = a.out + o * a.out_stride;
    if (a.residual) b.residual = a.residual + o * a.residual_stride;
    fn(b);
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

uint16_t to_bf16(float x) {
  uint32_t b;
  std::memcpy(&b, &x, 4);
  if ((b & 0x7fffffffu) > 0x7f800000u) return uint16_t((b >> 16) | 0x40u);  // quiet NaN
  b += 0x7fffu + ((b >> 16) & 1u);
  return uint16_t(b >> 16);
}

float from_bf16(uint16_t h) {
  const uint32_t b = uint32_t(h) << 16;
  float x;
  std::memcpy(&x, &b, 4);
  return x;
}

std::vector<uint32_t> pack_conv_weights_bf16(const float* packed, int K, int cin, int cout) {
  if (cin % 2) throw Error("pack_conv_weights_bf16: odd input channel count " + std::to_string(cin));
  std::vector<uint32_t> p(size_t(K) * size_t(cin / 2) * size_t(cout));
  for (int k = 0; k < K; ++k)
    for (int i = 0; i < cin; i += 2)
      for (int c = 0; c < cout; ++c) {
        const uint32_t lo = to_bf16(packed[(size_t(k) * cin + i) * cout + c]);
        const uint32_t hi = to_bf16(packed[(size_t(k) * cin + i + 1) * cout + c]);
        p[(size_t(k) * (cin / 2) + i / 2) * cout + c] = lo | (hi << 16);
      }
  return p;
}

std::vector<float> pack_conv_weights_wino(const float* packed, int cin, int cout) {
  static constexpr double F[4][3] = {{1, 0, 0}, {0.5, 0.5, 0.5}, {0.5, -0.5, 0.5}, {0, 0, 1}};
  const size_t plane = size_t(cin) * size_t(cout);
  std::vector<float> p(size_t(64) * plane);
  for (size_t e = 0; e < plane; ++e)
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j)
        for (int l = 0; l < 4; ++l) {
          double s = 0;
          for (int kz = 0; kz < 3; ++kz)
            for (int ky = 0; ky < 3; ++ky)
              for (int kx = 0; kx < 3; ++kx)
                s += F[i][kz] * F[j][ky] * F[l][kx] * packed[size_t((kz * 3 + ky) * 3 + kx) * plane + e];
          p[size_t((i * 4 + j) * 4 + l) * plane + e] = float(s);
        }
  return p;
}

void conv_kernel_reference_bf16(const ConvKernelArgs& a) {
  if (a.wino_grouped) return conv_ungroup(a, &conv_kernel_reference_bf16);
  reference_loops(a, [](float x) { return from_bf16(to_bf16(x)); });
}

bool conv_kernel_uses_bf16(const ConvKernelArgs& a) {
  return a.weights_bf16 && a.dense && a.scratch && selected_isa() == Isa::avx512 && cpu_features().avx512_bf16 &&
         conv_avx512_has_dense_path(a);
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
