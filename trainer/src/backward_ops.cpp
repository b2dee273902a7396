// Training ops, forward and backward (see backward_ops.h).
#define EIGEN_DONT_PARALLELIZE  // threads are ours; Eigen must not split GEMMs
#include "backward_ops.h"

#include "dist.h"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace ssc::train {

namespace {

template <class T>
using RowMat = Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// One scratch vector per thread and slot, reused across calls.
template <class T>
std::vector<T>& scratch(int slot, size_t size) {
  thread_local std::vector<T> buffers[4];
  auto& b = buffers[slot];
  if (b.size() < size) b.resize(size);
  return b;
}

template <class F>
void parallel_for(int64_t items, int threads, F&& body) {
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && items > 1)
  for (int64_t i = 0; i < items; ++i) body(i);
}

int64_t tiles_of(int64_t rows) { return (rows + kTrainTileRows - 1) / kTrainTileRows; }

// Gathers rows [r0, r0 + t) of the table into A [t][K*cin] (zeros for -1).
template <class T>
void im2col(const KernelMap& map, const T* in, int cin, int64_t r0, int64_t t, T* A, int32_t* table) {
  const int K = map.volume();
  const int32_t* nbr = map.range(r0, r0 + t, table);
  for (int64_t i = 0; i < t; ++i) {
    T* dst = A + i * int64_t(K) * cin;
    for (int k = 0; k < K; ++k) {
      const int32_t r = nbr[i * K + k];
      if (r >= 0) std::memcpy(dst + int64_t(k) * cin, in + int64_t(r) * cin, sizeof(T) * size_t(cin));
      else std::memset(dst + int64_t(k) * cin, 0, sizeof(T) * size_t(cin));
    }
  }
}

}  // namespace

int64_t reduction_chunk_rows(int64_t rows) {
  // At most ~32 chunks per sample, at least 1024 rows each, whole tiles.
  int64_t c = std::max<int64_t>(1024, (rows + 31) / 32);
  return (c + kTrainTileRows - 1) / kTrainTileRows * kTrainTileRows;
}

// ---- packing ----------------------------------------------------------------

template <class T>
void pack_conv(const T* w, int cout, int cin, int K, T* p) {
  for (int co = 0; co < cout; ++co)
    for (int ci = 0; ci < cin; ++ci)
      for (int k = 0; k < K; ++k) p[(size_t(k) * cin + ci) * cout + co] = w[(size_t(co) * cin + ci) * K + k];
}
template <class T>
void unpack_conv(const T* p, int cout, int cin, int K, T* w) {
  for (int co = 0; co < cout; ++co)
    for (int ci = 0; ci < cin; ++ci)
      for (int k = 0; k < K; ++k) w[(size_t(co) * cin + ci) * K + k] = p[(size_t(k) * cin + ci) * cout + co];
}
template <class T>
void pack_deconv(const T* w, int cin, int cout, int K, T* p) {
  for (int ci = 0; ci < cin; ++ci)
    for (int co = 0; co < cout; ++co)
      for (int k = 0; k < K; ++k) p[(size_t(k) * cin + ci) * cout + co] = w[(size_t(ci) * cout + co) * K + k];
}
template <class T>
void unpack_deconv(const T* p, int cin, int cout, int K, T* w) {
  for (int ci = 0; ci < cin; ++ci)
    for (int co = 0; co < cout; ++co)
      for (int k = 0; k < K; ++k) w[(size_t(ci) * cout + co) * K + k] = p[(size_t(k) * cin + ci) * cout + co];
}
template <class T>
void transpose_packed(const T* p, int K, int cin, int cout, T* out) {
  for (int k = 0; k < K; ++k)
    for (int ci = 0; ci < cin; ++ci)
      for (int co = 0; co < cout; ++co)
        out[(size_t(k) * cout + co) * cin + ci] = p[(size_t(k) * cin + ci) * cout + co];
}

