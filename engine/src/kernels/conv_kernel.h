// The convolution kernel: an indirect GEMM over a neighbour table. Every
// convolution-like op (conv3d of any kernel/stride/dilation, deconv3d through a
// transposed map, dense or sparse) runs through this one function, so an
// optimised version (e.g. AVX-512 micro-kernels) replaces exactly this.
//
// Contract (what a drop-in replacement must do, and what the tests check
// against conv_kernel_reference):
//   for o in [0, n_out), c in [0, cout):
//     acc = (bias ? bias[c] : 0)
//         + sum_{k < K, r = nbr[o*K + k], r >= 0} sum_{i < cin} in[r*in_stride + i] * weights[(k*cin + i)*cout + c]
//     if residual: acc += residual[o*residual_stride + c]
//     if relu:     acc = max(acc, 0)
//     out[o*out_stride + c] = acc
//   * nbr == nullptr means the identity table (K must be 1): row o reads input row o,
//     unless `dense` is set (below).
//   * dense != nullptr (nbr must then be nullptr, K == kernel^3): a forward
//     convolution between two full grids, rows in x-fastest order, whose table
//     is implied: output row o is the output voxel at linear index
//     dense->row0 + o, and its entry for offset k = (kz*ks + ky)*ks + kx is the
//     input voxel out*stride - padding + tap*dilation (per axis) when inside
//     the input grid, else -1 (DenseConvGeometry::tap_row). The kernels derive
//     the taps themselves: no table is built or read (what makes the 7x7x7
//     first layers cheap; conv_avx512.cpp reads their x-runs in place).
//   * nbr entries are input rows or -1 (= zero contribution). Rows may repeat.
//   * weights are packed once at model load: [K][cin][cout], cout contiguous
//     (pack_conv_weights / pack_deconv_weights).
//   * out may be a channel slice of a wider matrix (out_stride >= cout), which
//     is how concat is done without copies; in and residual may be slices too.
//     out must not overlap in; it may be exactly residual (the same rows and
//     stride: a row's residual is read before that row is stored, and no
//     other row's), which is how the engine lets a conv overwrite a residual
//     it is the last to read.
//   * Single-threaded; the caller splits rows into fixed tiles. The result for
//     a row must not depend on which other rows share the call (so that results
//     are identical whatever the thread count); summation order may differ from
//     the reference (float rounding only).
//   * scratch holds at least conv_kernel_scratch_floats(cin, K, cout) floats
//     (or is nullptr: a kernel then takes a path that needs none); no
//     allocation inside. The AVX-512 kernel stages the input lines of dense
//     calls with 16/32/64 packed channels there.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace ssc::engine {

// The geometry of a dense (full grid -> full grid, forward) convolution.
struct DenseConvGeometry {
  int32_t in_x = 1, in_y = 1, in_z = 1;     // input grid; row = (z*in_y + y)*in_x + x
  int32_t out_x = 1, out_y = 1, out_z = 1;  // output grid, same row order
  int kernel = 1, stride = 1, dilation = 1, padding = 0;
  int64_t row0 = 0;  // output row of the call's first row (the tile's begin)
  // The implied table entry of output row `o` (absolute) for offset k, or -1.
  int64_t tap_row(int64_t o, int k) const;
  // Rows [o, o + n) of the implied table (absolute rows), K entries each.
  void fill_table(int64_t o, int64_t n, int32_t* dst) const;
};

struct ConvKernelArgs {
  const float* in = nullptr;
  int64_t in_stride = 0;
  int cin = 0;
  const int32_t* nbr = nullptr;  // [n_out x K] or nullptr (identity)
  int K = 1;
  int64_t n_out = 0;
  const float* weights = nullptr;  // [K][cin][cout]
  const float* bias = nullptr;     // [cout] or nullptr
  const float* residual = nullptr;  // [n_out rows] or nullptr
  int64_t residual_stride = 0;
  float* out = nullptr;
  int64_t out_stride = 0;
  int cout = 0;
  bool relu = false;
  float* scratch = nullptr;
  const DenseConvGeometry* dense = nullptr;  // implied table (see the contract)
  // bf16 mode (optional): the weights rounded to bfloat16, packed
  // [K][cin/2][cout] as pairs (low half = even input channel;
  // pack_conv_weights_bf16). When set, a kernel that has a bf16 path for the
  // call (conv_avx512.cpp: dense geometry, 16/32/64 input channels, a CPU
  // with AVX512_BF16) rounds the inputs to bfloat16 too and accumulates the
  // products in float32 (conv_kernel_reference_bf16 is its contract); any
  // other call ignores it and uses `weights`.
  const uint32_t* weights_bf16 = nullptr;
  // Winograd F(2x2x2, 3x3x3) (optional, float32): the 3x3x3 weights
  // transformed, [64][cin][cout] (pack_conv_weights_wino). When set, the
  // AVX-512 kernel runs a dense call that conv_wino_serves through
  // conv_avx512_wino.cpp (27/8 fewer FMAs; each output still depends on its
  // own taps only, in a fixed order, but not with the table's bits); any
  // other call, and every other kernel, ignores it.
  const float* weights_wino = nullptr;
  // Tile groups (with a dense geometry; wino_group, wino_member_offset):
  // every row of the call lies on the base line (y, z) of a tile group
  // (y % (2 * dilation) < dilation, z likewise) with at least one other line
  // inside the grid, and the call also computes the group's other lines
  // that lie inside the grid at the same x: out and residual rows
  // [offset, offset + n_out) for each member's offset. The F(2x2x2, 3x3x3)
  // path computes a group's tiles once; every other kernel and path serves
  // such a call line by line (conv_ungroup), so any kernel takes one.
  bool wino_grouped = false;
};

