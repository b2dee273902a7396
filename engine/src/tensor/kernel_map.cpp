#include "tensor/kernel_map.h"

#include <algorithm>
#include <string>

#include "ssc/formats/error.h"

namespace ssc::engine {

int64_t map_output_extent(int64_t in, const MapGeometry& g) {
  if (g.transposed) return (in - 1) * g.stride - 2 * g.padding + int64_t(g.dilation) * (g.kernel - 1) + 1;
  const int64_t span = in + 2 * g.padding - int64_t(g.dilation) * (g.kernel - 1) - 1;
  if (span < 0) return 0;
  return span / g.stride + 1;
}

GridDims map_output_dims(GridDims in, const MapGeometry& g) {
  return GridDims{int(map_output_extent(in.x, g)), int(map_output_extent(in.y, g)), int(map_output_extent(in.z, g))};
}

KernelMap::KernelMap(CoordSetPtr in, CoordSetPtr out, MapGeometry g, int64_t store_limit_bytes, int threads)
    : in_(std::move(in)), out_(std::move(out)), g_(g) {
  if (g_.kernel < 1 || g_.stride < 1 || g_.dilation < 1 || g_.padding < 0)
    throw Error("kernel map: invalid geometry (kernel " + std::to_string(g_.kernel) + ", stride " +
                std::to_string(g_.stride) + ", dilation " + std::to_string(g_.dilation) + ")");
  identity_ = g_.volume() == 1 && g_.stride == 1 && g_.padding == 0 && in_->same_voxels(*out_);
  // Per axis and output coordinate, the input coordinate of each tap or -1
  // (outside the grid, or, transposed, between input voxels): fill() combines
  // three of these instead of evaluating the geometry per entry.
  const GridDims od = out_->dims(), id = in_->dims();
  const int oext[3] = {od.x, od.y, od.z}, iext[3] = {id.x, id.y, id.z};
  for (int a = 0; a < 3; ++a) {
    taps_[a].resize(size_t(oext[a]) * size_t(g_.kernel));
    for (int o = 0; o < oext[a]; ++o)
      for (int k = 0; k < g_.kernel; ++k) {
        int32_t i = -1;
        if (!g_.transposed) {
          const int32_t v = o * g_.stride - g_.padding + k * g_.dilation;
          if (v >= 0 && v < iext[a]) i = v;
        } else {
          const int32_t num = o + g_.padding - k * g_.dilation;
          if (num >= 0 && num % g_.stride == 0 && num / g_.stride < iext[a]) i = num / g_.stride;
        }
        taps_[a][size_t(o) * size_t(g_.kernel) + size_t(k)] = i;
      }
  }
  // Forward maps into a full or densely indexed input: the linear offset of
  // each tap from the row's first tap, for interior rows.
  if (!g_.transposed && (in_->is_full() || in_->dense_lookup())) {
    delta_.resize(size_t(volume()));
    const int ks = g_.kernel, d = g_.dilation;
    for (int kz = 0; kz < ks; ++kz)
      for (int ky = 0; ky < ks; ++ky)
        for (int kx = 0; kx < ks; ++kx)
          delta_[size_t((kz * ks + ky) * ks + kx)] = int32_t((int64_t(kz * d) * id.y + ky * d) * id.x + kx * d);
  }
  const bool both_full = in_->is_full() && out_->is_full();
  const int64_t bytes = rows() * volume() * int64_t(sizeof(int32_t));
  if (!both_full && !identity_ && bytes <= store_limit_bytes && rows() > 0) {
    table_.resize(size_t(rows() * volume()));
    const int64_t chunk = 1024, chunks = (rows() + chunk - 1) / chunk;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1 && chunks > 1)
    for (int64_t c = 0; c < chunks; ++c)
      fill(c * chunk, std::min(rows(), (c + 1) * chunk), table_.data() + c * chunk * volume());
  }
}

