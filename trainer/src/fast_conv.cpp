// Float fast path of the training convolutions (fast_conv.h).
#include "fast_conv.h"

#include <omp.h>

#include <algorithm>
#include <cstring>

#include "kernels/conv_kernel.h"
#include "ssc/formats/error.h"

namespace ssc::train {

namespace {

// Per-thread buffers that only grow: after the first step nothing is allocated.
struct Scratch {
  std::vector<float> f[5];
  std::vector<int32_t> table;
  float* floats(int slot, size_t n) {
    auto& v = f[slot];
    if (v.size() < n + 16) v.resize(n + 16);
    // 64-byte aligned start (conv_kernel's scratch contract).
    auto p = reinterpret_cast<uintptr_t>(v.data());
    return reinterpret_cast<float*>((p + 63) & ~uintptr_t(63));
  }
  int32_t* ints(size_t n) {
    if (table.size() < n) table.resize(n);
    return table.data();
  }
};
Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

template <class F>
void parallel_for(int64_t items, int threads, F&& body) {
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && items > 1)
  for (int64_t i = 0; i < items; ++i) body(i);
}

// Rows per conv_kernel call in forward / dX (a multiple of kConvTileRows).
constexpr int64_t kFwdTile = 4 * engine::kConvTileRows;
// Rows per GEMM of the weight-gradient chain (the reduction depth of one call).
constexpr int64_t kDwSub = 64;

// Weight-gradient reduction chunks: a pure function of the row count (so the
// summation order never depends on the thread count), coarse enough that the
// per-chunk partials stay small.
int64_t dw_chunk_rows(int64_t rows) {
  const int64_t c = std::max<int64_t>(8192, (rows + 7) / 8);
  return (c + kDwSub - 1) / kDwSub * kDwSub;
}

}  // namespace

void fast_conv_forward(const KernelMap& map, const Batch<float>& in, const float* packed, const float* bias,
                       bool relu, Batch<float>& out, int threads) {
  const int K = map.volume(), cin = in.c, cout = out.c;
  const int64_t rows = out.rows, tiles = (rows + kFwdTile - 1) / kFwdTile;
  if (map.rows() != rows || map.input().size() != in.rows)
    throw Error("trainer: convolution map does not match its tensors");
  const bool ident = map.identity();
  parallel_for(int64_t(in.n) * tiles, threads, [&](int64_t item) {
    const int s = int(item / tiles);
    const int64_t r0 = (item % tiles) * kFwdTile, t = std::min(kFwdTile, rows - r0);
    Scratch& sc = scratch();
    engine::ConvKernelArgs a;
    a.cin = cin;
    a.K = K;
    a.n_out = t;
    a.weights = packed;
    a.bias = bias;
    a.out = out.sample(s) + r0 * cout;
    a.out_stride = cout;
    a.cout = cout;
    a.relu = relu;
    a.in_stride = cin;
    if (ident) {
      a.in = in.sample(s) + r0 * cin;
      a.nbr = nullptr;
    } else {
      a.in = in.sample(s);
      a.nbr = map.range(r0, r0 + t, sc.ints(size_t(t) * size_t(K)));
    }
    a.scratch = sc.floats(4, engine::conv_kernel_scratch_floats(cin, K, cout));
    engine::conv_kernel(a);
  });
}