// Whether conv_kernel() takes the bf16 path for a call with these arguments
// (weights_bf16 set): the CPU has AVX512_BF16, the selected ISA is avx512,
// and the call is a dense geometry with 16/32/64 input channels.
bool conv_kernel_uses_bf16(const ConvKernelArgs& a);

// Rows the kernel processes at once; tiles handed to it should be multiples.
inline constexpr int64_t kConvTileRows = 64;
// The input channel counts the AVX-512 kernel's staged dense path (and bf16
// mode) serves, and the scratch floats such a call needs: 9 input lines of 64
// voxels (a 60-voxel line with a 3x3x3 kernel, dilation up to 2) of cin floats.
inline constexpr bool conv_dense_staged_cin(int cin) {
  return cin == 16 || cin == 32 || cin == 64 || cin == 128 || cin == 256;
}
inline constexpr int64_t conv_dense_stage_floats(int cin) { return int64_t(9 * 64) * (cin < 64 ? 64 : cin); }
// The x-vectorised path for dense calls with few output channels
// (conv_avx512_xvec.cpp) serves cin -> cout convolutions with K > 1 offsets
// where the channel-vector paths leave half the lanes idle (cout <= 8) or
// have no direct dense path (input channel counts other than 1 and 16-256).
// With 9-16 output channels over 1 or 16-256 input channels those paths are
// faster (bench_conv k3_c16_dense, cgs_reshape_dense, conv1_1_dense: 69/62/64%
// of the peak against 61/55/52% here, 18:55 UTC session 4; staging 256-channel
// lines transposed costs a third of the layer, the in-place channel-vector
// path overlaps those reads with its FMAs). The kernel's choice and the
// scratch size both follow this rule.
inline constexpr int kXvecMaxCin = 256;
inline constexpr bool conv_xvec_serves(int cin, int cout, int K) {
  return K > 1 && cin >= 1 && cin <= kXvecMaxCin && cout >= 1 && cout <= 16 &&
         (cout <= 8 || !(cin == 1 || conv_dense_staged_cin(cin)));
}
// Its stage holds this many scratch floats for a kernel of K offsets (a whole
// 64-voxel line of every (kz, ky) input line, both x parities, plus the taps'
// reach; longer lines are cut into segments).
inline constexpr int64_t conv_xvec_stage_floats(int cin, int K) {
  int ks = 1;
  while (ks * ks * ks < K) ++ks;
  const int64_t own = int64_t(ks) * ks * 2 * cin * 96;
  return own > conv_dense_stage_floats(cin) ? own : conv_dense_stage_floats(cin);
}
// Winograd F(2x2x2, 3x3x3) (conv_avx512_wino.cpp): dense 3x3x3 convolutions,
// stride 1, dilation 1-3, over the staged input channel counts, with more
// than 16 output channels, or 16 over up to 64 input channels (the rule
// measured for session 10's F(2x2, 3x3), kept for the 3-D tiles: the CGS
// decoder's 16->16 layers 1.1-1.4x faster than the direct path; 256->16
// no faster, its short chunks leave the micro-tiles short, and fewer than 16,
// half the lanes idle, stay direct: docs/performance.md; CGS's 256 -> 16
// reshape runs as 64 -> 16 partial convs instead, compile.cpp's
// split_concat_convs). The engine packs
// the transformed weights for such layers and the kernel takes the path on
// this rule alone (never on the grid or the rows of a call), so every call of
// a layer, the frustum's runs and the far field's constant rows, sums alike.
inline constexpr bool conv_wino_serves(int cin, int cout, int kernel, int stride, int dilation) {
  return kernel == 3 && stride == 1 && dilation >= 1 && dilation <= 3 && conv_dense_staged_cin(cin) &&
         (cout > 16 || (cout == 16 && cin <= 64));
}
// Its scratch: the 64 transformed values of every tile (2x2x2 outputs) of a
// chunk, then the 64 sums of each of its tiles for a 64-channel block; tiles
// per chunk: 16 up to 64 channels (12, 24 and 32 measured within noise at 64,
// bench_conv, session 13, about 22:20 UTC), 8 at 128 and 256 (not measured).
inline constexpr int64_t conv_wino_stage_tiles(int cin) { return cin <= 64 ? 16 : 8; }
inline constexpr int64_t conv_wino_stage_floats(int cin) {  // each component a cache line apart
  return 64 * (cin * conv_wino_stage_tiles(cin) + 16) + 64 * (64 * conv_wino_stage_tiles(cin) + 16);
}
// F(2x2x2, 3x3x3) tile groups. Output line (y, z) belongs to the group whose
// base line is (y0, z0) = (y - my*d, z - mz*d), my = y % 2d / d (mz likewise),
// d the dilation; the group's members are (y0 + ay*d, z0 + az*d) for ay, az
// in {0, 1}, those inside the grid. Member bit ay + 2*az of `present`.
struct WinoGroup {
  int64_t base_line = 0;  // z0 * out_y + y0
  int my = 0, mz = 0;     // the line's own member
  unsigned present = 1;   // bit ay + 2*az: member inside the grid
  int members() const { return __builtin_popcount(present); }
};
inline WinoGroup wino_group(const DenseConvGeometry& g, int64_t line) {
  const int64_t d = g.dilation, y = line % g.out_y, z = line / g.out_y;
  WinoGroup w;
  w.my = int(y % (2 * d) / d), w.mz = int(z % (2 * d) / d);
  const int64_t y0 = y - w.my * d, z0 = z - w.mz * d;
  w.base_line = z0 * g.out_y + y0;
  const bool hy = y0 + d < g.out_y, hz = z0 + d < g.out_z;
  w.present = 1u | (hy ? 2u : 0u) | (hz ? 4u : 0u) | (hy && hz ? 8u : 0u);
  return w;
}
// Rows from a group's base line to member (ay, az)'s at the same x.
inline int64_t wino_member_offset(const DenseConvGeometry& g, int ay, int az) {
  return (int64_t(ay) + int64_t(az) * g.out_y) * g.dilation * g.out_x;
}
// Rows per call for a dense geometry: whole output lines, about `target` rows
// (the kernels cut calls at line ends, so line-aligned calls keep whole
// tiles). With `wino_groups` (a layer the F(2x2x2, 3x3x3) path serves, when
// run_conv has no storage for groups): a multiple of 2 * dilation whole
// planes, so that calls hold whole tile groups and the kernel computes each
// tile once.
inline int64_t dense_call_rows(const DenseConvGeometry& g, int64_t target, bool wino_groups = false) {
  if (wino_groups) return int64_t(2) * g.dilation * g.out_y * g.out_x;
  const int64_t lines = target / g.out_x;
  return lines >= 1 ? lines * g.out_x : target;
}

