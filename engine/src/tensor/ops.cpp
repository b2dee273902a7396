#include "tensor/ops.h"

#include <omp.h>

#include <algorithm>
#include <bit>
#include <cassert>
#include <chrono>
#include <cmath>
#include <cstring>
#include <type_traits>

#include "ssc/formats/error.h"
#include "tensor/exp.h"

namespace ssc::engine {

size_t conv_scratch_floats(int cin, int K, int cout) { return conv_kernel_scratch_floats(cin, K, cout); }
size_t map_scratch_entries(int K) { return size_t(kOpTileRows) * size_t(K); }

static double since(std::chrono::steady_clock::time_point t0, std::chrono::steady_clock::time_point t1) {
  return std::chrono::duration<double>(t1 - t0).count();
}

template <class F>
static void for_tiles(int64_t rows, int threads, F&& body, int64_t tile_rows = kOpTileRows) {
  const int64_t tiles = (rows + tile_rows - 1) / tile_rows;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1 && tiles > 1)
  for (int64_t t = 0; t < tiles; ++t) {
    const int64_t begin = t * tile_rows;
    if constexpr (std::is_invocable_v<F, int, int64_t, int64_t, bool>)
      body(omp_get_thread_num(), begin, std::min(rows, begin + tile_rows), false);
    else
      body(omp_get_thread_num(), begin, std::min(rows, begin + tile_rows));
  }
}

// for_tiles over the runs of `rr` (whole tiles of runs per thread), or over
// every row when rr is null.
template <class F>
static void for_rows(const RowRanges* rr, int64_t rows, int threads, F&& body, int64_t tile_rows = kOpTileRows) {
  if (!rr) return for_tiles(rows, threads, body, tile_rows);
  const int64_t tiles = int64_t(rr->tile_first.size()) - 1;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1 && tiles > 1)
  for (int64_t t = 0; t < tiles; ++t)
    for (size_t k = rr->tile_first[size_t(t)]; k < rr->tile_first[size_t(t) + 1]; ++k) {
      if constexpr (std::is_invocable_v<F, int, int64_t, int64_t, bool>)
        body(omp_get_thread_num(), rr->runs[k].first, rr->runs[k].second, !rr->grouped.empty() && rr->grouped[k]);
      else
        body(omp_get_thread_num(), rr->runs[k].first, rr->runs[k].second);
    }
}

std::shared_ptr<const RowRanges> RowRanges::from_mask(GridDims dims, const uint8_t* mask, int64_t block) {
  // Runs are widened to whole blocks of kRunBlock voxels along x (the line's
  // last block may be shorter): a gap of a few voxels, or a run of three,
  // would otherwise cut the micro-tiles short and leave the FMA units waiting
  // on a few accumulators. The extra rows are computed and never read.
  const int64_t kRunBlock = std::max<int64_t>(1, block);
  auto r = std::make_shared<RowRanges>();
  const int64_t lines = int64_t(dims.y) * dims.z;
  for (int64_t l = 0; l < lines; ++l) {
    const uint8_t* m = mask + l * dims.x;
    const int64_t base = l * dims.x;
    for (int64_t x0 = 0; x0 < dims.x;) {
      // The next block with a needed voxel, then every following such block.
      auto needed = [&](int64_t b0) {
        const int64_t b1 = std::min<int64_t>(b0 + kRunBlock, dims.x);
        for (int64_t x = b0; x < b1; ++x)
          if (m[x]) return true;
        return false;
      };
      if (!needed(x0)) {
        x0 += kRunBlock;
        continue;
      }
      int64_t x1 = x0;
      while (x1 < dims.x && needed(x1)) x1 += kRunBlock;
      x1 = std::min<int64_t>(x1, dims.x);
      r->append(base + x0, base + x1);
      x0 = x1;
    }
  }
  r->finish();
  return r;
}