void fast_conv_backward_weights(const KernelMap& fmap, const KernelMap& bmap, const Batch<float>& in,
                                const Batch<float>& dout, float* dpacked, float* dbias, int threads) {
  const int K = fmap.volume(), cin = in.c, cout = dout.c;
  if (bmap.volume() != K) throw Error("trainer: convolution maps of different kernel volumes");
  // S supplies the m rows of the result (read transposed), G the gathered
  // K*c2 columns; rows are S's rows, the map gives G's row per offset.
  const bool transposed = fmap.geometry().transposed;
  const Batch<float>& S = transposed ? in : dout;
  const Batch<float>& G = transposed ? dout : in;
  const KernelMap& gmap = transposed ? bmap : fmap;
  const int m = S.c, c2 = G.c, cols = K * c2;
  const int64_t rows = S.rows;
  if (gmap.rows() != rows || gmap.input().size() != G.rows)
    throw Error("trainer: convolution map does not match its tensors");
  const int64_t chunk = dw_chunk_rows(rows), chunks = (rows + chunk - 1) / chunk;
  const int64_t items = int64_t(S.n) * chunks, rsize = int64_t(m) * cols;
  thread_local std::vector<float> partial_buf;  // the caller's; workers write disjoint parts
  if (partial_buf.size() < size_t(items * rsize)) partial_buf.resize(size_t(items * rsize));
  float* partial = partial_buf.data();
  parallel_for(items, threads, [&](int64_t item) {
    const int s = int(item / chunks);
    const int64_t c0 = (item % chunks) * chunk, c1 = std::min(rows, c0 + chunk);
    Scratch& sc = scratch();
    float* St = sc.floats(0, size_t(m) * kDwSub);
    float* B = sc.floats(1, size_t(kDwSub) * size_t(cols));
    float* R[2] = {sc.floats(2, size_t(rsize)), sc.floats(3, size_t(rsize))};
    float* ks = sc.floats(4, engine::conv_kernel_scratch_floats(int(kDwSub), 1, cols));
    int32_t* tab = sc.ints(size_t(kDwSub) * size_t(K));
    const float* src = S.sample(s);
    const float* gsrc = G.sample(s);
    int cur = 0;
    bool first = true;
    for (int64_t r0 = c0; r0 < c1; r0 += kDwSub) {
      const int64_t t = std::min(kDwSub, c1 - r0);
      for (int64_t i = 0; i < t; ++i) {
        const float* row = src + (r0 + i) * m;
        for (int j = 0; j < m; ++j) St[int64_t(j) * t + i] = row[j];
      }
      const int32_t* nbr = gmap.range(r0, r0 + t, tab);
      for (int64_t i = 0; i < t; ++i) {
        float* dst = B + i * cols;
        for (int k = 0; k < K; ++k) {
          const int32_t r = nbr[i * K + k];
          if (c2 == 1) dst[k] = r >= 0 ? gsrc[r] : 0.0f;
          else if (r >= 0) std::memcpy(dst + int64_t(k) * c2, gsrc + int64_t(r) * c2, sizeof(float) * size_t(c2));
          else std::memset(dst + int64_t(k) * c2, 0, sizeof(float) * size_t(c2));
        }
      }
      engine::ConvKernelArgs a;
      a.in = St;
      a.in_stride = t;
      a.cin = int(t);
      a.nbr = nullptr;
      a.K = 1;
      a.n_out = m;
      a.weights = B;
      a.residual = first ? nullptr : R[cur ^ 1];
      a.residual_stride = cols;
      a.out = R[cur];
      a.out_stride = cols;
      a.cout = cols;
      a.scratch = ks;
      engine::conv_kernel(a);
      cur ^= 1;
      first = false;
    }
    float* dst = partial + item * rsize;
    if (first) std::fill(dst, dst + rsize, 0.0f);
    else std::memcpy(dst, R[cur ^ 1], sizeof(float) * size_t(rsize));
  });
  // Fixed-order sum of the partials, then R[m][K*c2] -> packed [K][cin][cout].
  parallel_for((rsize + 4095) / 4096, threads, [&](int64_t b) {
    const int64_t e0 = b * 4096, e1 = std::min(rsize, e0 + 4096);
    for (int64_t e = e0; e < e1; ++e) {
      float acc = 0;
      for (int64_t it = 0; it < items; ++it) acc += partial[it * rsize + e];
      const int64_t j = e / cols, col = e % cols, k = col / c2, q = col % c2;
      // transposed: j = ci, q = co; else j = co, q = ci.
      const int64_t ci = transposed ? j : q, co = transposed ? q : j;
      dpacked[(k * cin + ci) * cout + co] = acc;
    }
  });
  if (dbias) {
    const int64_t drows = dout.rows, bchunk = dw_chunk_rows(drows), bchunks = (drows + bchunk - 1) / bchunk;
    const int64_t bitems = int64_t(dout.n) * bchunks;
    // In double: a bias gradient sums every output row, often with cancellation.
    thread_local std::vector<double> pb_buf;
    if (pb_buf.size() < size_t(bitems * cout)) pb_buf.resize(size_t(bitems * cout));
    double* pb = pb_buf.data();
    parallel_for(bitems, threads, [&](int64_t item) {
      const int s = int(item / bchunks);
      const int64_t c0 = (item % bchunks) * bchunk, c1 = std::min(drows, c0 + bchunk);
      double* acc = pb + item * cout;
      std::fill(acc, acc + cout, 0.0);
      const float* d = dout.sample(s);
      for (int64_t r = c0; r < c1; ++r)
        for (int c = 0; c < cout; ++c) acc[c] += double(d[r * cout + c]);
    });
    for (int c = 0; c < cout; ++c) {
      double acc = 0;
      for (int64_t it = 0; it < bitems; ++it) acc += pb[it * cout + c];
      dbias[c] = float(acc);
    }
  }
}

}  // namespace ssc::train
