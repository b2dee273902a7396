// The frustum policy's backward pass over receptive fields: which voxels of
// every value the outputs' region reads (required_masks), on masks of one bit
// per voxel; required_masks_reference is the same on byte masks, kept as the
// tests' oracle. docs/engine.md, "Policies and the receptive field".
#include <algorithm>

#include "graph/compiled.h"
#include "ssc/formats/error.h"
#include "tensor/line_bits.h"

namespace ssc::engine {

namespace {

[[noreturn]] void region_mismatch(GridDims r, const std::string& role, GridDims o) {
  throw Error("frustum policy: the evaluated region is " + dims_text(r) + " but output '" + role + "' is " + dims_text(o));
}

// The input index that output o reads through tap k of g along one axis, or -1.
inline int map_tap(const MapGeometry& g, int o, int k, int extent) {
  if (!g.transposed) {
    const int i = o * g.stride - g.padding + k * g.dilation;
    return (i >= 0 && i < extent) ? i : -1;
  }
  const int num = o + g.padding - k * g.dilation;
  if (num < 0 || num % g.stride != 0) return -1;
  const int i = num / g.stride;
  return i < extent ? i : -1;
}

// Bits [s, s + 64) of a line of n words (zero outside it).
inline uint64_t bits_at(const uint64_t* src, int64_t n, int64_t s) {
  const int64_t q = s >= 0 ? s / 64 : -((63 - s) / 64);
  const int r = int(s - q * 64);
  const uint64_t lo = (q >= 0 && q < n) ? src[q] : 0;
  if (r == 0) return lo;
  const uint64_t hi = (q + 1 >= 0 && q + 1 < n) ? src[q + 1] : 0;
  return (lo >> r) | (hi << (64 - r));
}

// dilate_through on bit masks: ORs into `in` every voxel that some voxel of
// `out` reads through g. t1, t2: scratch.
void dilate_bits(const LineBits& out, const MapGeometry& g, LineBits& in, LineBits& t1, LineBits& t2) {
  const GridDims od = out.dims, id = in.dims;
  const int ks = g.kernel;
  // x: [oz][oy][ox] -> [oz][oy][ix]
  t1.reset(GridDims{id.x, od.y, od.z});
  const bool shift_only = !g.transposed && g.stride == 1;  // input x = out x + k*d - p
  const uint64_t tail = tail_mask(id.x);
  const int64_t W = t1.words, OW = out.words;
  if (shift_only && W == 1 && OW == 1) {  // lines of up to 64 voxels: one shift per tap
    for (int64_t l = 0; l < out.lines(); ++l) {
      const uint64_t src = *out.line(l);
      uint64_t v = 0;
      for (int k = 0; k < ks; ++k) {
        const int off = k * g.dilation - g.padding;  // dst bit o + off |= src bit o
        if (off >= 0 && off < 64) v |= src << off;
        if (off < 0 && off > -64) v |= src >> -off;
      }
      *t1.line(l) = v & tail;
    }
  } else if (shift_only) {
    for (int64_t l = 0; l < out.lines(); ++l) {
      const uint64_t* src = out.line(l);
      uint64_t* dst = t1.line(l);
      for (int k = 0; k < ks; ++k) {
        const int off = k * g.dilation - g.padding;
        for (int64_t j = 0; j < W; ++j) dst[j] |= bits_at(src, OW, j * 64 - off);
      }
      dst[W - 1] &= tail;
    }
  } else {
    // Strided or transposed: readers[i] = the output bits whose taps read
    // input x = i; input bit i is set when one of them is.
    static thread_local std::vector<uint64_t> readers_storage;
    std::vector<uint64_t>& readers = readers_storage;
    readers.assign(size_t(int64_t(id.x) * OW), 0);
    for (int o = 0; o < od.x; ++o)
      for (int k = 0; k < ks; ++k)
        if (const int i = map_tap(g, o, k, id.x); i >= 0) readers[size_t(int64_t(i) * OW + o / 64)] |= uint64_t(1) << (o % 64);
    for (int64_t l = 0; l < out.lines(); ++l) {
      const uint64_t* src = out.line(l);
      uint64_t* dst = t1.line(l);
      for (int i = 0; i < id.x; ++i) {
        uint64_t any = 0;
        for (int64_t j = 0; j < OW; ++j) any |= src[j] & readers[size_t(int64_t(i) * OW + j)];
        dst[i / 64] |= uint64_t(any != 0) << (i % 64);
      }
    }
  }
  // y: [oz][oy][ix] -> [oz][iy][ix]
  t2.reset(GridDims{id.x, id.y, od.z});
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int k = 0; k < ks; ++k)
        if (const int iy = map_tap(g, y, k, id.y); iy >= 0) {
          const uint64_t* src = t1.line(int64_t(z) * od.y + y);
          uint64_t* dst = t2.line(int64_t(z) * id.y + iy);
          for (int64_t j = 0; j < W; ++j) dst[j] |= src[j];
        }
  // z: [oz][iy][ix] -> [iz][iy][ix]
  const int64_t plane = int64_t(id.y) * W;
  for (int z = 0; z < od.z; ++z)
    for (int k = 0; k < ks; ++k)
      if (const int iz = map_tap(g, z, k, id.z); iz >= 0) {
        const uint64_t* src = t2.bits.data() + z * plane;
        uint64_t* dst = in.bits.data() + iz * plane;
        for (int64_t j = 0; j < plane; ++j) dst[j] |= src[j];
      }
}

}  // namespace

