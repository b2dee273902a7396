// Training ops: the forward pass of every graph op with what backward needs
// kept, and its backward pass, next to each other. Dense tensors only (every
// voxel of a grid active), in the engine's layout: per sample a row per voxel
// in linear (z, y, x) order, channels contiguous; a batch is n such matrices
// back to back ([n][rows][c]). Neighbour tables are the engine's KernelMaps.
//
// Templated on the scalar so the same code runs in float (training) and in
// double (finite-difference gradient checks).
//
// Determinism: rows are processed in fixed tiles with static OpenMP splits;
// every reduction over rows (weight gradients, bias gradients, batch-norm
// statistics) is done in fixed chunks whose size depends only on the row count,
// and the chunk partials are summed in a fixed order. No atomics. The result is
// bitwise the same for any thread count.
#pragma once
#include <cstdint>
#include <vector>

#include "tensor/kernel_map.h"

namespace ssc::train {

using engine::KernelMap;

template <class T>
struct Batch {
  int n = 0;
  int64_t rows = 0;
  int c = 0;
  std::vector<T> v;  // [n][rows][c]

  Batch() = default;
  Batch(int n_, int64_t rows_, int c_) : n(n_), rows(rows_), c(c_), v(size_t(n_) * size_t(rows_) * size_t(c_), T(0)) {}
  T* sample(int i) { return v.data() + size_t(i) * size_t(rows) * size_t(c); }
  const T* sample(int i) const { return v.data() + size_t(i) * size_t(rows) * size_t(c); }
  size_t size() const { return v.size(); }
};

// Rows per tile of every row-parallel loop (fixed: results never depend on it
// being split differently).
inline constexpr int64_t kTrainTileRows = 64;

// Reduction chunks: a pure function of the row count.
int64_t reduction_chunk_rows(int64_t rows);

// ---- conv3d / deconv3d ------------------------------------------------------
// Both are an indirect GEMM over a neighbour table `map` (output rows x K):
//   out[o] = bias + sum_k in[map(o,k)] * Wp[k]     (Wp packed [K][cin][cout])
// conv3d: map = forward geometry; deconv3d: map = transposed geometry.
// Backward (input): dX[i] = sum_k dY[bmap(i,k)] * Wp[k]^T, with bmap the map of
// the opposite direction (built by the caller) and Wt = transpose_packed(Wp).
// Backward (weights): dWp[k] = sum_o in[map(o,k)]^T dY[o]; dbias = sum_o dY[o].

// PyTorch Conv3d weight [cout][cin][K] <-> packed [K][cin][cout].
template <class T>
void pack_conv(const T* w, int cout, int cin, int K, T* packed);
template <class T>
void unpack_conv(const T* packed, int cout, int cin, int K, T* w);
// PyTorch ConvTranspose3d weight [cin][cout][K] <-> packed [K][cin][cout].
template <class T>
void pack_deconv(const T* w, int cin, int cout, int K, T* packed);
template <class T>
void unpack_deconv(const T* packed, int cin, int cout, int K, T* w);
// [K][cin][cout] -> [K][cout][cin].
template <class T>
void transpose_packed(const T* packed, int K, int cin, int cout, T* out);

// out (n x map.rows() x cout) = gemm over the table; bias may be null.
template <class T>
void conv_forward(const KernelMap& map, const Batch<T>& in, const T* packed, const T* bias, Batch<T>& out,
                  int threads);
// Adds nothing: writes dW (packed layout, K*cin*cout) and dbias (cout, or null).
template <class T>
void conv_backward_weights(const KernelMap& map, const Batch<T>& in, const Batch<T>& dout, T* dpacked, T* dbias,
                           int threads);

// ---- maxpool ----------------------------------------------------------------
// Max over the valid entries of each window (0 if none); `arg` receives the
// winning offset per output element (first maximum wins, as the engine and
// PyTorch), 255 when the window had no valid entry.
template <class T>
void maxpool_forward(const KernelMap& map, const Batch<T>& in, Batch<T>& out, std::vector<uint8_t>& arg,
                     int threads);
// bmap: opposite-direction table (input rows x K): the output reading input i at offset k.
template <class T>
void maxpool_backward(const KernelMap& bmap, const Batch<T>& dout, const std::vector<uint8_t>& arg, Batch<T>& din,
                      int threads);

// ---- batch norm (training mode) ----------------------------------------------
// Statistics over n and rows; biased variance for normalisation. mean/invstd
// are kept for backward; var_unbiased for the running statistics.
template <class T>
void batchnorm_train_forward(const Batch<T>& in, const T* gamma, const T* beta, double eps, Batch<T>& out,
                             std::vector<double>& mean, std::vector<double>& invstd,
                             std::vector<double>& var_unbiased, int threads);
template <class T>
void batchnorm_train_backward(const Batch<T>& in, const Batch<T>& dout, const T* gamma,
                              const std::vector<double>& mean, const std::vector<double>& invstd, Batch<T>& din,
                              T* dgamma, T* dbeta, int threads);
// Evaluation mode: y = (x - running_mean) / sqrt(running_var + eps) * gamma + beta.
template <class T>
void batchnorm_eval_forward(const Batch<T>& in, const T* gamma, const T* beta, const T* running_mean,
                            const T* running_var, double eps, Batch<T>& out, int threads);

// ---- elementwise --------------------------------------------------------------
template <class T>
void affine_forward(const Batch<T>& in, const T* scale, const T* shift, Batch<T>& out, int threads);
template <class T>
void affine_backward(const Batch<T>& in, const Batch<T>& dout, const T* scale, Batch<T>& din, T* dscale, T* dshift,
                     int threads);
template <class T>
void relu_forward_inplace(Batch<T>& x, int threads);
// d *= (y > 0), y the ReLU's output.
template <class T>
void relu_backward_inplace(const Batch<T>& y, Batch<T>& d, int threads);
template <class T>
void softmax_forward(const Batch<T>& in, Batch<T>& out, int threads);
// dx = p * (dy - sum_c dy * p)
template <class T>
void softmax_backward(const Batch<T>& p, const Batch<T>& dout, Batch<T>& din, int threads);

// ---- loss ----------------------------------------------------------------------
// Weighted softmax cross-entropy of logits [n][rows][C] against class ids
// labels [n][rows] (255 = ignored) with per-voxel weights [n][rows]:
//   loss = sum(w * -log softmax(x)[label]) / sum(w)   (0 when sum(w) == 0)
// Writes dlogits = scale * d loss / d logits. Accumulates in double.
template <class T>
double weighted_cross_entropy(const Batch<T>& logits, const uint8_t* labels, const float* weights, double scale,
                              Batch<T>& dlogits, int threads);

}  // namespace ssc::train
