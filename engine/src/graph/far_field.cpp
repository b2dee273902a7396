#include "graph/far_field.h"

#include <algorithm>
#include <bit>
#include <cassert>
#include <cstring>

#include "kernels/conv_kernel.h"
#include "tensor/line_bits.h"
#include "tensor/ops.h"

namespace ssc::engine {

namespace {

// A parallel region costs about as much as a pass over a 120x72x120 value's
// bits (10^5 word operations, ~0.1 ms), and far more when the cores are
// shared: passes with less work than this (words times taps) run on one
// thread, which leaves the 240x144x240 inputs and their first layers.
constexpr int64_t kParallelWork = int64_t(1) << 20;

int threads_for(int64_t work, int threads) { return work >= kParallelWork ? threads : 1; }

// Bits 0, 2, ..., 62 of v in bits 0..31: stride-2 decimation of a bit row.
uint64_t even_bits(uint64_t v) {
  v &= 0x5555555555555555ull;
  v = (v | v >> 1) & 0x3333333333333333ull;
  v = (v | v >> 2) & 0x0F0F0F0F0F0F0F0Full;
  v = (v | v >> 4) & 0x00FF00FF00FF00FFull;
  v = (v | v >> 8) & 0x0000FFFF0000FFFFull;
  return (v | v >> 16) & 0x00000000FFFFFFFFull;
}

// ph.voxels from the planes.
void count_voxels(PhaseBits& ph, int threads) {
  const int64_t rows = int64_t(ph.dims.y) * ph.dims.z * 2, W = ph.words;
  threads = threads_for(rows * W, threads);
  int64_t c1 = 0, c2 = 0;
#pragma omp parallel for schedule(static) num_threads(threads) reduction(+ : c1, c2) if (threads > 1)
  for (int64_t r = 0; r < rows; r += 2) {
    for (int64_t w = 0; w < W; ++w) c1 += popcount(ph.bits[size_t(r * W + w)]);
    for (int64_t w = 0; w < W; ++w) c2 += popcount(ph.bits[size_t((r + 1) * W + w)]);
  }
  ph.voxels = {0, c1, c2};
}

// Sizes ph's planes for grid d (the storage stays when the size does).
void shape(PhaseBits& ph, GridDims d) {
  ph.dims = d;
  ph.words = words_for(d.x);
  ph.bits.resize(size_t(int64_t(d.y) * d.z * 2 * ph.words));
}

// The input's phases: +0.001 is phase 1, -0.001 phase 2.
void classify_input(const float* input, GridDims d, PhaseBits& ph, int threads) {
  shape(ph, d);
  const int64_t lines = int64_t(d.y) * d.z, W = ph.words, X = d.x;
  threads = threads_for(lines * W * 16, threads);  // a float read per voxel: ~16x a bit pass
#pragma omp parallel num_threads(threads) if (threads > 1)
  {
    // The line's phases as bytes (a vectorised compare), padded to whole
    // words, then 8 bytes at a time into each plane's bits.
    std::vector<uint8_t> bytes(size_t(64 * W), 0);
#pragma omp for schedule(static)
    for (int64_t l = 0; l < lines; ++l) {
      const float* src = input + l * X;
      for (int64_t x = 0; x < X; ++x) bytes[size_t(x)] = uint8_t(src[x] == 0.001f) | uint8_t(src[x] == -0.001f) << 1;
      uint64_t* plus = ph.bits.data() + 2 * l * W;
      uint64_t* minus = plus + W;
      for (int64_t w = 0; w < W; ++w) {
        uint64_t p1 = 0, p2 = 0;
        for (int k = 0; k < 64; k += 8) {
          uint64_t v;
          std::memcpy(&v, bytes.data() + 64 * w + k, 8);
          p1 |= gather_byte_bits(v & kByteOnes) << k;
          p2 |= gather_byte_bits(v >> 1 & kByteOnes) << k;
        }
        plus[w] = p1;
        minus[w] = p2;
      }
    }
  }
}

// The taps of output o along one axis (o*s - p + k*d): their indices, or
// empty when one lies outside the grid (the voxel then keeps phase 0).
std::vector<int> axis_taps(int o, const MapGeometry& g, int extent) {
  std::vector<int> taps(static_cast<size_t>(g.kernel));
  for (int k = 0; k < g.kernel; ++k) {
    taps[size_t(k)] = o * g.stride - g.padding + k * g.dilation;
    if (taps[size_t(k)] < 0 || taps[size_t(k)] >= extent) return {};
  }
  return taps;
}

// out = the phases of g's output (forward geometry): bit o of phase p set
// when every tap of o is inside the grid and has phase p. Separable, per
// output z plane (thread-local buffers, no intermediate volume): z and y are
// ANDs of whole rows, then x shifts and ANDs the bits of the few rows left
// (after both strides: 1/4 of the input's rows for SSCNet's conv1_1).
void erode(const PhaseBits& in, const MapGeometry& g, GridDims od, PhaseBits& out, int threads) {
  const GridDims id = in.dims;
  const int s = g.stride, ks = g.kernel;
  shape(out, od);
  const int64_t wi = in.words, wo = out.words;
  const int64_t wa = words_for(int64_t(s) * od.x);  // an x-eroded row before decimation (input resolution)
  const int64_t plane_in = int64_t(id.y) * 2 * wi, pair = 2 * wi;  // words of a z plane, of a line's two rows
  // A row with `guard` zero words either side: every shifted read stays inside.
  const int64_t guard = 2 + (g.padding + (ks - 1) * g.dilation) / 64, padded = 2 * guard + std::max(wi, wa);
  // Tap k reads the row shifted by k*d - p bits: a word offset and a bit shift.
  std::vector<int64_t> tap_word(static_cast<size_t>(ks));
  std::vector<int> tap_shift(static_cast<size_t>(ks));
  for (int k = 0; k < ks; ++k) {
    tap_word[size_t(k)] = guard + ((k * g.dilation - g.padding) >> 6);
    tap_shift[size_t(k)] = (k * g.dilation - g.padding) & 63;
  }
  std::vector<std::vector<int>> y_taps(size_t(od.y)), z_taps(size_t(od.z));
  for (int y = 0; y < od.y; ++y) y_taps[size_t(y)] = axis_taps(y, g, id.y);
  for (int z = 0; z < od.z; ++z) z_taps[size_t(z)] = axis_taps(z, g, id.z);
  // AND of rows: dst = rows[0] & rows[1] & ... of n words (0 when no rows).
  auto and_rows = [](uint64_t* dst, const uint64_t* base, const std::vector<int>& rows, int64_t row_words,
                     int64_t n) {
    if (rows.empty()) {
      std::fill_n(dst, n, uint64_t(0));
      return;
    }
    std::copy_n(base + rows[0] * row_words, n, dst);
    for (size_t k = 1; k < rows.size(); ++k) {
      const uint64_t* src = base + rows[k] * row_words;
      for (int64_t e = 0; e < n; ++e) dst[e] &= src[e];
    }
  };
  threads = threads_for(int64_t(od.z) * (plane_in + int64_t(od.y) * (pair + 2 * wa)) * ks, threads);
#pragma omp parallel num_threads(threads) if (threads > 1)
  {
    std::vector<uint64_t> zplane(static_cast<size_t>(plane_in)), ypair(static_cast<size_t>(pair)),
        row(static_cast<size_t>(padded), 0), a(static_cast<size_t>(wa));
#pragma omp for schedule(static)
    for (int z = 0; z < od.z; ++z) {
      and_rows(zplane.data(), in.bits.data(), z_taps[size_t(z)], plane_in, plane_in);
      uint64_t* dst_plane = out.bits.data() + int64_t(z) * od.y * 2 * wo;
      for (int y = 0; y < od.y; ++y) {
        and_rows(ypair.data(), zplane.data(), y_taps[size_t(y)], pair, pair);
        for (int q = 0; q < 2; ++q) {
          // x: bit j of `a` = AND over taps of bit j - p + k*d (0 outside the
          // line). Bits of voxels past od.x come out 0: their last tap lies
          // past the input line (PyTorch's output extent), where the bits are 0.
          for (int64_t w = 0; w < wi; ++w) row[size_t(guard + w)] = ypair[size_t(q * wi + w)];
          for (int64_t w = 0; w < wa; ++w) a[size_t(w)] = kAllBits;
          for (int k = 0; k < ks; ++k) {
            const uint64_t* src = row.data() + tap_word[size_t(k)];
            const int sh = tap_shift[size_t(k)];
            for (int64_t w = 0; w < wa; ++w) a[size_t(w)] &= src[w] >> sh | (src[w + 1] << 1) << (63 - sh);  // no shift by 64
          }
          uint64_t* dst = dst_plane + (int64_t(y) * 2 + q) * wo;
          if (s == 1) {
            for (int64_t w = 0; w < wo; ++w) dst[w] = a[size_t(w)];
          } else if (s == 2) {
            for (int64_t w = 0; w < wo; ++w)
              dst[w] = even_bits(a[size_t(2 * w)]) | (2 * w + 1 < wa ? even_bits(a[size_t(2 * w + 1)]) << 32 : 0);
          } else {
            for (int64_t w = 0; w < wo; ++w) dst[w] = 0;
            for (int64_t x = 0; x < od.x; ++x)
              dst[x / 64] |= (a[size_t(s * x / 64)] >> (s * x % 64) & 1) << (x % 64);
          }
        }
      }
    }
  }
}

// dst keeps phase p only where src has phase p too.
void keep_equal(PhaseBits& dst, const PhaseBits& src, int threads) {
  const int64_t n = int64_t(dst.bits.size());
  threads = threads_for(n, threads);
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int64_t e = 0; e < n; ++e) dst.bits[size_t(e)] &= src.bits[size_t(e)];
}

// The conv's output row for input rows that all equal `c` (and a residual row
// equal to `res`), through the kernel path the real call takes: a dense
// geometry whose only output voxel reads a whole window of constant rows (or
// the identity table of a 1x1 conv), the same input row stride, the same
// weights (bf16 or not).
std::vector<float> conv_constant(const CNode& n, int cin, int64_t in_stride, bool identity, bool bf16, bool winograd,
                                 const std::vector<float>& c, const float* res, std::vector<float>& in,
                                 std::vector<float>& scratch) {
  const MapGeometry& g = n.geom;
  const int ext = identity ? 1 : (g.kernel - 1) * g.dilation + 1;
  const int64_t rows = int64_t(ext) * ext * ext;
  in.assign(size_t(rows * in_stride), 0.f);
  std::vector<float> out(size_t(n.channels));
  for (int64_t r = 0; r < rows; ++r) std::copy(c.begin(), c.end(), in.begin() + r * in_stride);
  const int K = g.volume();
  scratch.resize(std::max(scratch.size(), conv_kernel_scratch_floats(cin, K, n.channels)));
  DenseConvGeometry dg;
  dg.in_x = dg.in_y = dg.in_z = ext;
  dg.out_x = dg.out_y = dg.out_z = 1;
  dg.kernel = g.kernel, dg.stride = g.stride, dg.dilation = g.dilation, dg.padding = 0;
  ConvKernelArgs a;
  a.in = in.data();
  a.in_stride = in_stride;
  a.cin = cin;
  a.K = K;
  a.n_out = 1;
  a.weights = n.weights.data();
  a.weights_bf16 = call_weights_bf16(n, bf16);
  a.weights_wino = call_weights_wino(n, bf16, winograd);
  a.bias = n.bias.empty() ? nullptr : n.bias.data();
  a.residual = res;
  a.residual_stride = n.channels;
  a.out = out.data();
  a.out_stride = n.channels;
  a.cout = n.channels;
  a.relu = n.relu;
  a.scratch = scratch.data();
  if (!identity) a.dense = &dg;
  conv_kernel(a);
  return out;
}

ConstFeatureView row(const std::vector<float>& v) { return {v.data(), 1, int(v.size()), int64_t(v.size())}; }

// The two constant rows of value i from its inputs' (phases present only).
void constant_rows(const CompiledModel& m, const FarFieldCalls& calls, size_t i, FarField& ff) {
  const CNode& n = m.values[i];
  const PhaseBits& ph = ff.phases(i);
  for (int p = 1; p <= 2; ++p) {
    auto& c = ff.constant[i][size_t(p)];
    if (!ph.voxels[size_t(p)]) {
      c.clear();
      continue;
    }
    auto in_c = [&](size_t k) -> const std::vector<float>& { return ff.constant[size_t(n.inputs[k])][size_t(p)]; };
    c.assign(size_t(n.channels), 0.f);
    FeatureView out{c.data(), 1, n.channels, n.channels};
    switch (n.op) {
      case OpKind::conv:
        c = conv_constant(n, m.values[size_t(n.inputs[0])].channels, calls.in_stride[i], calls.identity[i],
                          calls.bf16, calls.winograd, in_c(0),
                          n.residual >= 0 ? ff.constant[size_t(n.residual)][size_t(p)].data() : nullptr, ff.tiny,
                          ff.scratch);
        break;
      case OpKind::maxpool: c = in_c(0); break;
      case OpKind::affine: run_affine(row(in_c(0)), n.scale.data(), n.shift.data(), n.relu, out, 1); break;
      case OpKind::relu: run_relu(row(in_c(0)), out, 1); break;
      case OpKind::softmax: run_softmax(row(in_c(0)), out, 1); break;
      case OpKind::add: run_add(row(in_c(0)), row(in_c(1)), n.relu, out, 1); break;
      case OpKind::concat: {
        c.clear();
        for (size_t k = 0; k < n.inputs.size(); ++k) c.insert(c.end(), in_c(k).begin(), in_c(k).end());
        break;
      }
      default: break;
    }
  }
}

}  // namespace

