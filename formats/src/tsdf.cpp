// F-TSDF exactly as SSCNet's ComputeTSDF (depth2Grid + SquaredDistanceTransform)
// and tsdfTransform compute it: float32 arithmetic in the same order, with the
// +-12 cube search replaced by an exact distance transform (same numbers).
#include "ssc/formats/tsdf.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>
#include <string>

#include "edt.h"
#include "ssc/formats/error.h"

namespace ssc {

namespace {

// roundf (halves away from zero) without a libm call; exact for every float:
// v - trunc(v) is exact, and |v| >= 2^23 is already an integer.
// Branch-free so that the row loop vectorises.
__attribute__((optimize("no-trapping-math", "fp-contract=off"), always_inline)) inline float round_half_away(float v) {
  const bool small = __builtin_fabsf(v) < 8388608.0f;  // else an integer, inf or NaN: stays
  const float vv = small ? v : 0.0f;
  // truncf, not an int round trip: the same value (up to the sign of a zero,
  // which no caller distinguishes) and, from SSE4.1 on, one vector instruction.
  const float t = __builtin_truncf(vv);
  const float frac = vv - t;
  // Every operation unconditional, selects only (lets GCC vectorise under -ftrapping-math).
  const float up = t + 1.0f, down = t - 1.0f;
  float r = frac >= 0.5f ? up : t;
  r = frac <= -0.5f ? down : r;
  return small ? r : v;
}

// The pixel each voxel of a row sees (-1 when behind the camera or outside the
// image) and its camera z. The same IEEE operations per lane as SSCNet's
// scalar code: no reassociation and no contraction. no-trapping-math only lets
// GCC evaluate both sides of the selects, which changes no value; with it the
// loop vectorises (16 lanes on x86-64-v4, 8 on v3, 4 on v2; the baseline clone,
// without SSE4.1's round instruction, runs scalar). fp-contract=off: no FMA
// under any -march.
__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "arch=x86-64-v2", "default"),
               optimize("no-trapping-math", "fp-contract=off"))) void
project_row(
    int X, const float* __restrict bx, float a0, float a1, float a2, float e0, float e1, float e2, float p4, float p5,
    float p6, float fx, float fy, float cx, float cy, int W, int H, int32_t* __restrict pix_out,
    float* __restrict cz_out) {
  const float wf = float(W), hf = float(H), wl = wf - 1.0f, hl = hf - 1.0f;
#pragma omp simd
  for (int x = 0; x < X; ++x) {
    const float b1 = bx[x];
    const float c0 = (a0 + p4 * b1) + e0;
    const float c1 = (a1 + p5 * b1) + e1;
    const float c2 = (a2 + p6 * b1) + e2;
    const float rx = round_half_away(fx * (c0 / c2) + cx);
    const float ry = round_half_away(fy * (c1 / c2) + cy);
    // Bitwise ands and clamped conversions keep the loop branch-free.
    const int32_t valid =
        int32_t(c2 > 0.0f) & int32_t(rx >= 0.0f) & int32_t(rx < wf) & int32_t(ry >= 0.0f) & int32_t(ry < hf);
    float sx = rx < wl ? rx : wl, sy = ry < hl ? ry : hl;
    sx = sx > 0.0f ? sx : 0.0f;  // NaN -> 0
    sy = sy > 0.0f ? sy : 0.0f;
    const int32_t p = static_cast<int32_t>(sy) * W + static_cast<int32_t>(sx);
    pix_out[x] = valid ? p : -1;
    cz_out[x] = c2;
  }
}