// ---- conv ---------------------------------------------------------------------

template <class T>
void conv_forward(const KernelMap& map, const Batch<T>& in, const T* packed, const T* bias, Batch<T>& out,
                  int threads) {
  const int K = map.volume(), cin = in.c, cout = out.c;
  const int64_t rows = out.rows, tiles = tiles_of(rows);
  const Eigen::Map<const RowMat<T>> W(packed, int64_t(K) * cin, cout);
  parallel_for(int64_t(in.n) * tiles, threads, [&](int64_t item) {
    const int s = int(item / tiles);
    const int64_t r0 = (item % tiles) * kTrainTileRows, t = std::min(kTrainTileRows, rows - r0);
    auto& A = scratch<T>(0, size_t(kTrainTileRows) * K * cin);
    auto& tab = scratch<int32_t>(1, size_t(kTrainTileRows) * K);
    im2col(map, in.sample(s), cin, r0, t, A.data(), tab.data());
    Eigen::Map<RowMat<T>> C(out.sample(s) + r0 * cout, t, cout);
    C.noalias() = Eigen::Map<const RowMat<T>>(A.data(), t, int64_t(K) * cin) * W;
    if (bias)
      for (int64_t i = 0; i < t; ++i)
        for (int c = 0; c < cout; ++c) C(i, c) += bias[c];
  });
}

template <class T>
void conv_backward_weights(const KernelMap& map, const Batch<T>& in, const Batch<T>& dout, T* dpacked, T* dbias,
                           int threads) {
  const int K = map.volume(), cin = in.c, cout = dout.c;
  const int64_t rows = dout.rows, chunk = reduction_chunk_rows(rows), chunks = (rows + chunk - 1) / chunk;
  const int64_t items = int64_t(in.n) * chunks, wsize = int64_t(K) * cin * cout;
  std::vector<T> partial(size_t(items * wsize)), pbias(size_t(items * cout));
  parallel_for(items, threads, [&](int64_t item) {
    const int s = int(item / chunks);
    const int64_t c0 = (item % chunks) * chunk, c1 = std::min(rows, c0 + chunk);
    auto& A = scratch<T>(0, size_t(kTrainTileRows) * K * cin);
    auto& tab = scratch<int32_t>(1, size_t(kTrainTileRows) * K);
    Eigen::Map<RowMat<T>> G(partial.data() + item * wsize, int64_t(K) * cin, cout);
    G.setZero();
    T* pb = pbias.data() + item * cout;
    std::fill(pb, pb + cout, T(0));
    for (int64_t r0 = c0; r0 < c1; r0 += kTrainTileRows) {
      const int64_t t = std::min(kTrainTileRows, c1 - r0);
      im2col(map, in.sample(s), cin, r0, t, A.data(), tab.data());
      const Eigen::Map<const RowMat<T>> Am(A.data(), t, int64_t(K) * cin);
      const Eigen::Map<const RowMat<T>> D(dout.sample(s) + r0 * cout, t, cout);
      G.noalias() += Am.transpose() * D;
      for (int64_t i = 0; i < t; ++i)
        for (int c = 0; c < cout; ++c) pb[c] += D(i, c);
    }
  });
  // Fixed-order sum of the partials, parallel over weight entries.
  parallel_for((wsize + 4095) / 4096, threads, [&](int64_t b) {
    const int64_t e0 = b * 4096, e1 = std::min(wsize, e0 + 4096);
    for (int64_t e = e0; e < e1; ++e) {
      T acc = 0;
      for (int64_t it = 0; it < items; ++it) acc += partial[size_t(it * wsize + e)];
      dpacked[e] = acc;
    }
  });
  if (dbias)
    for (int c = 0; c < cout; ++c) {
      T acc = 0;
      for (int64_t it = 0; it < items; ++it) acc += pbias[size_t(it * cout + c)];
      dbias[c] = acc;
    }
}