std::shared_ptr<const RowRanges> RowRanges::from_bits(const LineBits& mask, int64_t block) {
  if (!(block >= 1 && block <= 64 && std::has_single_bit(uint64_t(block))))
    throw Error("row ranges: block " + std::to_string(block) + " is not a power of two up to 64");
  auto r = std::make_shared<RowRanges>();
  const int64_t X = mask.dims.x, W = mask.words;
  const uint64_t tail = tail_mask(X);
  std::vector<uint64_t> wide(static_cast<size_t>(W));
  for (int64_t l = 0; l < mask.lines(); ++l) {
    const uint64_t* m = mask.line(l);
    for (int64_t w = 0; w < W; ++w) wide[size_t(w)] = whole_blocks(m[w], block) & (w + 1 == W ? tail : kAllBits);
    const int64_t base = l * X;
    for_each_run(wide.data(), W, [&](int64_t b, int64_t e) { r->append(base + b, base + e); });
  }
  r->finish();
  return r;
}

void RowRanges::append(int64_t b, int64_t e, int members) {
  const bool group = members > 1;
  if (tile_first.empty()) tile_first.push_back(0);
  // At most kOpTileRows rows a run: the ops' per-thread table scratch holds
  // that many rows (lines longer than 256 voxels).
  for (int64_t s = b; s < e; s += kOpTileRows) {
    const int64_t u = std::min(e, s + kOpTileRows);
    runs.emplace_back(s, u);
    if (group || !grouped.empty()) {
      grouped.resize(runs.size() - 1, 0);
      grouped.push_back(group);
    }
    const int64_t n = (u - s) * members;
    rows += n;
    open_tile_rows_ += n;
    if (open_tile_rows_ >= kOpTileRows) {
      tile_first.push_back(runs.size());
      open_tile_rows_ = 0;
    }
  }
}

void RowRanges::finish() {
  if (tile_first.empty()) tile_first.push_back(0);
  if (tile_first.back() != runs.size()) tile_first.push_back(runs.size());
  open_tile_rows_ = 0;
}

void RowRanges::clear() {
  runs.clear();
  tile_first.clear();
  grouped.clear();
  rows = 0;
  open_tile_rows_ = 0;
}

void clip_rows(const RowRanges* rr, GridDims dims, int64_t r0, int64_t r1, RowRanges& out) {
  out.clear();
  const int64_t X = dims.x;
  if (!rr) {
    for (int64_t b = r0; b < r1; b += X) out.append(b, b + X);
  } else {
    assert(rr->grouped.empty());
    // Runs are in row order and never cross a line, so each lies wholly
    // inside or outside [r0, r1).
    auto it = std::lower_bound(rr->runs.begin(), rr->runs.end(), r0,
                               [](const std::pair<int64_t, int64_t>& run, int64_t r) { return run.first < r; });
    for (; it != rr->runs.end() && it->first < r1; ++it) out.append(it->first, it->second);
  }
  out.finish();
}

void group_lines(const RowRanges* rr, GridDims dims, int d, RowRanges& out) {
  out.clear();
  const int64_t X = dims.x, Y = dims.y, lines = Y * dims.z;
  const size_t n = rr ? rr->runs.size() : 0;
  // first[M] .. first[M + 1]: the runs on line M (runs are in row order and
  // never cross a line); its storage, and the group's intervals', kept per
  // calling thread, as dilate_through's.
  static thread_local std::vector<size_t> first_storage;
  static thread_local std::vector<std::pair<int64_t, int64_t>> iv_storage;
  std::vector<size_t>& first = first_storage;
  std::vector<std::pair<int64_t, int64_t>>& iv = iv_storage;
  // Only the base lines whose groups can hold a run are visited (a chunk of a
  // streamed conv passes a few planes of a large grid): a line's base line
  // lies at most d planes before it, a base line's members at most d planes
  // and d lines after it. first[] covers lines [L0, F1] (offset by L0).
  int64_t L0 = 0, L1 = lines, F1 = lines;
  if (rr) {
    if (n == 0) {
      out.finish();
      return;
    }
    L0 = std::max<int64_t>(0, (rr->runs.front().first / X / Y - d) * Y);
    L1 = rr->runs.back().first / X + 1;
    F1 = std::min<int64_t>(lines, L1 + int64_t(d) * Y + d);
    first.assign(size_t(F1 - L0 + 1), n);
    for (size_t k = n; k-- > 0;) first[size_t(rr->runs[k].first / X - L0)] = k;
    for (int64_t L = F1 - L0; L-- > 0;) first[size_t(L)] = std::min(first[size_t(L)], first[size_t(L + 1)]);
  }
  // The runs on line M (L0 <= M < F1).
  auto on = [&](int64_t M) { return std::pair(first[size_t(M - L0)], first[size_t(M - L0 + 1)]); };
  DenseConvGeometry g;
  g.out_x = dims.x, g.out_y = dims.y, g.out_z = dims.z, g.dilation = d;
  for (int64_t L = L0; L < L1; ++L) {
    const WinoGroup w = wino_group(g, L);
    if (w.my != 0 || w.mz != 0) continue;  // its base line's runs hold it
    const int members = w.members();
    const int64_t base = L * X;
    if (!rr) {
      out.append(base, base + X, members);
      continue;
    }
    if (members == 1) {
      for (auto [i, e] = on(L); i < e; ++i) out.append(rr->runs[i].first, rr->runs[i].second);
      continue;
    }
    // The union of the members' x-intervals, in increasing x.
    iv.clear();
    for (int b = 0; b < 4; ++b) {
      if (!(w.present >> b & 1u)) continue;
      const int64_t M = L + wino_member_offset(g, b & 1, b >> 1) / X, at = M * X;
      for (auto [i, e] = on(M); i < e; ++i) iv.emplace_back(rr->runs[i].first - at, rr->runs[i].second - at);
    }
    std::sort(iv.begin(), iv.end());
    for (size_t i = 0; i < iv.size();) {
      int64_t b = iv[i].first, e = iv[i].second;
      for (++i; i < iv.size() && iv[i].first <= e; ++i) e = std::max(e, iv[i].second);
      out.append(base + b, base + e, members);
    }
  }
  out.finish();
}