void KernelMap::fill(int64_t begin, int64_t end, int32_t* dst) const {
  const int ks = g_.kernel, K = volume();
  const GridDims idims = in_->dims(), odims = out_->dims();
  const bool in_full = in_->is_full();
  const int32_t* const ax = taps_[0].data();
  const int32_t* const ay = taps_[1].data();
  const int32_t* const az = taps_[2].data();
  // Output coordinates walk forward by one voxel per row when the output set
  // is full, so only the first row needs a division.
  Coord c{};
  if (out_->is_full() && begin < end) c = out_->coord(begin);
  for (int64_t o = begin; o < end; ++o) {
    if (!out_->is_full()) c = out_->coord(o);
    const int32_t* px = ax + size_t(c.x) * size_t(ks);
    const int32_t* py = ay + size_t(c.y) * size_t(ks);
    const int32_t* pz = az + size_t(c.z) * size_t(ks);
    int32_t* row = dst + (o - begin) * K;
    // Interior rows of a forward map (every tap inside the grid; taps grow
    // with k, so the first and last decide): input voxel = base + delta[k].
    if (!delta_.empty() && px[0] >= 0 && px[ks - 1] >= 0 && py[0] >= 0 && py[ks - 1] >= 0 && pz[0] >= 0 &&
        pz[ks - 1] >= 0) {
      const int32_t base = int32_t((int64_t(pz[0]) * idims.y + py[0]) * idims.x + px[0]);
      if (in_full) {
        for (int k = 0; k < K; ++k) row[k] = base + delta_[size_t(k)];
      } else {
        for (int k = 0; k < K; ++k) row[k] = in_->row_of_index(base + delta_[size_t(k)]);
      }
    } else {
      for (int kz = 0; kz < ks; ++kz) {
        for (int ky = 0; ky < ks; ++ky) {
          int32_t* e = row + (kz * ks + ky) * ks;
          if (pz[kz] < 0 || py[ky] < 0) {
            for (int kx = 0; kx < ks; ++kx) e[kx] = -1;
            continue;
          }
          const int64_t base = (int64_t(pz[kz]) * idims.y + py[ky]) * idims.x;
          if (in_full) {
            for (int kx = 0; kx < ks; ++kx) e[kx] = px[kx] < 0 ? -1 : int32_t(base + px[kx]);
          } else {
            for (int kx = 0; kx < ks; ++kx) e[kx] = px[kx] < 0 ? -1 : in_->find_in_grid(base + px[kx], px[kx], py[ky], pz[kz]);
          }
        }
      }
    }
    if (out_->is_full() && ++c.x == odims.x) {
      c.x = 0;
      if (++c.y == odims.y) {
        c.y = 0;
        ++c.z;
      }
    }
  }
}

int64_t KernelMap::present_entries() const {
  if (identity_) return rows();
  if (in_->is_full() && out_->is_full()) {
    int64_t n = 1;
    for (const auto& axis : taps_) n *= std::count_if(axis.begin(), axis.end(), [](int32_t i) { return i >= 0; });
    return n;
  }
  const int K = volume();
  int64_t n = 0;
  if (!table_.empty()) {
    for (int32_t e : table_) n += e >= 0;
    return n;
  }
  const int64_t chunk = 256;
  std::vector<int32_t> buf(size_t(chunk * K));
  for (int64_t b = 0; b < rows(); b += chunk) {
    const int64_t e = std::min(rows(), b + chunk);
    fill(b, e, buf.data());
    for (int64_t i = 0; i < (e - b) * K; ++i) n += buf[size_t(i)] >= 0;
  }
  return n;
}

KernelMapPtr KernelMapCache::get(const CoordSetPtr& in, const CoordSetPtr& out, const MapGeometry& g, int threads) {
  const auto key = std::tuple(in->id(), out->id(), g.key());
  {
    std::lock_guard lock(mutex_);
    auto it = maps_.find(key);
    if (it != maps_.end()) return it->second;
  }
  auto map = std::make_shared<const KernelMap>(in, out, g, KernelMap::kDefaultStoreLimitBytes, threads);
  std::lock_guard lock(mutex_);
  auto [it, inserted] = maps_.emplace(key, map);
  if (inserted) ++builds_;
  return it->second;
}

size_t KernelMapCache::size() const {
  std::lock_guard lock(mutex_);
  return maps_.size();
}

}  // namespace ssc::engine