size_t conv_kernel_scratch_floats(int cin, int K, int cout);
void conv_kernel(const ConvKernelArgs& a);            // dispatches to the fastest kernel (conv_dispatch.h)
void conv_kernel_reference(const ConvKernelArgs& a);  // the contract as plain loops

// PyTorch Conv3d [cout, cin, k, k, k] -> [K][cin][cout].
std::vector<float> pack_conv_weights(const float* w, int cout, int cin, int kernel);
// PyTorch ConvTranspose3d [cin, cout, k, k, k] -> [K][cin][cout].
std::vector<float> pack_deconv_weights(const float* w, int cin, int cout, int kernel);
// Packed [K = 27][cin][cout] float32 -> [64][cin][cout] F(2x2x2, 3x3x3)
// weights: G[i][j][l] = sum over kz, ky, kx of F[i][kz] F[j][ky] F[l][kx]
// g[kz][ky][kx] with F = (1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1), component
// (i*4 + j)*4 + l (conv_avx512_wino.cpp).
std::vector<float> pack_conv_weights_wino(const float* packed, int cin, int cout);
// float32 -> bfloat16 bits, round to nearest even (NaN stays NaN).
uint16_t to_bf16(float x);
float from_bf16(uint16_t h);
// Packed [K][cin][cout] float32 -> [K][cin/2][cout] bf16 pairs (cin even).
std::vector<uint32_t> pack_conv_weights_bf16(const float* packed, int K, int cin, int cout);
// The bf16 contract: as conv_kernel_reference with every input value and
// weight first rounded to bfloat16 (a.weights_bf16 is not read; the fp32
// weights are rounded), sums in double.
void conv_kernel_reference_bf16(const ConvKernelArgs& a);

}  // namespace ssc::engine