void analyse_far_field(const CompiledModel& m, const FarFieldCalls& calls, const float* input, FarField& ff,
                       int threads) {
  const size_t nv = m.values.size();
  ff.active.assign(nv, 0);
  ff.phase_owner.assign(nv, -1);
  ff.owned.resize(nv);
  ff.constant.resize(nv);
  for (size_t i = 0; i < nv; ++i) {
    const CNode& n = m.values[i];
    auto inputs_active = [&] {
      for (int x : n.inputs)
        if (!ff.active[size_t(x)]) return false;
      return n.residual < 0 || bool(ff.active[size_t(n.residual)]);
    };
    // The phases of value i are those of `owner`'s planes; a value mixing two
    // sources (a residual, add or concat of differently eroded values) gets
    // planes of its own.
    int owner = -1;
    auto mix_in = [&](int x) {
      const int other = ff.phase_owner[size_t(x)];
      if (other == owner) return;
      PhaseBits& own = ff.owned[i];
      if (owner != int(i)) {
        const PhaseBits& from = ff.owned[size_t(owner)];
        own.dims = from.dims;
        own.words = from.words;
        own.bits.assign(from.bits.begin(), from.bits.end());
        owner = int(i);
      }
      keep_equal(own, ff.owned[size_t(other)], threads);
    };
    switch (n.op) {
      case OpKind::input:
        if (n.channels != 1 || i != 0) break;
        classify_input(input, calls.dims[i], ff.owned[i], threads);
        owner = int(i);
        ff.constant[i][1] = {0.001f};
        ff.constant[i][2] = {-0.001f};
        break;
      case OpKind::conv:
      case OpKind::maxpool: {
        if (!inputs_active() || n.geom.transposed) break;
        const MapGeometry& g = n.geom;
        const int from = ff.phase_owner[size_t(n.inputs[0])];
        if (g.kernel == 1 && g.stride == 1 && g.padding == 0) {  // pointwise: the input's phases
          owner = from;
        } else {
          erode(ff.owned[size_t(from)], g, calls.dims[i], ff.owned[i], threads);
          owner = int(i);
        }
        if (n.residual >= 0) mix_in(n.residual);
        break;
      }
      case OpKind::affine:
      case OpKind::relu:
      case OpKind::softmax:
      case OpKind::add:
      case OpKind::concat:
        if (!inputs_active()) break;
        owner = ff.phase_owner[size_t(n.inputs[0])];
        for (size_t k = 1; k < n.inputs.size(); ++k) mix_in(n.inputs[k]);
        break;
      case OpKind::deconv: break;
    }
    if (owner < 0) continue;
    if (owner == int(i)) count_voxels(ff.owned[i], threads);
    const PhaseBits& ph = ff.owned[size_t(owner)];
    const double constant = double(ph.voxels[1] + ph.voxels[2]);
    if (constant < kMinConstantFraction * double(calls.dims[i].count())) continue;  // not worth it: compute all
    ff.active[i] = 1;
    ff.phase_owner[i] = owner;
    if (n.op != OpKind::input) constant_rows(m, calls, i, ff);
  }
}