void dilate_through(const std::vector<uint8_t>& out_mask, GridDims od, const MapGeometry& g, GridDims id,
                    std::vector<uint8_t>& in_mask, int threads) {
  const int s = g.stride, d = g.dilation, p = g.padding, ks = g.kernel;
  auto tap = [&](int o, int k, int extent) { return map_tap(g, o, k, extent); };
  // The two intermediates keep their storage per calling thread: planning
  // region after region then touches no fresh pages (a page fault costs
  // ~10 us here). The references name the caller's, also inside the loops.
  static thread_local std::vector<uint8_t> t1_storage, t2_storage;
  std::vector<uint8_t>& t1 = t1_storage;
  std::vector<uint8_t>& t2 = t2_storage;
  threads = std::max(1, threads);
  // Every pass writes whole planes (or plane chunks) of its own per
  // iteration: ORs, the same masks for any thread count.
  // x: [oz][oy][ox] -> [oz][oy][ix]
  t1.assign(size_t(od.z) * od.y * id.x, 0);
  const bool shift_only = !g.transposed && s == 1;  // input x = out x + k*d - p: shifted ORs (vectorised)
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y) {
      const uint8_t* src = out_mask.data() + (size_t(z) * od.y + y) * od.x;
      uint8_t* dst = t1.data() + (size_t(z) * od.y + y) * id.x;
      if (shift_only) {
        for (int k = 0; k < ks; ++k) {
          const int off = k * d - p;  // dst[o + off] |= src[o]
          const int o0 = std::max(0, -off), o1 = std::min(od.x, id.x - off);
          for (int o = o0; o < o1; ++o) dst[o + off] |= src[o];
        }
        continue;
      }
      for (int x = 0; x < od.x; ++x)
        if (src[x])
          for (int k = 0; k < ks; ++k)
            if (int i = tap(x, k, id.x); i >= 0) dst[i] = 1;
    }
  // y: [oz][oy][ix] -> [oz][iy][ix]
  t2.assign(size_t(od.z) * id.y * id.x, 0);
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y) {
      const uint8_t* src = t1.data() + (size_t(z) * od.y + y) * id.x;
      for (int k = 0; k < ks; ++k) {
        const int iy = tap(y, k, id.y);
        if (iy < 0) continue;
        uint8_t* dst = t2.data() + (size_t(z) * id.y + iy) * id.x;
        for (int x = 0; x < id.x; ++x) dst[x] |= src[x];
      }
    }
  // z: [oz][iy][ix] -> [iz][iy][ix], in chunks of each plane
  const int64_t plane = int64_t(id.y) * id.x, kChunk = 16384;
  const int64_t chunks = (plane + kChunk - 1) / kChunk;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1 && chunks > 1)
  for (int64_t c = 0; c < chunks; ++c) {
    const int64_t e0 = c * kChunk, e1 = std::min(plane, e0 + kChunk);
    for (int z = 0; z < od.z; ++z) {
      const uint8_t* src = t2.data() + size_t(z) * size_t(plane);
      for (int k = 0; k < ks; ++k) {
        const int iz = tap(z, k, id.z);
        if (iz < 0) continue;
        uint8_t* dst = in_mask.data() + size_t(iz) * size_t(plane);
        for (int64_t e = e0; e < e1; ++e) dst[e] |= src[e];
      }
    }
  }
}

