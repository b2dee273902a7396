#include "graph/far_field.h"

#include <omp.h>

#include <algorithm>
#include <type_traits>

#include "kernels/conv_kernel.h"
#include "tensor/ops.h"

namespace ssc::engine {

namespace {

// out[o] = p when every tap of o (forward geometry, inside the grid) has phase
// p, else 0; separable (x, then y, then z), one pass per axis over fixed z
// slices, so the result does not depend on the thread count.
void erode(const uint8_t* in, GridDims id, const MapGeometry& g, GridDims od, uint8_t* out, std::vector<uint8_t>& t1,
           std::vector<uint8_t>& t2, int threads) {
  const int s = g.stride, d = g.dilation, p = g.padding, ks = g.kernel;
  auto tap = [&](int o, int k, int extent) {
    const int i = o * s - p + k * d;
    return (i >= 0 && i < extent) ? i : -1;
  };
  t1.resize(size_t(id.z) * id.y * od.x);
  t2.resize(size_t(id.z) * od.y * od.x);
  // Threads only for big grids: a parallel region per pass costs more than a
  // 60x36x60 pass, and far more when the cores are shared.
  if (int64_t(id.count()) * ks < (int64_t(1) << 22)) threads = 1;
  // x: output x whose taps are all inside the line are [x_lo, x_hi); the
  // others see padding and are 0. Tap k of x reads src[x*s + k*d - p].
  int x_lo = 0, x_hi = od.x;
  while (x_lo < od.x && (tap(x_lo, 0, id.x) < 0 || tap(x_lo, ks - 1, id.x) < 0)) ++x_lo;
  while (x_hi > x_lo && (tap(x_hi - 1, 0, id.x) < 0 || tap(x_hi - 1, ks - 1, id.x) < 0)) --x_hi;
  auto x_pass = [&](auto stride) {
    constexpr int S = decltype(stride)::value;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
    for (int z = 0; z < id.z; ++z)
      for (int y = 0; y < id.y; ++y) {
        const uint8_t* src = in + (size_t(z) * id.y + y) * id.x;
        uint8_t* dst = t1.data() + (size_t(z) * id.y + y) * od.x;
        std::fill(dst, dst + od.x, uint8_t(0));
        if (x_lo >= x_hi) continue;
        const uint8_t* s0 = src - p;
        for (int x = x_lo; x < x_hi; ++x) dst[x] = s0[x * S];
        for (int k = 1; k < ks; ++k) {
          const uint8_t* sk = src + k * d - p;
          for (int x = x_lo; x < x_hi; ++x) dst[x] = sk[x * S] == dst[x] ? dst[x] : 0;
        }
      }
  };
  if (s == 1) x_pass(std::integral_constant<int, 1>{});
  else if (s == 2) x_pass(std::integral_constant<int, 2>{});
  else {
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
    for (int z = 0; z < id.z; ++z)
      for (int y = 0; y < id.y; ++y) {
        const uint8_t* src = in + (size_t(z) * id.y + y) * id.x;
        uint8_t* dst = t1.data() + (size_t(z) * id.y + y) * od.x;
        for (int x = 0; x < od.x; ++x) {
          int i = tap(x, 0, id.x);
          uint8_t r = i < 0 ? 0 : src[i];
          for (int k = 1; k < ks && r; ++k) {
            i = tap(x, k, id.x);
            const uint8_t v = i < 0 ? 0 : src[i];
            r = v == r ? r : 0;
          }
          dst[x] = r;
        }
      }
  }
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int z = 0; z < id.z; ++z)
    for (int y = 0; y < od.y; ++y) {
      uint8_t* dst = t2.data() + (size_t(z) * od.y + y) * od.x;
      const int i0 = tap(y, 0, id.y);
      if (i0 < 0) {
        std::fill(dst, dst + od.x, uint8_t(0));
      } else {
        std::copy_n(t1.data() + (size_t(z) * id.y + i0) * od.x, od.x, dst);
      }
      for (int k = 1; k < ks; ++k) {
        const int i = tap(y, k, id.y);
        if (i < 0) {
          std::fill(dst, dst + od.x, uint8_t(0));
          break;
        }
        const uint8_t* src = t1.data() + (size_t(z) * id.y + i) * od.x;
        for (int x = 0; x < od.x; ++x) dst[x] = src[x] == dst[x] ? dst[x] : 0;
      }
    }
  const size_t plane = size_t(od.y) * od.x;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int z = 0; z < od.z; ++z) {
    uint8_t* dst = out + size_t(z) * plane;
    const int i0 = tap(z, 0, id.z);
    if (i0 < 0) {
      std::fill(dst, dst + plane, uint8_t(0));
      continue;
    }
    std::copy_n(t2.data() + size_t(i0) * plane, plane, dst);
    for (int k = 1; k < ks; ++k) {
      const int i = tap(z, k, id.z);
      if (i < 0) {
        std::fill(dst, dst + plane, uint8_t(0));
        break;
      }
      const uint8_t* src = t2.data() + size_t(i) * plane;
      for (size_t e = 0; e < plane; ++e) dst[e] = src[e] == dst[e] ? dst[e] : 0;
    }
  }
}

// dst[e] = dst[e] when src[e] has the same phase, else 0.
void keep_equal(uint8_t* dst, const uint8_t* src, size_t n) {
  for (size_t e = 0; e < n; ++e) dst[e] = src[e] == dst[e] ? dst[e] : 0;
}

