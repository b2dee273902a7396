#include "edt.h"

#include <omp.h>

#include <algorithm>
#include <limits>

#include "ssc/formats/error.h"

namespace ssc::detail {

namespace {

// One line of the lower envelope of parabolas (q - v)^2 + f[v]. f values of
// kEdtFar are absent. Writes min_v (j - v)^2 + f[v], or kEdtFar past `cap`.
// v/zb are scratch of size n and n + 1.
void envelope_line(const uint16_t* f, int n, uint16_t* out, int cap, int* v, double* zb) {
  int k = -1;
  for (int q = 0; q < n; ++q) {
    if (f[q] == kEdtFar) continue;
    const int64_t fq = int64_t(f[q]) + int64_t(q) * q;
    double s = -std::numeric_limits<double>::infinity();
    while (k >= 0) {
      const int p = v[k];
      // Intersection of the parabolas from p and q; exact integers, so equal
      // rationals round to equal doubles and the envelope is exact.
      s = double(fq - (int64_t(f[p]) + int64_t(p) * p)) / double(2 * (q - p));
      if (s <= zb[k]) {
        --k;
        s = -std::numeric_limits<double>::infinity();
        continue;
      }
      break;
    }
    ++k;
    v[k] = q;
    zb[k] = s;
  }
  if (k < 0) {
    std::fill(out, out + n, kEdtFar);
    return;
  }
  zb[k + 1] = std::numeric_limits<double>::infinity();
  int m = 0;
  for (int j = 0; j < n; ++j) {
    while (zb[m + 1] < double(j)) ++m;
    const int64_t d = int64_t(j - v[m]) * (j - v[m]) + f[v[m]];
    out[j] = d > cap ? kEdtFar : static_cast<uint16_t>(d);
  }
}

// The transform for a small cap (1-D limit at most kWindowLimit; the 60
// grid's truncation of 3 voxels gives cap 8, limit 2): a term d^2 + f with
// |d| > limit exceeds the cap, so each pass is the minimum over the window
// |d| <= limit, taken over long runs (vectorised: rows along x, a slice or the
// grid along y and z) instead of scans and envelopes, whose branches cost more
// here. The same values.
constexpr int kWindowLimit = 4;

// out[k - k0] = min over |d| <= limit with 0 <= k + d * step < total of
// src[k + d * step] + d^2 (kEdtFar entries absent), kEdtFar above cap, for k in
// [k0, k1). With step the row length and total a slice's size, that is the
// window along y of every row of the slice; with step a plane and total the
// grid's size, along z. One long run per d (a slice or a share of the grid)
// instead of a call per row. Also built for x86-64-v4 (target_clones:
// integers, the same values).
__attribute__((target_clones("arch=x86-64-v4", "default"))) void window_min_span(const uint16_t* src, int64_t total,
                                                                                 int64_t step, int limit, int cap,
                                                                                 int64_t k0, int64_t k1,
                                                                                 uint16_t* __restrict out) {
  const int64_t len = k1 - k0;
  for (int64_t i = 0; i < len; ++i) out[i] = kEdtFar;
  for (int d = -limit; d <= limit; ++d) {
    const int64_t shift = int64_t(d) * step;
    const int64_t lo = std::max(k0, -shift), hi = std::min(k1, total - shift);
    if (lo >= hi) continue;
    const uint16_t* s = src + (lo + shift);
    uint16_t* o = out + (lo - k0);
    const int add = d * d;
#pragma omp simd
    for (int64_t i = 0; i < hi - lo; ++i) {
      const int v = s[i] == kEdtFar ? int(kEdtFar) : int(s[i]) + add;
      o[i] = uint16_t(v < int(o[i]) ? v : int(o[i]));
    }
  }
#pragma omp simd
  for (int64_t i = 0; i < len; ++i) out[i] = int(out[i]) > cap ? kEdtFar : out[i];
}

// Along x, d^2 to the nearest mask voxel within the window, for rows [r0, r1)
// of length X (mask m and output o: the whole grid's): one long run per d over
// the rows together, where a window near a row's end reads the next or
// previous row's voxels, then those voxels (the first and last `limit` of each
// row, every voxel of a row shorter than 2 * limit) again within the row's
// bounds. Without a call and 2 * limit + 1 short loops per row.
__attribute__((target_clones("arch=x86-64-v4", "default"))) void window_rows_x(const uint8_t* __restrict m, int64_t N,
                                                                               int X, int limit, int64_t r0, int64_t r1,
                                                                               uint16_t* __restrict o) {
  const int64_t k0 = r0 * X, k1 = r1 * X;
  for (int64_t i = k0; i < k1; ++i) o[i] = kEdtFar;
  for (int d = -limit; d <= limit; ++d) {
    const int64_t lo = std::max<int64_t>(k0, -d), hi = std::min<int64_t>(k1, N - d);
    const uint16_t dd = uint16_t(d * d);
#pragma omp simd
    for (int64_t i = lo; i < hi; ++i) o[i] = m[i + d] && dd < o[i] ? dd : o[i];
  }
  const int head = std::min(limit, X), tail = std::max(head, X - limit);
  for (int64_t r = r0; r < r1; ++r) {
    const uint8_t* mr = m + r * X;
    uint16_t* orow = o + r * X;
    const auto exact = [&](int x) {
      uint16_t best = kEdtFar;
      for (int d = -limit; d <= limit; ++d)
        if (x + d >= 0 && x + d < X && mr[x + d] && uint16_t(d * d) < best) best = uint16_t(d * d);
      orow[x] = best;
    };
    for (int x = 0; x < head; ++x) exact(x);
    for (int x = tail; x < X; ++x) exact(x);
  }
}

void windowed_edt(const std::vector<uint8_t>& mask, GridDims dims, int limit, int cap, std::vector<uint16_t>& g) {
  const int X = dims.x, Y = dims.y, Z = dims.z;
  const int64_t plane = int64_t(X) * Y, N = plane * Z;
  // Along x, each thread's rows as one run (mask -> g); along y, a z slice per iteration (g ->
  // tmp); along z, the grid in one static share per thread (tmp -> g). Each
  // pass reads what the one before wrote, across the threads' shares: the
  // barrier after the x pass and the implicit one at the end of the omp for loop (no nowait).
  thread_local std::vector<uint16_t> tmp_storage;
  std::vector<uint16_t>& tmp = tmp_storage;
  detail::reserve_huge(tmp, g.size());
  tmp.resize(g.size());  // every element is written by the y pass
#pragma omp parallel
  {
    const int nt = omp_get_num_threads(), t = omp_get_thread_num();
    const int64_t rows = int64_t(Y) * Z;
    window_rows_x(mask.data(), N, X, limit, rows * t / nt, rows * (t + 1) / nt, g.data());
#pragma omp barrier
#pragma omp for schedule(static)
    for (int64_t z = 0; z < Z; ++z)
      window_min_span(g.data() + z * plane, plane, X, limit, cap, 0, plane, tmp.data() + z * plane);
    const int64_t k0 = N * t / nt, k1 = N * (t + 1) / nt;
    window_min_span(tmp.data(), N, plane, limit, cap, k0, k1, g.data() + k0);
  }
}

}  // namespace

std::vector<uint16_t> squared_edt(const std::vector<uint8_t>& mask, GridDims dims, int cap) {
  std::vector<uint16_t> g;
  squared_edt(mask, dims, cap, g);
  return g;
}

void squared_edt(const std::vector<uint8_t>& mask, GridDims dims, int cap, std::vector<uint16_t>& g) {
  if (cap < 0 || cap >= kEdtFar) throw Error("squared_edt: cap out of range");
  const int X = dims.x, Y = dims.y, Z = dims.z;
  const int64_t N = dims.count();
  if (mask.size() != size_t(N)) throw Error("squared_edt: mask size does not match the grid");
  detail::reserve_huge(g, static_cast<size_t>(N));
  g.resize(static_cast<size_t>(N));  // every element is written by pass 1
  // Pass 1 along x: distance to the nearest mask voxel in the row, by two scans.
  int limit = 0;  // largest 1-D distance whose square is <= cap
  while (int64_t(limit + 1) * (limit + 1) <= cap) ++limit;
  if (limit <= kWindowLimit) {
    windowed_edt(mask, dims, limit, cap, g);
    return;
  }
#pragma omp parallel for schedule(static)
  for (int64_t row = 0; row < int64_t(Y) * Z; ++row) {
    const uint8_t* m = mask.data() + row * X;
    uint16_t* o = g.data() + row * X;
    int last = -1000000;
    for (int x = 0; x < X; ++x) {
      if (m[x]) last = x;
      o[x] = static_cast<uint16_t>(std::min(x - last, limit + 1));
    }
    last = 1000000;
    for (int x = X - 1; x >= 0; --x) {
      if (m[x]) last = x;
      const int d = std::min<int>(o[x], std::min(last - x, limit + 1));
      o[x] = d > limit ? kEdtFar : static_cast<uint16_t>(d * d);
    }
  }
  // Pass 2 along y, one z slice per iteration.
  const int maxn = std::max(Y, Z);
#pragma omp parallel
  {
    std::vector<uint16_t> col(static_cast<size_t>(maxn)), res(static_cast<size_t>(maxn));
    std::vector<int> v(static_cast<size_t>(maxn));
    std::vector<double> zb(static_cast<size_t>(maxn) + 1);
#pragma omp for schedule(static)
    for (int z = 0; z < Z; ++z) {
      uint16_t* slice = g.data() + int64_t(z) * X * Y;
      for (int x = 0; x < X; ++x) {
        bool any = false;
        for (int y = 0; y < Y; ++y) {
          col[size_t(y)] = slice[int64_t(y) * X + x];
          any |= col[size_t(y)] != kEdtFar;
        }
        if (!any) continue;  // the column stays far
        envelope_line(col.data(), Y, res.data(), cap, v.data(), zb.data());
        for (int y = 0; y < Y; ++y) slice[int64_t(y) * X + x] = res[size_t(y)];
      }
    }
  }
  // Pass 3 along z, one y row per iteration; columns gathered in tiles of x
  // so that each read touches whole cache lines.
  constexpr int kTile = 32;
#pragma omp parallel
  {
    std::vector<uint16_t> tile(static_cast<size_t>(Z) * kTile), res(static_cast<size_t>(Z));
    std::vector<uint16_t> col(static_cast<size_t>(Z));
    std::vector<int> v(static_cast<size_t>(Z));
    std::vector<double> zb(static_cast<size_t>(Z) + 1);
#pragma omp for schedule(static)
    for (int y = 0; y < Y; ++y) {
      for (int x0 = 0; x0 < X; x0 += kTile) {
        const int w = std::min(kTile, X - x0);
        for (int z = 0; z < Z; ++z) {
          const uint16_t* src = g.data() + (int64_t(z) * Y + y) * X + x0;
          std::copy(src, src + w, tile.data() + size_t(z) * kTile);
        }
        for (int i = 0; i < w; ++i) {
          bool any = false;
          for (int z = 0; z < Z; ++z) {
            col[size_t(z)] = tile[size_t(z) * kTile + size_t(i)];
            any |= col[size_t(z)] != kEdtFar;
          }
          if (!any) continue;
          envelope_line(col.data(), Z, res.data(), cap, v.data(), zb.data());
          for (int z = 0; z < Z; ++z) tile[size_t(z) * kTile + size_t(i)] = res[size_t(z)];
        }
        for (int z = 0; z < Z; ++z) {
          uint16_t* dst = g.data() + (int64_t(z) * Y + y) * X + x0;
          std::copy(tile.data() + size_t(z) * kTile, tile.data() + size_t(z) * kTile + w, dst);
        }
      }
    }
  }
}

}  // namespace ssc::detail