bool input_read_through_maps_only(const CompiledModel& m, int x) {
  if (m.values[size_t(x)].op != OpKind::input) return false;
  for (const auto& [role, o] : m.outputs)
    if (o == x) return false;
  for (const CNode& n : m.values) {
    const bool reads = std::find(n.inputs.begin(), n.inputs.end(), x) != n.inputs.end() || n.residual == x;
    if (reads && n.op != OpKind::conv && n.op != OpKind::deconv && n.op != OpKind::maxpool) return false;
  }
  return true;
}

void required_masks_reference(const CompiledModel& m, const std::vector<GridDims>& dims, const LabelVolume& region,
                              std::vector<std::vector<uint8_t>>& req, std::vector<char>& full, double full_fraction,
                              int threads) {
  threads = std::max(1, threads);
  const int64_t nv = int64_t(m.values.size());
  // assign() keeps the storage of a previous call: no fresh pages to fault in
  // when a workspace plans region after region.
  req.resize(size_t(nv));
#pragma omp parallel for schedule(dynamic) num_threads(threads) if (threads > 1)
  for (int64_t i = 0; i < nv; ++i) req[size_t(i)].assign(size_t(dims[size_t(i)].count()), 0);
  for (const auto& [role, o] : m.outputs) {
    if (!(region.dims == dims[size_t(o)]))
      region_mismatch(region.dims, role, dims[size_t(o)]);
    for (size_t e = 0; e < region.data.size(); ++e) req[size_t(o)][e] |= region.data[e] != 0;
  }
  // Elementwise passes over one mask, split over the threads (ORs and counts:
  // the same masks for any thread count).
  auto for_elements = [&](int64_t n, auto&& body) {
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1 && n > 65536)
    for (int64_t c = 0; c < (n + 65535) / 65536; ++c) body(c * 65536, std::min(n, c * 65536 + 65536));
  };
  // Deep stacks often need every voxel (the receptive field covers the grid):
  // once a value's mask is known to be full, everything it passes on unchanged
  // or through a stride-1 'same' conv is full too, and no more work is spent
  // on masks that cannot grow.
  full.assign(size_t(nv), 0);
  auto set_full = [&](int x) {
    if (full[size_t(x)]) return;
    uint8_t* v = req[size_t(x)].data();
    for_elements(int64_t(req[size_t(x)].size()), [&](int64_t b, int64_t e) { std::fill(v + b, v + e, uint8_t(1)); });
    full[size_t(x)] = 1;
  };
  for (size_t i = size_t(nv); i-- > 0;) {
    const CNode& n = m.values[i];
    if (n.op == OpKind::input) continue;
    // req[i] is final here (every consumer comes later in the list). A mask
    // at full_fraction or more is made whole: extra voxels are harmless (no
    // needed voxel reads them), and the whole grid runs on the dense kernels.
    if (!full[i]) {
      const uint8_t* v = req[i].data();
      const int64_t size = int64_t(req[i].size());
      int64_t needed = 0;
#pragma omp parallel for schedule(static) num_threads(threads) reduction(+ : needed) if (threads > 1 && size > 65536)
      for (int64_t e = 0; e < size; ++e) needed += v[e] != 0;
      if (double(needed) >= full_fraction * double(size)) set_full(int(i));
    }
    auto same = [&](int x) {
      if (full[size_t(x)]) return;
      if (full[i]) return set_full(x);
      uint8_t* dst = req[size_t(x)].data();
      const uint8_t* src = req[i].data();
      for_elements(int64_t(req[size_t(x)].size()), [&](int64_t b, int64_t e) {
        for (int64_t k = b; k < e; ++k) dst[k] |= src[k];
      });
    };
    if (n.op == OpKind::conv || n.op == OpKind::deconv || n.op == OpKind::maxpool) {
      const int x = n.inputs[0];
      const MapGeometry& g = n.geom;
      const bool same_conv = !g.transposed && g.stride == 1 && g.kernel % 2 == 1 && g.padding == g.dilation * (g.kernel - 1) / 2;
      if (full[size_t(x)]) {
        // nothing can be added
      } else if ((full[i] && same_conv) || input_read_through_maps_only(m, x)) {  // the latter: kept whole
        set_full(x);
      } else {
        dilate_through(req[i], dims[i], g, dims[size_t(x)], req[size_t(x)], threads);
      }
    } else {
      for (int x : n.inputs) same(x);
    }
    if (n.residual >= 0) same(n.residual);
  }