// depth2Grid for one pixel row: the linear index of the voxel holding each
// pixel's back-projected point, or -1 outside the grid. The same IEEE float
// operations per lane as SSCNet's scalar loop (no reassociation, no
// contraction; see project_row), so the same voxels; also built for
// x86-64-v4 (AVX-512), chosen at load time (target_clones): the same values.
// Returns whether every depth of the row is finite and not negative (checked
// in the same pass: a separate one over the depths cost 4-5% of the F-TSDF).
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math", "fp-contract=off"))) bool
backproject_row(
    int W, int py, const float* __restrict d, float fx, float fy, float cx, float cy, const float* P,
    const float* origin, float unit, GridDims dims, int32_t* __restrict out) {
  const float vy = float(py) - cy;
  const float p0 = P[0], p1 = P[1], p2 = P[2], p3 = P[3], p4 = P[4], p5 = P[5], p6 = P[6], p7 = P[7], p8 = P[8],
              p9 = P[9], p10 = P[10], p11 = P[11];
  const float o0 = origin[0], o1 = origin[1], o2 = origin[2];
  const float X = float(dims.x), Y = float(dims.y), Z = float(dims.z);
  const int32_t dx = dims.x, dy = dims.y;
  int32_t bad = 0;
#pragma omp simd reduction(| : bad)
  for (int px = 0; px < W; ++px) {
    const float dd = d[px];
    bad |= int32_t(!(dd >= 0.0f)) | int32_t(!(dd <= 3.402823466e38f));  // NaN, negative, inf
    const float c0 = (float(px) - cx) * dd / fx;
    const float c1 = vy * dd / fy;
    const float c2 = dd;
    float b0 = p0 * c0 + p1 * c1 + p2 * c2;
    float b1 = p4 * c0 + p5 * c1 + p6 * c2;
    float b2 = p8 * c0 + p9 * c1 + p10 * c2;
    b0 = b0 + p3;
    b1 = b1 + p7;
    b2 = b2 + p11;
    // SSCNet floors these and range-checks the floors; floor(q) >= 0 <=> q >= 0,
    // floor(q) < n <=> q < n for an integer n, and for q >= 0 the floor is the
    // int conversion: the same voxels without a floor.
    const float qz = (b0 - o0) / unit;
    const float qx = (b1 - o1) / unit;
    const float qy = (b2 - o2) / unit;
    const int32_t in = int32_t(qx >= 0.0f) & int32_t(qx < X) & int32_t(qy >= 0.0f) & int32_t(qy < Y) &
                       int32_t(qz >= 0.0f) & int32_t(qz < Z);
    const int32_t ix = in ? static_cast<int32_t>(qx) : 0, iy = in ? static_cast<int32_t>(qy) : 0,
                  iz = in ? static_cast<int32_t>(qz) : 0;
    const int32_t idx = (iz * dy + iy) * dx + ix;
    out[px] = in ? idx : -1;
  }
  return bad == 0;
}

// The F-TSDF of n consecutive voxels (a plane's rows) from the pixel each
// voxel sees (project_row), the surface marks and the squared distances:
// SSCNet's per-voxel rule, then tsdfTransform into `flipped` when given. The
// same IEEE operations per voxel as SSCNet's scalar code, both sides of every
// select computed so that the loop vectorises (no-trapping-math; the file is
// built with -fno-math-errno, so sqrtf needs no libm call); also built for
// x86-64-v4 (target_clones).
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math", "fp-contract=off"))) void
tsdf_row(int n, const uint8_t* __restrict surface, const int32_t* __restrict pix, const float* __restrict czs,
         const uint16_t* __restrict d2, const float* __restrict dm, float min_depth, float max_depth, float untouched,
         float search_region, bool clamp, float* __restrict out, float* __restrict flipped) {
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    const int32_t p = pix[i];
    const float pd = dm[p >= 0 ? p : 0];
    // A voxel that sees no pixel, or a depth outside [min, max] (incl.
    // missing), stays untouched.
    const bool seen = p >= 0 && pd >= min_depth && pd <= max_depth;
    const float diff = pd - czs[i];
    const float ad = __builtin_fabsf(diff);
    // SSCNet compares the float difference with the double 0.0001.
    const float sign = double(ad) < 0.0001 ? 1.0f : diff / ad;
    // sqrtf of the integer squared distance / T, as SSCNet's cube search;
    // only distances below the truncation are kept.
    const uint16_t dd = d2[i];
    const float t = __builtin_sqrtf(float(dd)) / search_region;
    const float near = dd != detail::kEdtFar && t < 1.0f ? t * sign : sign;
    out[i] = surface[i] ? 0.0f : seen ? near : untouched;
  }
  if (!flipped) return;
  for (int i = 0; i < n; ++i) {
    // tsdfTransform: sign 1 near zero, else v/|v|; double max(0.001, 1.0 - |v|).
    const float v = out[i], av = __builtin_fabsf(v);
    const float s = double(av) < 0.001 ? 1.0f : v / av;
    const double m = 1.0 - double(av);
    const double mag = clamp ? (0.001 < m ? m : 0.001) : m;
    flipped[i] = static_cast<float>(double(s) * mag);
  }
}