int64_t RowRanges::present_entries(const KernelMap& map, int32_t* scratch) const {
  const int K = map.volume();
  int64_t n = 0;
  for (const auto& [b, e] : runs) {
    const int32_t* t = map.range(b, e, scratch);
    for (int64_t i = 0; i < (e - b) * K; ++i) n += t[i] >= 0;
  }
  return n;
}

// A transposed conv whose kernel equals its stride s (no dilation, no
// padding) between full grids: every output voxel (x, y, z) has exactly one
// tap, offset k = ((z % s) * s + y % s) * s + x % s on input voxel (x / s,
// y / s, z / s). So the outputs of one offset on one output line read
// consecutive input rows and lie s rows apart: a 1x1 call of the kernel over
// the identity table with weights [k] and output (and residual) stride s rows.
// Each output is then the kernel's fixed sum over the input channels of its
// one tap (the table path's sum, without its seven empty offsets and the
// table), whatever the rows of the call and the thread count.
static bool disjoint_transposed(const KernelMap& map) {
  const MapGeometry& g = map.geometry();
  if (!g.transposed || g.kernel != g.stride || g.dilation != 1 || g.padding != 0 || !map.input().is_full() ||
      !map.output().is_full())
    return false;
  const GridDims id = map.input().dims(), od = map.output().dims();
  return od.x == id.x * g.stride && od.y == id.y * g.stride && od.z == id.z * g.stride;
}

static void run_disjoint_transposed(const KernelMap& map, ConstFeatureView in, const float* packed_weights,
                                    const float* bias, const ConstFeatureView* residual, FeatureView out, bool relu,
                                    const OpScratch& sc) {
  const int s = map.geometry().stride;
  const GridDims id = map.input().dims(), od = map.output().dims();
  const int64_t X = od.x, taps = int64_t(in.channels) * out.channels;
  DenseConvGeometry lines;  // whole output lines per dense call (dense_call_rows)
  lines.out_x = od.x, lines.out_y = od.y, lines.out_z = od.z;
  for_rows(sc.ranges, out.rows, sc.threads, [&](int thread, int64_t begin, int64_t end) {
    using clock = std::chrono::steady_clock;
    clock::time_point t0;
    if (sc.times) t0 = clock::now();
    for (int64_t line_begin = begin; line_begin < end;) {
      const int64_t line = line_begin / X, x0 = line_begin % X, x1 = std::min(end - line * X, X);
      const int64_t y = line % od.y, z = line / od.y;
      const int64_t in_line = (z / s * id.y + y / s) * id.x;
      for (int px = 0; px < s; ++px) {
        const int64_t first = x0 + ((px - x0 % s) % s + s) % s;  // the line's first x >= x0 of this offset
        if (first >= x1) continue;
        const int k = int((z % s * s + y % s) * s + px);
        const int64_t o = line * X + first;
        ConvKernelArgs a;
        a.in = in.data + (in_line + first / s) * in.stride;
        a.in_stride = in.stride;
        a.cin = in.channels;
        a.K = 1;
        a.n_out = (x1 - 1 - first) / s + 1;
        a.weights = packed_weights + size_t(k) * size_t(taps);
        a.bias = bias;
        if (residual) {
          a.residual = residual->data + o * residual->stride;
          a.residual_stride = s * residual->stride;
        }
        a.out = out.data + o * out.stride;
        a.out_stride = s * out.stride;
        a.cout = out.channels;
        a.relu = relu;
        a.scratch = sc.floats + size_t(thread) * sc.floats_per_thread;
        conv_kernel(a);
      }
      line_begin = line * X + x1;
    }
    if (sc.times) sc.times[thread].arith += since(t0, clock::now());
  }, dense_call_rows(lines, kOpTileRows));
}

