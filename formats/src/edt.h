// Exact squared Euclidean distance transform on a voxel grid (internal).
#pragma once
#include <cstdint>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc::detail {

inline constexpr uint16_t kEdtFar = 0xFFFF;

// For every voxel the squared distance (in voxels) to the nearest voxel with
// mask != 0, when that is <= cap; kEdtFar otherwise (also when the mask is
// empty). cap must be < 65535. Separable Felzenszwalb-Huttenlocher lower
// envelopes along x, then y, then z: exact, O(N), OpenMP over lines with a
// static split, so the result does not depend on the thread count.
std::vector<uint16_t> squared_edt(const std::vector<uint8_t>& mask, GridDims dims, int cap);
// The same into `out`, reusing its storage.
void squared_edt(const std::vector<uint8_t>& mask, GridDims dims, int cap, std::vector<uint16_t>& out);

}  // namespace ssc::detail