// ---- maxpool ------------------------------------------------------------------

template <class T>
void maxpool_forward(const KernelMap& map, const Batch<T>& in, Batch<T>& out, std::vector<uint8_t>& arg,
                     int threads) {
  const int K = map.volume(), C = in.c;
  const int64_t rows = out.rows, tiles = tiles_of(rows);
  arg.assign(out.size(), 255);
  parallel_for(int64_t(in.n) * tiles, threads, [&](int64_t item) {
    const int s = int(item / tiles);
    const int64_t r0 = (item % tiles) * kTrainTileRows, t = std::min(kTrainTileRows, rows - r0);
    auto& tab = scratch<int32_t>(1, size_t(kTrainTileRows) * K);
    const int32_t* nbr = map.range(r0, r0 + t, tab.data());
    const T* x = in.sample(s);
    for (int64_t i = 0; i < t; ++i) {
      T* y = out.sample(s) + (r0 + i) * C;
      uint8_t* a = arg.data() + (size_t(s) * size_t(rows) + size_t(r0 + i)) * size_t(C);
      for (int c = 0; c < C; ++c) y[c] = T(0);
      for (int k = 0; k < K; ++k) {
        const int32_t r = nbr[i * K + k];
        if (r < 0) continue;
        const T* src = x + int64_t(r) * C;
        for (int c = 0; c < C; ++c)
          if (a[c] == 255 || src[c] > y[c]) {
            y[c] = src[c];
            a[c] = uint8_t(k);
          }
      }
    }
  });
}

template <class T>
void maxpool_backward(const KernelMap& bmap, const Batch<T>& dout, const std::vector<uint8_t>& arg, Batch<T>& din,
                      int threads) {
  const int K = bmap.volume(), C = din.c;
  const int64_t rows = din.rows, tiles = tiles_of(rows);
  parallel_for(int64_t(din.n) * tiles, threads, [&](int64_t item) {
    const int s = int(item / tiles);
    const int64_t r0 = (item % tiles) * kTrainTileRows, t = std::min(kTrainTileRows, rows - r0);
    auto& tab = scratch<int32_t>(1, size_t(kTrainTileRows) * K);
    const int32_t* nbr = bmap.range(r0, r0 + t, tab.data());
    for (int64_t i = 0; i < t; ++i) {
      T* dx = din.sample(s) + (r0 + i) * C;
      for (int c = 0; c < C; ++c) dx[c] = T(0);
      for (int k = 0; k < K; ++k) {
        const int32_t o = nbr[i * K + k];
        if (o < 0) continue;
        const T* dy = dout.sample(s) + int64_t(o) * C;
        const uint8_t* a = arg.data() + (size_t(s) * size_t(dout.rows) + size_t(o)) * size_t(C);
        for (int c = 0; c < C; ++c)
          if (a[c] == k) dx[c] += dy[c];
      }
    }
  });
}

// ---- batch norm -----------------------------------------------------------------

namespace {
// Per-channel sums over n and rows of f(sample, row, channel), in double, in
// fixed chunks summed in a fixed order.
template <class F>
void channel_sums(int n, int64_t rows, int C, int threads, std::vector<double>* out, int nsums, F&& f) {
  const int64_t chunk = reduction_chunk_rows(rows), chunks = (rows + chunk - 1) / chunk, items = n * chunks;
  std::vector<double> partial(size_t(items) * size_t(nsums) * size_t(C), 0.0);
  parallel_for(items, threads, [&](int64_t item) {
    const int s = int(item / chunks);
    const int64_t c0 = (item % chunks) * chunk, c1 = std::min(rows, c0 + chunk);
    double* p = partial.data() + size_t(item) * size_t(nsums) * size_t(C);
    for (int64_t r = c0; r < c1; ++r) f(s, r, p);
  });
  for (int j = 0; j < nsums; ++j) out[j].assign(size_t(C), 0.0);
  for (int64_t it = 0; it < items; ++it)
    for (int j = 0; j < nsums; ++j)
      for (int c = 0; c < C; ++c) out[j][size_t(c)] += partial[(size_t(it) * nsums + j) * C + c];
}
}  // namespace