void run_conv(const KernelMap& map, ConstFeatureView in, const float* packed_weights, const float* bias,
              const ConstFeatureView* residual, FeatureView out, bool relu, const OpScratch& sc,
              const uint32_t* weights_bf16, const float* weights_wino) {
  if (disjoint_transposed(map)) return run_disjoint_transposed(map, in, packed_weights, bias, residual, out, relu, sc);
  const int K = map.volume();
  // A forward conv between full grids: the kernel derives its taps from the
  // geometry (ConvKernelArgs::dense), so no table is built or read.
  const MapGeometry& g = map.geometry();
  const bool implied = map.input().is_full() && map.output().is_full() && !g.transposed && !map.identity();
  DenseConvGeometry geom;
  // F(2x2x2, 3x3x3): the rows as tile groups (group_lines), or without the
  // storage for them dense calls of whole plane pairs (dense_call_rows).
  const bool wino_groups = implied && weights_wino;
  if (implied) {
    const GridDims id = map.input().dims(), od = map.output().dims();
    geom.in_x = id.x, geom.in_y = id.y, geom.in_z = id.z;
    geom.out_x = od.x, geom.out_y = od.y, geom.out_z = od.z;
    geom.kernel = g.kernel, geom.stride = g.stride, geom.dilation = g.dilation, geom.padding = g.padding;
  }
  const RowRanges* ranges = sc.ranges;
  if (wino_groups && sc.groups) {
    group_lines(ranges, map.output().dims(), g.dilation, *sc.groups);
    ranges = sc.groups;
  }
  for_rows(ranges, out.rows, sc.threads, [&](int thread, int64_t begin, int64_t end, bool group) {
    ConvKernelArgs a;
    a.wino_grouped = group;
    DenseConvGeometry tile_geom = geom;
    tile_geom.row0 = begin;
    a.in = in.data;
    a.in_stride = in.stride;
    a.cin = in.channels;
    a.K = K;
    using clock = std::chrono::steady_clock;
    clock::time_point t0;
    if (sc.times) t0 = clock::now();
    if (implied) {
      a.dense = &tile_geom;
    } else if (!map.identity()) {
      a.nbr = map.range(begin, end, sc.table + size_t(thread) * sc.table_per_thread);
    }
    clock::time_point t1;
    if (sc.times) t1 = clock::now();
    a.n_out = end - begin;
    if (map.identity()) a.in = in.data + begin * in.stride;
    a.weights = packed_weights;
    a.weights_bf16 = weights_bf16;
    a.weights_wino = weights_wino;
    a.bias = bias;
    if (residual) {
      a.residual = residual->data + begin * residual->stride;
      a.residual_stride = residual->stride;
    }
    a.out = out.data + begin * out.stride;
    a.out_stride = out.stride;
    a.cout = out.channels;
    a.relu = relu;
    a.scratch = sc.floats + size_t(thread) * sc.floats_per_thread;
    conv_kernel(a);
    if (sc.times) {
      const clock::time_point t2 = clock::now();
      sc.times[thread].build += since(t0, t1);
      sc.times[thread].arith += since(t1, t2);
    }
  }, implied ? dense_call_rows(geom, kOpTileRows, wino_groups) : kOpTileRows);
}