#pragma omp parallel for schedule(dynamic) num_threads(threads) if (threads > 1)
  for (int64_t i = 0; i < nv; ++i)  // inputs, and values nothing reads
    if (!full[size_t(i)])
      full[size_t(i)] = std::find(req[size_t(i)].begin(), req[size_t(i)].end(), uint8_t(0)) == req[size_t(i)].end();
}


void required_masks(const CompiledModel& m, const std::vector<GridDims>& dims, const LabelVolume& region,
                    std::vector<LineBits>& req, std::vector<char>& full, double full_fraction) {
  const int64_t nv = int64_t(m.values.size());
  static thread_local LineBits t1_storage, t2_storage;  // kept per calling thread: no fresh pages per call
  LineBits &t1 = t1_storage, &t2 = t2_storage;
  req.resize(size_t(nv));
  for (int64_t i = 0; i < nv; ++i) req[size_t(i)].reset(dims[size_t(i)]);
  t1.from_bytes(region.dims, region.data.data());  // the region as bits, once for every output
  for (const auto& [role, o] : m.outputs) {
    if (!(region.dims == dims[size_t(o)])) region_mismatch(region.dims, role, dims[size_t(o)]);
    req[size_t(o)].or_with(t1);
  }
  // As required_masks_reference: once a value's mask is full, everything it
  // passes on unchanged or through a stride-1 'same' conv is full too.
  full.assign(size_t(nv), 0);
  auto set_full = [&](int x) {
    if (full[size_t(x)]) return;
    req[size_t(x)].fill();
    full[size_t(x)] = 1;
  };
  for (size_t i = size_t(nv); i-- > 0;) {
    const CNode& n = m.values[i];
    if (n.op == OpKind::input) continue;
    if (!full[i] && double(req[i].count()) >= full_fraction * double(dims[i].count())) set_full(int(i));
    auto same = [&](int x) {
      if (full[size_t(x)]) return;
      if (full[i]) return set_full(x);
      req[size_t(x)].or_with(req[i]);
    };
    if (n.op == OpKind::conv || n.op == OpKind::deconv || n.op == OpKind::maxpool) {
      const int x = n.inputs[0];
      const MapGeometry& g = n.geom;
      const bool same_conv = !g.transposed && g.stride == 1 && g.kernel % 2 == 1 && g.padding == g.dilation * (g.kernel - 1) / 2;
      if (full[size_t(x)]) {
        // nothing can be added
      } else if ((full[i] && same_conv) || input_read_through_maps_only(m, x)) {
        set_full(x);
      } else if (same_conv && g.kernel == 1) {  // 1x1x1: voxel to voxel
        same(x);
      } else {
        dilate_bits(req[i], g, req[size_t(x)], t1, t2);
      }
    } else {
      for (int x : n.inputs) same(x);
    }
    if (n.residual >= 0) same(n.residual);
  }
  for (int64_t i = 0; i < nv; ++i)  // inputs, and values nothing reads
    if (!full[size_t(i)]) full[size_t(i)] = req[size_t(i)].count() == dims[size_t(i)].count();
}

}  // namespace ssc::engine