// One process's batch norm is the synchronised one with nothing to reduce
// (trainer/src/dist.cpp holds the arithmetic once; the sums and their order are
// the same, so the bits are too).
template <class T>
void batchnorm_train_forward(const Batch<T>& in, const T* gamma, const T* beta, double eps, Batch<T>& out,
                             std::vector<double>& mean, std::vector<double>& invstd,
                             std::vector<double>& var_unbiased, int threads) {
  double count = 0;
  dist::sync_batchnorm_forward(in, gamma, beta, eps, out, mean, invstd, var_unbiased, count,
                               [](double*, size_t) {}, threads);
}

template <class T>
void batchnorm_train_backward(const Batch<T>& in, const Batch<T>& dout, const T* gamma,
                              const std::vector<double>& mean, const std::vector<double>& invstd, Batch<T>& din,
                              T* dgamma, T* dbeta, int threads) {
  dist::sync_batchnorm_backward(in, dout, gamma, mean, invstd, double(in.n) * double(in.rows), din, dgamma, dbeta,
                                [](double*, size_t) {}, threads);
}

template <class T>
void batchnorm_eval_forward(const Batch<T>& in, const T* gamma, const T* beta, const T* rm, const T* rv, double eps,
                            Batch<T>& out, int threads) {
  const int C = in.c;
  std::vector<T> a(static_cast<size_t>(C)), b(static_cast<size_t>(C));
  for (int c = 0; c < C; ++c) {
    const double is = 1.0 / std::sqrt(double(rv[c]) + eps);
    a[size_t(c)] = T(is * double(gamma[c]));
    b[size_t(c)] = T(double(beta[c]) - double(rm[c]) * is * double(gamma[c]));
  }
  affine_forward(in, a.data(), b.data(), out, threads);
}

// ---- elementwise ----------------------------------------------------------------

template <class T>
void affine_forward(const Batch<T>& in, const T* scale, const T* shift, Batch<T>& out, int threads) {
  const int C = in.c;
  const int64_t total = int64_t(in.n) * in.rows, tiles = tiles_of(total);
  parallel_for(tiles, threads, [&](int64_t t) {
    const int64_t r0 = t * kTrainTileRows, r1 = std::min(total, r0 + kTrainTileRows);
    for (int64_t r = r0; r < r1; ++r) {
      const T* x = in.v.data() + r * C;
      T* y = out.v.data() + r * C;
      for (int c = 0; c < C; ++c) y[c] = x[c] * scale[c] + shift[c];
    }
  });
}

template <class T>
void affine_backward(const Batch<T>& in, const Batch<T>& dout, const T* scale, Batch<T>& din, T* dscale, T* dshift,
                     int threads) {
  const int C = in.c;
  std::vector<double> sums[2];
  channel_sums(in.n, in.rows, C, threads, sums, 2, [&](int s, int64_t r, double* p) {
    const T* x = in.sample(s) + r * C;
    const T* dy = dout.sample(s) + r * C;
    for (int c = 0; c < C; ++c) {
      p[c] += double(dy[c]) * double(x[c]);
      p[C + c] += double(dy[c]);
    }
  });
  for (int c = 0; c < C; ++c) {
    if (dscale) dscale[c] = T(sums[0][size_t(c)]);
    if (dshift) dshift[c] = T(sums[1][size_t(c)]);
  }
  const int64_t total = int64_t(in.n) * in.rows, tiles = tiles_of(total);
  parallel_for(tiles, threads, [&](int64_t t) {
    const int64_t r0 = t * kTrainTileRows, r1 = std::min(total, r0 + kTrainTileRows);
    for (int64_t r = r0; r < r1; ++r)
      for (int c = 0; c < C; ++c) din.v[size_t(r * C + c)] = dout.v[size_t(r * C + c)] * scale[c];
  });
}