void run_maxpool(const KernelMap& map, ConstFeatureView in, FeatureView out, const OpScratch& sc) {
  const int K = map.volume();
  for_rows(sc.ranges, out.rows, sc.threads, [&](int thread, int64_t begin, int64_t end) {
    using clock = std::chrono::steady_clock;
    clock::time_point t0;
    if (sc.times) t0 = clock::now();
    const int32_t* nbr = map.range(begin, end, sc.table + size_t(thread) * sc.table_per_thread);
    clock::time_point t1;
    if (sc.times) t1 = clock::now();
    for (int64_t o = begin; o < end; ++o) {
      const int32_t* e = nbr + (o - begin) * K;
      float* dst = out.row(o);
      bool any = false;
      for (int k = 0; k < K; ++k) {
        if (e[k] < 0) continue;
        const float* src = in.row(e[k]);
        if (!any) {
          std::memcpy(dst, src, sizeof(float) * size_t(out.channels));
          any = true;
        } else {
          for (int c = 0; c < out.channels; ++c) dst[c] = std::max(dst[c], src[c]);
        }
      }
      if (!any) std::memset(dst, 0, sizeof(float) * size_t(out.channels));
    }
    if (sc.times) {
      sc.times[thread].build += since(t0, t1);
      sc.times[thread].move += since(t1, clock::now());
    }
  });
}

void run_affine(ConstFeatureView in, const float* scale, const float* shift, bool relu, FeatureView out, int threads,
    const RowRanges* ranges) {
  for_rows(ranges, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const float* s = in.row(r);
      float* d = out.row(r);
      for (int c = 0; c < out.channels; ++c) {
        const float v = s[c] * scale[c] + shift[c];
        d[c] = relu ? std::max(v, 0.f) : v;
      }
    }
  });
}

void run_relu(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges) {
  for_rows(ranges, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const float* s = in.row(r);
      float* d = out.row(r);
      for (int c = 0; c < out.channels; ++c) d[c] = std::max(s[c], 0.f);
    }
  });
}

void run_add(ConstFeatureView a, ConstFeatureView b, bool relu, FeatureView out, int threads,
    const RowRanges* ranges) {
  for_rows(ranges, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const float* x = a.row(r);
      const float* y = b.row(r);
      float* d = out.row(r);
      for (int c = 0; c < out.channels; ++c) {
        const float v = x[c] + y[c];
        d[c] = relu ? std::max(v, 0.f) : v;
      }
    }
  });
}

void run_copy(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges) {
  for_rows(ranges, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) std::memcpy(out.row(r), in.row(r), sizeof(float) * size_t(out.channels));
  });
}

void run_softmax(ConstFeatureView in, FeatureView out, int threads,
    const RowRanges* ranges) {
  // Per chunk of rows: the differences to each row's max, then one loop of
  // exponentials (it vectorises), then each row's sum in class order. The
  // chunk lives in a stack buffer, or for a row longer than that buffer in
  // the output row itself (in == out is fine either way: a row is read before
  // it is written).
  const int ch = out.channels;
  if (ch <= 0) return;
  constexpr int64_t kValues = 1024;
  for_rows(ranges, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    float buffer[kValues];
    const int64_t step = std::max<int64_t>(1, kValues / ch);
    for (int64_t r0 = begin; r0 < end; r0 += step) {
      const int64_t r1 = std::min(end, r0 + step);
      float* d = ch > kValues ? out.row(r0) : buffer;
      int64_t k = 0;
      for (int64_t r = r0; r < r1; ++r) {
        const float* s = in.row(r);
        float m = s[0];
        for (int c = 1; c < ch; ++c) m = std::max(m, s[c]);
        for (int c = 0; c < ch; ++c) d[k++] = s[c] - m;
      }
#pragma omp simd
      for (int64_t i = 0; i < k; ++i) d[i] = exp_nonpositive(d[i]);
      k = 0;
      for (int64_t r = r0; r < r1; ++r, k += ch) {
        float* o = out.row(r);
        float sum = 0.f;
        for (int c = 0; c < ch; ++c) sum += d[k + c];
        const float inv = 1.f / sum;
        for (int c = 0; c < ch; ++c) o[c] = d[k + c] * inv;
      }
    }
  });
}