void phase_ranges(FarField& ff, size_t v, const LineBits* needed, int64_t block, std::shared_ptr<const RowRanges>& compute,
                  std::array<std::shared_ptr<const RowRanges>, 3>& fill,
                  std::array<std::shared_ptr<RowRanges>, 3>* storage) {
  assert(block >= 1 && block <= 64 && std::has_single_bit(uint64_t(block)));
  const PhaseBits& phase = ff.phases(v);
  const int64_t X = phase.dims.x, W = phase.words, lines = int64_t(phase.dims.y) * phase.dims.z;
  assert(!needed || (needed->dims == phase.dims && needed->words == W));
  const uint64_t tail = tail_mask(X);
  std::array<std::shared_ptr<RowRanges>, 3>& st = storage ? *storage : ff.ranges;
  std::array<RowRanges*, 3> r;
  for (size_t k = 0; k < 3; ++k) {
    if (!st[k]) st[k] = std::make_shared<RowRanges>();
    r[k] = st[k].get();
    r[k]->clear();  // empty, with the last call's storage
  }
  std::vector<uint64_t> all(needed ? 0 : size_t(W), kAllBits), rows(static_cast<size_t>(5 * W));
  uint64_t* runs[3] = {rows.data(), rows.data() + W, rows.data() + 2 * W};
  uint64_t* must[3] = {nullptr, rows.data() + 3 * W, rows.data() + 4 * W};
  for (int64_t l = 0; l < lines; ++l) {
    const int64_t base = l * X;
    const uint64_t* nd = needed ? needed->line(l) : all.data();
    const uint64_t* p1 = phase.row(l, 1);
    const uint64_t* p2 = phase.row(l, 2);
    for (int64_t w = 0; w < W; ++w) {
      const uint64_t line = w + 1 == W ? tail : kAllBits, inside = line & nd[w];
      runs[0][w] = whole_blocks(~(p1[w] | p2[w]) & inside, block) & line;
      must[1][w] = p1[w] & inside & ~runs[0][w];
      must[2][w] = p2[w] & inside & ~runs[0][w];
      runs[1][w] = (p1[w] | ~nd[w]) & line;
      runs[2][w] = (p2[w] | ~nd[w]) & line;
    }
    for_each_run(runs[0], W, [&](int64_t b, int64_t e) { r[0]->append(base + b, base + e); });
    for (size_t q = 1; q <= 2; ++q)
      for_each_run(runs[q], W, [&](int64_t b, int64_t e) {
        const int64_t first = next_set(must[q], W, b);
        if (first < e) r[q]->append(base + first, base + last_set_before(must[q], e) + 1);
      });
  }
  for (RowRanges* x : r) x->finish();
  compute = st[0];
  for (size_t q = 1; q <= 2; ++q) fill[q] = r[q]->runs.empty() ? nullptr : st[q];
}

}  // namespace ssc::engine