// The conv's output row for input rows that all equal `c` (and a residual row
// equal to `res`), through the kernel path the real call takes: a dense
// geometry whose only output voxel reads a whole window of constant rows (or
// the identity table of a 1x1 conv), the same input row stride, the same
// weights (bf16 or not).
std::vector<float> conv_constant(const CNode& n, int cin, int64_t in_stride, bool identity, bool bf16,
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
  a.weights_bf16 = bf16 && !n.weights_bf16.empty() ? n.weights_bf16.data() : nullptr;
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

}  // namespace

void analyse_far_field(const CompiledModel& m, const FarFieldCalls& calls, const float* input, FarField& ff,
                       int threads) {
  const size_t nv = m.values.size();
  ff.active.assign(nv, 0);
  ff.phase.resize(nv);
  ff.constant.resize(nv);
  ff.constant_voxels.assign(nv, 0);
  std::vector<uint8_t>& t1 = ff.t1;
  std::vector<uint8_t>& t2 = ff.t2;
  for (size_t i = 0; i < nv; ++i) {
    const CNode& n = m.values[i];
    const GridDims od = calls.dims[i];
    const size_t count = size_t(od.count());
    auto& ph = ff.phase[i];
    auto inputs_active = [&] {
      for (int x : n.inputs)
        if (!ff.active[size_t(x)]) return false;
      return n.residual < 0 || bool(ff.active[size_t(n.residual)]);
    };
    bool ok = false;
    switch (n.op) {
      case OpKind::input:
        if (n.channels != 1 || i != 0) break;
        ph.resize(count);
        for (size_t e = 0; e < count; ++e) ph[e] = input[e] == 0.001f ? 1 : input[e] == -0.001f ? 2 : 0;
        ff.constant[i][1] = {0.001f};
        ff.constant[i][2] = {-0.001f};
        ok = true;
        break;
      case OpKind::conv:
      case OpKind::maxpool:
        if (!inputs_active() || n.geom.transposed) break;
        ph.resize(count);
        erode(ff.phase[size_t(n.inputs[0])].data(), calls.dims[size_t(n.inputs[0])], n.geom, od, ph.data(), t1, t2,
              threads);
        if (n.residual >= 0) keep_equal(ph.data(), ff.phase[size_t(n.residual)].data(), count);
        ok = true;
        break;
      case OpKind::affine:
      case OpKind::relu:
      case OpKind::softmax:
        if (!inputs_active()) break;
        ph = ff.phase[size_t(n.inputs[0])];
        ok = true;
        break;
      case OpKind::add:
      case OpKind::concat:
        if (!inputs_active()) break;
        ph = ff.phase[size_t(n.inputs[0])];
        for (size_t k = 1; k < n.inputs.size(); ++k) keep_equal(ph.data(), ff.phase[size_t(n.inputs[k])].data(), count);
        ok = true;
        break;
      case OpKind::deconv: break;
    }
    if (!ok) continue;
    int64_t constant = 0;
    bool has[3] = {false, false, false};
    for (uint8_t v : ph) {
      constant += v != 0;
      has[v] = true;
    }
    if (double(constant) < kMinConstantFraction * double(count)) continue;  // not worth it: compute all
    ff.active[i] = 1;
    ff.constant_voxels[i] = constant;
    if (n.op == OpKind::input) continue;
    for (int p = 1; p <= 2; ++p) {
      auto& c = ff.constant[i][size_t(p)];
      if (!has[p]) {
        c.clear();
        continue;
      }
      auto in_c = [&](size_t k) -> const std::vector<float>& { return ff.constant[size_t(n.inputs[k])][size_t(p)]; };
      c.assign(size_t(n.channels), 0.f);
      FeatureView out{c.data(), 1, n.channels, n.channels};
      switch (n.op) {
        case OpKind::conv:
          c = conv_constant(n, m.values[size_t(n.inputs[0])].channels, calls.in_stride[i], calls.identity[i],
                            calls.bf16, in_c(0),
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
}

void phase_ranges(GridDims dims, const uint8_t* phase, const uint8_t* needed, int64_t block,
                  std::shared_ptr<const RowRanges>& compute, std::array<std::shared_ptr<const RowRanges>, 3>& fill) {
  RowRanges c, f[3];
  const int64_t lines = int64_t(dims.y) * dims.z, X = dims.x;
  for (int64_t l = 0; l < lines; ++l) {
    const int64_t base = l * X;
    const uint8_t* ph = phase + base;
    const uint8_t* nd = needed ? needed + base : nullptr;
    // Rows to compute: the blocks holding a needed phase-0 voxel.
    int64_t open = -1;
    for (int64_t b0 = 0; b0 < X; b0 += block) {
      const int64_t b1 = std::min(X, b0 + block);
      bool any = false;
      for (int64_t x = b0; x < b1 && !any; ++x) any = ph[x] == 0 && (!nd || nd[x]);
      if (any && open < 0) open = b0;
      if (!any && open >= 0) {
        c.append(base + open, base + b0);
        open = -1;
      }
    }
    if (open >= 0) c.append(base + open, base + X);
    // Rows to fill: exact runs of each constant phase (where needed).
    for (int64_t x = 0; x < X;) {
      const uint8_t v = (nd && !nd[x]) ? 0 : ph[x];
      if (!v) {
        ++x;
        continue;
      }
      int64_t e = x + 1;
      while (e < X && ph[e] == v && (!nd || nd[e])) ++e;
      f[v].append(base + x, base + e);
      x = e;
    }
  }
  for (auto* r : {&c, &f[1], &f[2]}) r->finish();
  compute = std::make_shared<const RowRanges>(std::move(c));
  for (int q = 1; q <= 2; ++q) fill[size_t(q)] = f[q].runs.empty() ? nullptr : std::make_shared<const RowRanges>(std::move(f[q]));
}

}  // namespace ssc::engine