template <class T>
void relu_forward_inplace(Batch<T>& x, int threads) {
  const int64_t total = int64_t(x.size()), blocks = (total + 4095) / 4096;
  parallel_for(blocks, threads, [&](int64_t b) {
    const int64_t e1 = std::min(total, (b + 1) * 4096);
    for (int64_t e = b * 4096; e < e1; ++e) x.v[size_t(e)] = std::max(x.v[size_t(e)], T(0));
  });
}

template <class T>
void relu_backward_inplace(const Batch<T>& y, Batch<T>& d, int threads) {
  const int64_t total = int64_t(d.size()), blocks = (total + 4095) / 4096;
  parallel_for(blocks, threads, [&](int64_t b) {
    const int64_t e1 = std::min(total, (b + 1) * 4096);
    for (int64_t e = b * 4096; e < e1; ++e)
      d.v[size_t(e)] = y.v[size_t(e)] > T(0) ? d.v[size_t(e)] : T(0);  // branch-free: vectorises
  });
}

template <class T>
void softmax_forward(const Batch<T>& in, Batch<T>& out, int threads) {
  const int C = in.c;
  const int64_t total = int64_t(in.n) * in.rows, tiles = tiles_of(total);
  parallel_for(tiles, threads, [&](int64_t t) {
    const int64_t r0 = t * kTrainTileRows, r1 = std::min(total, r0 + kTrainTileRows);
    for (int64_t r = r0; r < r1; ++r) {
      const T* x = in.v.data() + r * C;
      T* y = out.v.data() + r * C;
      T m = x[0];
      for (int c = 1; c < C; ++c) m = std::max(m, x[c]);
      T sum = 0;
      for (int c = 0; c < C; ++c) {
        y[c] = std::exp(x[c] - m);
        sum += y[c];
      }
      const T inv = T(1) / sum;
      for (int c = 0; c < C; ++c) y[c] *= inv;
    }
  });
}

template <class T>
void softmax_backward(const Batch<T>& p, const Batch<T>& dout, Batch<T>& din, int threads) {
  const int C = p.c;
  const int64_t total = int64_t(p.n) * p.rows, tiles = tiles_of(total);
  parallel_for(tiles, threads, [&](int64_t t) {
    const int64_t r0 = t * kTrainTileRows, r1 = std::min(total, r0 + kTrainTileRows);
    for (int64_t r = r0; r < r1; ++r) {
      const T* y = p.v.data() + r * C;
      const T* dy = dout.v.data() + r * C;
      T* dx = din.v.data() + r * C;
      T dot = 0;
      for (int c = 0; c < C; ++c) dot += dy[c] * y[c];
      for (int c = 0; c < C; ++c) dx[c] = y[c] * (dy[c] - dot);
    }
  });
}

// ---- loss -------------------------------------------------------------------------