void run_fill(const float* row, FeatureView out, const RowRanges& rows, int threads) {
  if (rows.rows * out.channels < (int64_t(1) << 18)) threads = 1;  // small: not worth a parallel region
  for_rows(&rows, out.rows, threads, [&](int, int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) std::memcpy(out.row(r), row, sizeof(float) * size_t(out.channels));
  });
}

void gather_dense(const float* dense, int channels, const CoordSet& set, FeatureView out, int threads) {
  const int64_t plane = set.dims().count();
  for_tiles(set.size(), threads, [&](int, int64_t begin, int64_t end) {
    if (channels == 1 && set.is_full() && out.stride == 1) {
      std::memcpy(out.row(begin), dense + begin, sizeof(float) * size_t(end - begin));
      return;
    }
    for (int64_t r = begin; r < end; ++r) {
      const int64_t l = set.linear(r);
      float* d = out.row(r);
      for (int c = 0; c < channels; ++c) d[c] = dense[c * plane + l];
    }
  }, 4096);
}

void scatter_dense(ConstFeatureView in, const CoordSet& set, float* dense, float fill, int threads) {
  const int64_t plane = set.dims().count();
  if (!set.is_full()) std::fill(dense, dense + plane * in.channels, fill);
  for_tiles(set.size(), threads, [&](int, int64_t begin, int64_t end) {
    if (set.is_full()) {  // channel by channel: contiguous writes into each plane
      for (int c = 0; c < in.channels; ++c) {
        float* d = dense + c * plane;
        for (int64_t r = begin; r < end; ++r) d[r] = in.row(r)[c];
      }
      return;
    }
    for (int64_t r = begin; r < end; ++r) {
      const int64_t l = set.linear(r);
      const float* s = in.row(r);
      for (int c = 0; c < in.channels; ++c) dense[c * plane + l] = s[c];
    }
  }, 4096);
}

// Voxels voxel(0..n-1) of the dense volume (increasing) get their row's value
// where keep is set and 0 elsewhere: chunks of the list split over the
// threads, each channel's plane written in order. Full sets or dense lookups.
template <class VoxelAt>
static void scatter_kept_voxels(ConstFeatureView in, const CoordSet& set, const uint8_t* keep, int64_t n, VoxelAt voxel,
                                float* dense, int threads) {
  const int64_t plane = set.dims().count();
  for_tiles(n, threads, [&](int, int64_t begin, int64_t end) {
    for (int c = 0; c < in.channels; ++c) {
      float* d = dense + c * plane;
      for (int64_t k = begin; k < end; ++k) {
        const int64_t e = voxel(k);
        const int32_t r = keep[e] ? set.row_of_index(e) : -1;
        d[e] = r >= 0 ? in.data[r * in.stride + c] : 0.f;
      }
    }
  }, 4096);
}

void scatter_dense_kept(ConstFeatureView in, const CoordSet& set, const uint8_t* keep, float* dense, int threads) {
  if (!keep) return scatter_dense(in, set, dense, 0.f, threads);
  const int64_t plane = set.dims().count();
  if (!set.is_full() && !set.dense_lookup()) {  // hashed sets (grids over 2^24 voxels): fill, then the kept rows
    std::fill(dense, dense + plane * in.channels, 0.f);
    for_tiles(set.size(), threads, [&](int, int64_t begin, int64_t end) {
      for (int64_t r = begin; r < end; ++r) {
        const int64_t l = set.linear(r);
        if (!keep[l]) continue;
        const float* s = in.row(r);
        for (int c = 0; c < in.channels; ++c) dense[c * plane + l] = s[c];
      }
    }, 4096);
    return;
  }
  scatter_kept_voxels(in, set, keep, plane, [](int64_t k) { return k; }, dense, threads);
}

void scatter_dense_at(ConstFeatureView in, const CoordSet& set, const uint8_t* keep, const std::vector<int32_t>& voxels,
                      float* dense, int threads) {
  if (!set.is_full() && !set.dense_lookup()) throw Error("scatter_dense_at: the set has no dense lookup");
  scatter_kept_voxels(in, set, keep, int64_t(voxels.size()), [&](int64_t k) { return int64_t(voxels[size_t(k)]); },
                      dense, threads);
}

}  // namespace ssc::engine
