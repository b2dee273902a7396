// Float fast path of the training convolutions, through the engine's
// conv_kernel (AVX-512/AVX2 micro-kernels when the CPU has them). The double
// path (finite-difference gradient checks) stays on the reference code in
// backward_ops.cpp.
//
//   forward / dX: conv_kernel over the neighbour table in fixed row tiles,
//                 bias and ReLU fused.
//   dW:           per fixed reduction chunk of rows, a chain of GEMMs
//                 R[m][K*c2] = S^T[m][t] x B[t][K*c2] over sub-tiles of t rows,
//                 run as conv_kernel calls (identity table, the previous
//                 partial fed back as the residual), where
//                   forward-geometry map (conv):  S = dY (m = cout), B = im2col(X) via the map
//                   transposed map (deconv):      S = X  (m = cin),  B = im2col(dY) via the
//                                                 opposite (forward) map, so no mostly-zero im2col.
//                 The chunk partials are summed in a fixed order: bitwise the
//                 same result for any thread count.
#pragma once
#include "backward_ops.h"

namespace ssc::train {

// out = conv over map.range(...) of in with packed [K][cin][cout] weights,
// + bias (may be null), then ReLU when relu.
void fast_conv_forward(const KernelMap& map, const Batch<float>& in, const float* packed, const float* bias,
                       bool relu, Batch<float>& out, int threads);

// dpacked [K][cin][cout] and dbias (cout, or null) of out = conv(in) over fmap,
// given dout. bmap is the opposite-direction map (rows of `in` x K).
void fast_conv_backward_weights(const KernelMap& fmap, const KernelMap& bmap, const Batch<float>& in,
                                const Batch<float>& dout, float* dpacked, float* dbias, int threads);

}  // namespace ssc::train