template <class T>
double weighted_cross_entropy(const Batch<T>& logits, const uint8_t* labels, const float* weights, double scale,
                              Batch<T>& dlogits, int threads) {
  const int C = logits.c;
  const int64_t total = int64_t(logits.n) * logits.rows;
  auto weight = [&](int64_t r) -> double {
    const uint8_t l = labels[r];
    if (l == 255 || l >= C) return 0.0;
    return double(weights[r]);
  };
  // Pass 1: sum of weights (chunked, fixed order).
  const int64_t chunk = reduction_chunk_rows(total), chunks = (total + chunk - 1) / chunk;
  std::vector<double> pw(size_t(chunks), 0.0), pl(size_t(chunks), 0.0);
  parallel_for(chunks, threads, [&](int64_t ch) {
    const int64_t r1 = std::min(total, (ch + 1) * chunk);
    double s = 0;
    for (int64_t r = ch * chunk; r < r1; ++r) s += weight(r);
    pw[size_t(ch)] = s;
  });
  double sumw = 0;
  for (double s : pw) sumw += s;
  dlogits = Batch<T>(logits.n, logits.rows, C);
  if (!(sumw > 0)) return 0.0;
  const double g = scale / sumw;
  parallel_for(chunks, threads, [&](int64_t ch) {
    const int64_t r1 = std::min(total, (ch + 1) * chunk);
    double loss = 0;
    for (int64_t r = ch * chunk; r < r1; ++r) {
      const double w = weight(r);
      if (w == 0.0) continue;
      const T* x = logits.v.data() + r * C;
      T* dx = dlogits.v.data() + r * C;
      double m = double(x[0]);
      for (int c = 1; c < C; ++c) m = std::max(m, double(x[c]));
      double sum = 0;
      for (int c = 0; c < C; ++c) sum += std::exp(double(x[c]) - m);
      const double lse = m + std::log(sum);
      const int l = labels[r];
      loss += w * (lse - double(x[l]));
      for (int c = 0; c < C; ++c) {
        const double p = std::exp(double(x[c]) - lse);
        dx[c] = T(g * w * (p - (c == l ? 1.0 : 0.0)));
      }
    }
    pl[size_t(ch)] = loss;
  });
  double loss = 0;
  for (double s : pl) loss += s;
  return loss / sumw;
}

// ---- instantiations -----------------------------------------------------------------

#define SSC_TRAIN_OPS(T)                                                                                          \
  template void pack_conv<T>(const T*, int, int, int, T*);                                                        \
  template void unpack_conv<T>(const T*, int, int, int, T*);                                                      \
  template void pack_deconv<T>(const T*, int, int, int, T*);                                                      \
  template void unpack_deconv<T>(const T*, int, int, int, T*);                                                    \
  template void transpose_packed<T>(const T*, int, int, int, T*);                                                 \
  template void conv_forward<T>(const KernelMap&, const Batch<T>&, const T*, const T*, Batch<T>&, int);          \
  template void conv_backward_weights<T>(const KernelMap&, const Batch<T>&, const Batch<T>&, T*, T*, int);        \
  template void maxpool_forward<T>(const KernelMap&, const Batch<T>&, Batch<T>&, std::vector<uint8_t>&, int);     \
  template void maxpool_backward<T>(const KernelMap&, const Batch<T>&, const std::vector<uint8_t>&, Batch<T>&,    \
                                    int);                                                                         \
  template void batchnorm_train_forward<T>(const Batch<T>&, const T*, const T*, double, Batch<T>&,                \
                                           std::vector<double>&, std::vector<double>&, std::vector<double>&, int); \
  template void batchnorm_train_backward<T>(const Batch<T>&, const Batch<T>&, const T*, const std::vector<double>&, \
                                            const std::vector<double>&, Batch<T>&, T*, T*, int);                  \
  template void batchnorm_eval_forward<T>(const Batch<T>&, const T*, const T*, const T*, const T*, double,        \
                                          Batch<T>&, int);                                                        \
  template void affine_forward<T>(const Batch<T>&, const T*, const T*, Batch<T>&, int);                           \
  template void affine_backward<T>(const Batch<T>&, const Batch<T>&, const T*, Batch<T>&, T*, T*, int);          \
  template void relu_forward_inplace<T>(Batch<T>&, int);                                                          \
  template void relu_backward_inplace<T>(const Batch<T>&, Batch<T>&, int);                                        \
  template void softmax_forward<T>(const Batch<T>&, Batch<T>&, int);                                              \
  template void softmax_backward<T>(const Batch<T>&, const Batch<T>&, Batch<T>&, int);                            \
  template double weighted_cross_entropy<T>(const Batch<T>&, const uint8_t*, const float*, double, Batch<T>&, int);

SSC_TRAIN_OPS(float)
SSC_TRAIN_OPS(double)

}  // namespace ssc::train
