#include "tensor/kernel_map.h"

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

KernelMap::KernelMap(CoordSetPtr in, CoordSetPtr out, MapGeometry g, int64_t store_limit_bytes)
    : in_(std::move(in)), out_(std::move(out)), g_(g) {
  if (g_.kernel < 1 || g_.stride < 1 || g_.dilation < 1 || g_.padding < 0)
    throw Error("kernel map: invalid geometry (kernel " + std::to_string(g_.kernel) + ", stride " +
                std::to_string(g_.stride) + ", dilation " + std::to_string(g_.dilation) + ")");
  identity_ = g_.volume() == 1 && g_.stride == 1 && g_.padding == 0 && in_->same_voxels(*out_);
  const bool both_full = in_->is_full() && out_->is_full();
  const int64_t bytes = rows() * volume() * int64_t(sizeof(int32_t));
  if (!both_full && !identity_ && bytes <= store_limit_bytes && rows() > 0) {
    table_.resize(size_t(rows() * volume()));
    fill(0, rows(), table_.data());
  }
}

void KernelMap::fill(int64_t begin, int64_t end, int32_t* dst) const {
  const int ks = g_.kernel, K = volume();
  const int s = g_.stride, d = g_.dilation, p = g_.padding;
  const GridDims idims = in_->dims();
  // Per axis: the input coordinate for each kernel tap, or -1 when it falls
  // outside the grid (or, transposed, between input voxels).
  auto tap = [&](int32_t o, int k, int extent) -> int32_t {
    if (!g_.transposed) {
      const int32_t i = o * s - p + k * d;
      return (i >= 0 && i < extent) ? i : -1;
    }
    const int32_t num = o + p - k * d;
    if (num < 0 || num % s != 0) return -1;
    const int32_t i = num / s;
    return i < extent ? i : -1;
  };
  int32_t tx[8], ty[8], tz[8];
  std::vector<int32_t> vx(static_cast<size_t>(ks)), vy(static_cast<size_t>(ks)), vz(static_cast<size_t>(ks));
  int32_t* px = ks <= 8 ? tx : vx.data();
  int32_t* py = ks <= 8 ? ty : vy.data();
  int32_t* pz = ks <= 8 ? tz : vz.data();
  for (int64_t o = begin; o < end; ++o) {
    const Coord c = out_->coord(o);
    for (int k = 0; k < ks; ++k) {
      px[k] = tap(c.x, k, idims.x);
      py[k] = tap(c.y, k, idims.y);
      pz[k] = tap(c.z, k, idims.z);
    }
    int32_t* row = dst + (o - begin) * K;
    int idx = 0;
    for (int kz = 0; kz < ks; ++kz)
      for (int ky = 0; ky < ks; ++ky)
        for (int kx = 0; kx < ks; ++kx, ++idx) {
          if (pz[kz] < 0 || py[ky] < 0 || px[kx] < 0) {
            row[idx] = -1;
          } else if (in_->is_full()) {
            row[idx] = int32_t((int64_t(pz[kz]) * idims.y + py[ky]) * idims.x + px[kx]);
          } else {
            row[idx] = in_->find(px[kx], py[ky], pz[kz]);
          }
        }
  }
}

KernelMapPtr KernelMapCache::get(const CoordSetPtr& in, const CoordSetPtr& out, const MapGeometry& g) {
  const auto key = std::tuple(in->id(), out->id(), g.key());
  {
    std::lock_guard lock(mutex_);
    auto it = maps_.find(key);
    if (it != maps_.end()) return it->second;
  }
  auto map = std::make_shared<const KernelMap>(in, out, g);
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