void check_options(const TsdfOptions& o) {
  const GridDims d = o.dims;
  if (d.x < 1 || d.y < 1 || d.z < 1 || d.x > 2048 || d.y > 2048 || d.z > 2048 || d.count() > (int64_t(1) << 31))
    throw Error("tsdf: grid " + dims_text(d) +
                " is out of range (each side 1..2048, at most 2^31 voxels)");
  if (!std::isfinite(o.voxel_size) || !(o.voxel_size > 0.0f) || o.voxel_size > 10.0f)
    throw Error("tsdf: voxel size must be in (0, 10] metres");
  if (o.truncation_voxels < 1 || o.truncation_voxels > 255)
    throw Error("tsdf: truncation must be 1..255 voxels, got " + std::to_string(o.truncation_voxels));
  if (!std::isfinite(o.min_depth) || !std::isfinite(o.max_depth) || !(o.min_depth <= o.max_depth))
    throw Error("tsdf: depth range must be finite with min <= max");
}

}  // namespace

TsdfResult compute_tsdf(const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                        const std::array<float, 3>& origin, const TsdfOptions& options) {
  TsdfResult result;
  compute_tsdf_into(result, depth, intrinsics, pose, origin, options);
  return result;
}

// Exactness needs the float operations unfused: the build is baseline x86-64
// (no FMA). A build with -march=... that has FMA must add -ffp-contract=off.
void compute_tsdf_into(TsdfResult& result, const DepthImage& depth, const Intrinsics& intrinsics, const Pose& pose,
                       const std::array<float, 3>& origin, const TsdfOptions& options) {
  check_options(options);
  check_pose("tsdf", pose);
  for (float o : origin)
    if (!std::isfinite(o)) throw Error("tsdf: voxel origin holds a NaN or infinite value");
  const int W = depth.width, H = depth.height;
  if (W < 1 || H < 1 || depth.metres.size() != size_t(W) * size_t(H))
    throw Error("tsdf: depth image size does not match its pixel count");
  if ((intrinsics.width != 0 && intrinsics.width != W) || (intrinsics.height != 0 && intrinsics.height != H))
    throw Error("tsdf: depth image is " + std::to_string(W) + "x" + std::to_string(H) + " but the intrinsics are for " +
                std::to_string(intrinsics.width) + "x" + std::to_string(intrinsics.height));
  if (!(intrinsics.fx > 0) || !(intrinsics.fy > 0) || !std::isfinite(intrinsics.cx) || !std::isfinite(intrinsics.cy) ||
      !std::isfinite(intrinsics.fx) || !std::isfinite(intrinsics.fy))
    throw Error("tsdf: intrinsics must be finite with positive focal lengths");

  const GridDims dims = options.dims;
  const int X = dims.x, Y = dims.y, Z = dims.z;
  const float unit = options.voxel_size;
  const float fx = intrinsics.fx, fy = intrinsics.fy, cx = intrinsics.cx, cy = intrinsics.cy;
  const float* P = pose.data();
  const float* dm = depth.metres.data();

  // depth2Grid: every pixel (no depth filter; a zero-depth pixel lands on the
  // camera centre) marks the voxel holding its back-projected point.
  // Scratch reused across calls on the same thread: fresh pages cost more
  // than the computation (first-touch page faults).
  // (Plain references, so that the OpenMP threads below use this thread's buffers.)
  thread_local std::vector<uint8_t> surface_storage;
  std::vector<uint8_t>& surface = surface_storage;
  // Kept all-zero between calls: only the voxels marked here are cleared at
  // the end (a full 8 MB clear per frame costs more than the marking).
  thread_local std::vector<int32_t> marked_storage;
  std::vector<int32_t>& marked = marked_storage;
  if (surface.size() != static_cast<size_t>(dims.count())) {
    detail::reserve_huge(surface, static_cast<size_t>(dims.count()));
    surface.assign(static_cast<size_t>(dims.count()), 0);
  }
  marked.clear();
  // A grid smaller than a few bytes per pixel (the 60 grid: 130 KB against
  // 307,200 pixels) is cleared whole, which is faster than visiting the marks,
  // and keeps no list of them (no 1.2 MB per-pixel buffer to write and, on a
  // first call, fault in). On a larger grid the per-pixel voxels double as
  // the list of marks to clear.
  const bool by_list = surface.size() > 4 * size_t(W) * size_t(H);
  if (by_list) {
    detail::reserve_huge(marked, size_t(W) * size_t(H));
    marked.resize(size_t(W) * size_t(H));
  }
  struct Clear {  // also on an exception
    std::vector<uint8_t>& s;
    std::vector<int32_t>& m;
    ~Clear() {
      if (m.empty()) {
        std::memset(s.data(), 0, s.size());
      } else {
        for (int32_t i : m)
          if (i >= 0) s[size_t(i)] = 0;
      }
      m.clear();
    }
  } clear_at_exit{surface, marked};
  // The voxel of every pixel (or -1), rows in parallel (static split), each
  // row marked as soon as it is known. Only ones are stored (relaxed atomic
  // byte stores), so the order of the marks does not matter. Each row is
  // checked for NaN, inf and negative depths on the way (a bad row's marks
  // are cleared with the others when the error is thrown).
  uint8_t* surf = surface.data();
  int bad_rows = 0;
#pragma omp parallel
  {
    std::vector<int32_t> row_voxels(by_list ? 0 : size_t(W));
#pragma omp for schedule(static) reduction(+ : bad_rows)
    for (int py = 0; py < H; ++py) {
      int32_t* vox = by_list ? marked.data() + size_t(py) * size_t(W) : row_voxels.data();
      bad_rows += !backproject_row(W, py, dm + size_t(py) * size_t(W), fx, fy, cx, cy, P, origin.data(), unit, dims, vox);
      for (int px = 0; px < W; ++px)
        if (vox[px] >= 0) __atomic_store_n(&surf[size_t(vox[px])], uint8_t(1), __ATOMIC_RELAXED);
    }
  }
  if (bad_rows > 0) throw Error("tsdf: depth holds NaN, inf or a negative value");

  const int T = options.truncation_voxels;
  thread_local std::vector<uint16_t> d2_storage;
  std::vector<uint16_t>& d2 = d2_storage;
  detail::squared_edt(surface, dims, T * T - 1, d2);

  const float untouched = options.variant == TsdfVariant::edgenet ? 0.0f : 1.0f;
  // Every voxel is written below, so existing storage of the right size is reused as is.
  const size_t n = static_cast<size_t>(dims.count());
  result.unflipped.dims = dims;
  detail::reserve_huge(result.unflipped.data, n);
  result.unflipped.data.resize(n);
  result.tsdf.dims = dims;
  if (options.flip) detail::reserve_huge(result.tsdf.data, n), result.tsdf.data.resize(n);
  float* out = result.unflipped.data.data();
  float* flipped = options.flip ? result.tsdf.data.data() : nullptr;
  const float search_region = float(T);
  const float min_depth = options.min_depth, max_depth = options.max_depth;
  const bool clamp = options.clamp;

  // b1 = x * unit + origin[1] - t[1] depends on x alone.
  std::vector<float> b1x(static_cast<size_t>(X));
  for (int x = 0; x < X; ++x) b1x[size_t(x)] = (float(x) * unit + origin[1]) - P[7];

  // A plane's rows are projected one by one, then its voxels go through
  // tsdf_row in one call (X * Y contiguous voxels: long vector loops, where a
  // 60-voxel row spent much of its call in the loop's head and tail).
#pragma omp parallel
  {
    const size_t plane = size_t(X) * size_t(Y);
    std::vector<float> czs(plane);
    std::vector<int32_t> pix(plane);
#pragma omp for schedule(static)
    for (int z = 0; z < Z; ++z) {
      // Voxel min corner in world coordinates (grid x, y, z = world Y, Z, X),
      // then into the camera: the same float operations in the same order as
      // SSCNet, with the terms that do not depend on x hoisted out of the row.
      const float b0 = (float(z) * unit + origin[0]) - P[3];
      const float a0 = P[0] * b0, a1 = P[1] * b0, a2 = P[2] * b0;
      for (int y = 0; y < Y; ++y) {
        const float b2 = (float(y) * unit + origin[2]) - P[11];
        const float e0 = P[8] * b2, e1 = P[9] * b2, e2 = P[10] * b2;
        project_row(X, b1x.data(), a0, a1, a2, e0, e1, e2, P[4], P[5], P[6], fx, fy, cx, cy, W, H,
                    pix.data() + size_t(y) * size_t(X), czs.data() + size_t(y) * size_t(X));
      }
      const size_t first = size_t(dims.index(0, 0, z));
      tsdf_row(int(plane), surface.data() + first, pix.data(), czs.data(), d2.data() + first, dm, min_depth, max_depth,
               untouched, search_region, clamp, out + first, flipped ? flipped + first : nullptr);
    }
  }
  if (!options.flip) result.tsdf.data = result.unflipped.data;
}

}  // namespace ssc

namespace ssc {

TsdfVariant parse_tsdf_variant(const std::string& name) {
  if (name == "sscnet") return TsdfVariant::sscnet;
  if (name == "edgenet") return TsdfVariant::edgenet;
  throw Error("unknown TSDF variant '" + name + "' (expected sscnet or edgenet)");
}

}  // namespace ssc
