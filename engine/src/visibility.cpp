#include "ssc/visibility.h"

#include <omp.h>

#include <emmintrin.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

#include "ssc/formats/error.h"
#include "ssc/raycast.h"
#include "tensor/line_bits.h"
#include "visibility_block.h"

namespace ssc {

namespace {

std::string label_for(const MaskOptions& o) { return o.name.empty() ? std::string("masks") : o.name; }

void check_inputs(const DepthImage& depth, const Intrinsics& in, const Pose& pose, const std::array<float, 3>& origin,
                  const MaskOptions& o) {
  const std::string who = label_for(o);
  if (depth.width != in.width || depth.height != in.height)
    fail(who, "depth is " + std::to_string(depth.width) + "x" + std::to_string(depth.height) + ", the camera expects " +
                  std::to_string(in.width) + "x" + std::to_string(in.height));
  if (depth.metres.size() != size_t(depth.width) * size_t(depth.height)) fail(who, "depth buffer does not match its size");
  // (Pixel and table indices are 32-bit: ValidCounts, observed_row.)
  if (depth.width <= 0 || depth.height <= 0 || depth.width > 32768 || depth.height > 32768)
    fail(who, "absurd depth image size " + std::to_string(depth.width) + "x" + std::to_string(depth.height) +
                  " (at most 32768 a side)");
  if (!(in.fx > 0) || !(in.fy > 0) || !std::isfinite(in.cx) || !std::isfinite(in.cy)) fail(who, "bad camera intrinsics");
  for (float v : pose)
    if (!std::isfinite(v)) fail(who, "camera pose has a non-finite entry");
  for (float v : origin)
    if (!std::isfinite(v)) fail(who, "voxel origin has a non-finite entry");
  if (!(o.voxel_size > 0) || !std::isfinite(o.voxel_size)) fail(who, "voxel size must be positive");
  if (o.dims.x <= 0 || o.dims.y <= 0 || o.dims.z <= 0 || o.dims.count() > (int64_t(1) << 31))
    fail(who, "absurd grid dimensions");
}

inline bool valid_depth(float d) { return d > 0.0f && std::isfinite(d); }

// Refuses a depth frame of which fewer than `least` of the valid pixels fall
// into the ground truth's room (MaskOptions::min_room_agreement).
void check_room_agreement(const std::string& who, double share, double least) {
  if (share >= least) return;
  char buf[200];
  std::snprintf(buf, sizeof buf,
                "depth does not match the ground truth: only %.1f%% of its valid pixels fall inside the room "
                "(at least %.0f%% expected)",
                100.0 * share, 100.0 * least);
  fail(who, buf);
}

// Adds the wall time since the last lap to one MaskTimings field; reads no
// clock when no timings are asked for.
class Laps {
 public:
  explicit Laps(MaskTimings* t) : t_(t) {
    if (t_) last_ = std::chrono::steady_clock::now();
  }
  void lap(double MaskTimings::*field) {
    if (!t_) return;
    const auto now = std::chrono::steady_clock::now();
    t_->*field += std::chrono::duration<double>(now - last_).count();
    last_ = now;
  }
  MaskTimings* get() const { return t_; }

 private:
  MaskTimings* t_;
  std::chrono::steady_clock::time_point last_{};
};

// std::floor of a float without a libm call (the baseline x86-64 build has no
// roundss): exact for every float but the sign of a zero result (only
// compared and converted to int here). v - trunc(v) is exact, and |v| >= 2^23
// is already an integer (inf and NaN are returned as they are).
__attribute__((optimize("no-trapping-math"), always_inline)) inline float floor_exact(float v) {
  const bool small = __builtin_fabsf(v) < 8388608.0f;
  const float vv = small ? v : 0.0f;
  const float t = static_cast<float>(static_cast<int32_t>(vv));
  float r = t > vv ? t - 1.0f : t;
  return small ? r : v;
}

// The camera-side part of a voxel's code, shared by compute_mask_codes and the
// block-level region (block_region), so that both decide every voxel with the
// same float operations. Voxel centre, world then camera frame
// (p_cam = R^T (p_w - t)); then the projection and the quad test described in
// compute_mask_codes (pass 1).
struct VoxelGeometry : detail::VoxelCamera {
  VoxelGeometry(const DepthImage& depth, const Intrinsics& in, const Pose& pose, const std::array<float, 3>& origin,
                float voxel)
      : detail::VoxelCamera{pose[0],   pose[1],   pose[2],   pose[3],  pose[4],      pose[5],     pose[6],
                            pose[7],   pose[8],   pose[9],   pose[10], pose[11],     origin[0],   origin[1],
                            origin[2], voxel,     in.fx,     in.fy,    in.cx,        in.cy,       depth.width,
                            depth.height, depth.metres.data()} {}

  float pix(int u, int v) const { return d[size_t(v) * size_t(w) + size_t(u)]; }

  // The code of a voxel that is inside the room, not above the ceiling and not
  // a surface voxel; or kPending with the camera-frame centre in dir (the ray
  // decides), and dn_valid = whether its nearest pixel has depth.
  static constexpr float kPending = 100.0f;
  __attribute__((always_inline)) float code(int x, int y, int z, float dir[3], bool& dn_valid) const {
    const float wx = (float(z) + 0.5f) * unit + o0 - tx;
    const float wy = (float(x) + 0.5f) * unit + o1 - ty;
    const float wz = (float(y) + 0.5f) * unit + o2 - tz;
    const float ccx = r00 * wx + r10 * wy + r20 * wz;
    const float ccy = r01 * wx + r11 * wy + r21 * wz;
    const float ccz = r02 * wx + r12 * wy + r22 * wz;
    if (!(ccz > 0.0f)) return mask_code::out_of_view;
    const float pu = fx * ccx / ccz + cx, pv = fy * ccy / ccz + cy;
    return code_from(ccx, ccy, ccz, pu, pv, dir, dn_valid);
  }
  // The rest of code() from the camera-frame centre and its projection.
  __attribute__((always_inline)) float code_from(float ccx, float ccy, float ccz, float pu, float pv, float dir[3],
                                                 bool& dn_valid) const {
    if (!(ccz > 0.0f)) return mask_code::out_of_view;
    // std::round and std::floor in integers: for |p| < 2^23, t = trunc(p) and
    // p - t are exact, round = t + (p - t >= 0.5) - (p - t <= -0.5) (halves
    // away from zero) and floor = t - (p - t < 0). Larger |p| (and NaN) are
    // out of any image: std::round leaves them at least 2^23 away.
    if (!(std::fabs(pu) < 8388608.0f && std::fabs(pv) < 8388608.0f)) return mask_code::out_of_view;
    const int tu = int(pu), tv = int(pv);
    const float fu = pu - float(tu), fv = pv - float(tv);
    const int ru = tu + int(fu >= 0.5f) - int(fu <= -0.5f), rv = tv + int(fv >= 0.5f) - int(fv <= -0.5f);
    if (!(ru >= 0 && rv >= 0 && ru <= w - 1 && rv <= h - 1)) return mask_code::out_of_view;
    const float dn = pix(ru, rv);
    dn_valid = valid_depth(dn);
    if (dn_valid) {
      const int u0 = std::clamp(tu - int(fu < 0.0f), 0, w - 1), v0 = std::clamp(tv - int(fv < 0.0f), 0, h - 1);
      const int u1 = std::min(u0 + 1, w - 1), v1 = std::min(v0 + 1, h - 1);
      float lo = dn, hi = dn;
      for (float dv : {pix(u0, v0), pix(u1, v0), pix(u0, v1), pix(u1, v1)})
        if (valid_depth(dv)) {
          lo = std::min(lo, dv);
          hi = std::max(hi, dv);
        }
      if (ccz < lo) return mask_code::free_space;
      if (ccz > hi) return mask_code::occluded;
    }
    dir[0] = ccx;
    dir[1] = ccy;
    dir[2] = ccz;
    return kPending;
  }

  // The image position of a ray's direction (the voxel centre's projection).
  void project(const float dir[3], float& pu, float& pv) const {
    pu = fx * dir[0] / dir[2] + cx;
    pv = fy * dir[1] / dir[2] + cy;
  }

  // Flags the pixel quad containing the projection and its 8 neighbours (so
  // that a ray on a quad border still sees the triangles on both sides).
  void flag_quads(const float dir[3], uint8_t* quads, std::vector<uint32_t>& newly) const {
    float pu, pv;
    project(dir, pu, pv);
    const int u0 = int(std::floor(pu)), v0 = int(std::floor(pv));
    for (int dv = -1; dv <= 1; ++dv)
      for (int du = -1; du <= 1; ++du) {
        const int qu = u0 + du, qv = v0 + dv;
        if (qu >= 0 && qv >= 0 && qu + 1 < w && qv + 1 < h) {
          const uint32_t q = uint32_t(qv) * uint32_t(w) + uint32_t(qu);
          if (!quads[q]) quads[q] = 1, newly.push_back(q);
        }
      }
  }

  // The code of a pending voxel from its ray's hit.
  float resolve(const float dir[3], const RayHit& hit) const {
    // The voxel centre is at t = 1: anything nearer occludes it.
    if (hit.hit()) return hit.t < 1.0f ? mask_code::occluded : mask_code::free_space;
    // No triangle on this ray: the voxel projects into a hole, next to an
    // image border, or into a dropped discontinuity triangle.
    const float ccz = dir[2];
    float pu, pv;
    project(dir, pu, pv);
    const float dn = pix(int(std::round(pu)), int(std::round(pv)));
    if (!valid_depth(dn)) return mask_code::missing_depth;
    // Between the quad's depths (a silhouette): the nearest pixel decides, as in
    // SSCNet's TSDF rule.
    return (dn - ccz) >= 0.0f ? mask_code::free_space : mask_code::occluded;
  }

  // What resolve() gives for this ray, decided without Embree where the answer
  // cannot depend on Embree's rounding; kPending elsewhere. The mesh is a
  // height field over the image: a ray from the camera meets only the
  // triangles whose projection contains the ray's projection, i.e. those of
  // the pixel quad containing it (triangulate's split, connectivity and
  // missing-corner rules). When the projection lies at least `kEdge` pixels
  // inside one quad and off its diagonal, the triangle there (or its absence:
  // no hit, then the nearest-pixel rule) is the only candidate, and when the
  // hit's t (computed in double from the same float vertices) is at least
  // kNear off 1 (the voxel centre) and the ray meets the triangle at more
  // than ~0.6 degrees, t < 1 is decided: Embree's float error (a few ulp,
  // times at most 1/sin(angle) = 100) is far below both margins.
  // edge_relative/absolute as in triangulate. docs/preprocess.md.
  static constexpr float kEdge = detail::kQuadEdge;
  static constexpr double kNear = 1e-4;
  float analytic(const float dir[3], float edge_relative, float edge_absolute) const {
    float pu, pv;
    project(dir, pu, pv);
    const float fu0 = floor_exact(pu), fv0 = floor_exact(pv);
    const int u0 = int(fu0), v0 = int(fv0);
    const float fu = pu - fu0, fv = pv - fv0;
    // Nearest pixel without depth (only called for projections inside the
    // image): a triangle's vertices are valid pixels of one quad, and every
    // point of it is nearest to one of them (to the invalid fourth corner
    // only at the quad's centre, where all four are equally near); points
    // near a quad's border are nearest to a pixel on that border, which is a
    // vertex of every triangle reaching there. So a ray whose projection is
    // not within kEdge of a quad's centre (far above Embree's error) meets no
    // triangle: no hit, then the nearest-pixel rule gives missing depth.
    if (!valid_depth(pix(int(std::round(pu)), int(std::round(pv)))) &&
        !(std::fabs(fu - 0.5f) < kEdge && std::fabs(fv - 0.5f) < kEdge))
      return mask_code::missing_depth;
    if (u0 < 0 || v0 < 0 || u0 + 1 >= w || v0 + 1 >= h) return kPending;
    if (fu < kEdge || fu > 1.0f - kEdge || fv < kEdge || fv > 1.0f - kEdge) return kPending;
    const float da = pix(u0, v0), db = pix(u0 + 1, v0), dc = pix(u0, v0 + 1), dd = pix(u0 + 1, v0 + 1);
    const bool va = valid_depth(da), vb = valid_depth(db), vc = valid_depth(dc), vd = valid_depth(dd);
    // Corners 0 a (u0,v0), 1 b (u0+1,v0), 2 c (u0,v0+1), 3 d (u0+1,v0+1).
    int tri[3] = {-1, -1, -1};
    const auto pick = [&](int i, int j, int k) { tri[0] = i, tri[1] = j, tri[2] = k; };
    const float diag_ad = fu - fv, diag_bc = fu + fv - 1.0f;
    bool near_edge = false;
    if (va && vb && vc && vd) {
      if (std::fabs(da - dd) <= std::fabs(db - dc)) {
        near_edge = std::fabs(diag_ad) < kEdge;
        diag_ad > 0 ? pick(0, 1, 3) : pick(0, 3, 2);
      } else {
        near_edge = std::fabs(diag_bc) < kEdge;
        diag_bc < 0 ? pick(0, 1, 2) : pick(1, 3, 2);
      }
    } else if (va && vb && vd) {
      near_edge = std::fabs(diag_ad) < kEdge;
      if (diag_ad > 0) pick(0, 1, 3);
    } else if (va && vd && vc) {
      near_edge = std::fabs(diag_ad) < kEdge;
      if (diag_ad < 0) pick(0, 3, 2);
    } else if (va && vb && vc) {
      near_edge = std::fabs(diag_bc) < kEdge;
      if (diag_bc < 0) pick(0, 1, 2);
    } else if (vb && vd && vc) {
      near_edge = std::fabs(diag_bc) < kEdge;
      if (diag_bc > 0) pick(1, 3, 2);
    }
    if (near_edge) return kPending;
    const float ds[4] = {da, db, dc, dd};
    if (tri[0] >= 0) {
      const float a = ds[tri[0]], b = ds[tri[1]], c = ds[tri[2]];
      const float lo = std::min({a, b, c}), hi = std::max({a, b, c});
      if (hi - lo <= edge_relative * lo + edge_absolute) {
        // The triangle exists: its vertices exactly as triangulate makes them.
        double P[3][3];
        for (int k = 0; k < 3; ++k) {
          const int q = tri[k];
          const int u = u0 + (q & 1), v = v0 + (q >> 1);
          const float d = ds[q];
          P[k][0] = double((float(u) - cx) * d / fx);
          P[k][1] = double((float(v) - cy) * d / fy);
          P[k][2] = double(d);
        }
        const double e1[3] = {P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2]};
        const double e2[3] = {P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2]};
        const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
        const double num = n[0] * P[0][0] + n[1] * P[0][1] + n[2] * P[0][2];
        const double den = n[0] * double(dir[0]) + n[1] * double(dir[1]) + n[2] * double(dir[2]);
        // Grazing rays (under ~0.6 degrees to the triangle) go to Embree: there
        // the float error of t is amplified by 1/sin(angle).
        const double nn = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        const double dd2 = std::sqrt(double(dir[0]) * dir[0] + double(dir[1]) * dir[1] + double(dir[2]) * dir[2]);
        if (!(std::fabs(den) > 1e-2 * nn * dd2)) return kPending;
        const double t = num / den;
        if (!(t > 0) || std::fabs(t - 1.0) < kNear) return kPending;
        return t < 1.0 ? mask_code::occluded : mask_code::free_space;
      }
    }
    // No triangle under the projection: no hit.
    RayHit none;
    return resolve(dir, none);
  }
};

}  // namespace

namespace {

// Triangulates the quads whose flag is set (all quads when `quads` is empty),
// in ascending quad order; `list`, when given, holds exactly the flagged
// quads in that order (so that few quads need no scan of the image). Quad
// (u, v) spans pixels u..u+1, v..v+1 and is flagged at quads[v*w + u].
DepthMesh triangulate(const DepthImage& depth, const Intrinsics& in, const MaskOptions& o,
                      const std::vector<uint8_t>& quads, const std::vector<uint32_t>* list = nullptr) {
  const int w = depth.width, h = depth.height;
  if (w <= 0 || h <= 0 || depth.metres.size() != size_t(w) * size_t(h)) fail(label_for(o), "depth buffer does not match its size");
  DepthMesh mesh;
  // Reused across calls on this thread (no fresh pages per frame), all
  // 0xFFFFFFFF between calls: the entries set below are reset at the end.
  // The index (1.2 MB at 640x480) on huge pages: a single-frame run touches it once.
  thread_local engine::ScratchVector<uint32_t> index_storage;
  thread_local std::vector<uint32_t> touched_storage;
  engine::ScratchVector<uint32_t>& index = index_storage;
  std::vector<uint32_t>& touched = touched_storage;
  if (index.size() != size_t(w) * size_t(h)) index.assign(size_t(w) * size_t(h), 0xFFFFFFFFu);
  touched.clear();
  struct Reset {  // also on an exception
    engine::ScratchVector<uint32_t>& index;
    std::vector<uint32_t>& touched;
    ~Reset() {
      for (uint32_t p : touched) index[p] = 0xFFFFFFFFu;
    }
  } reset{index, touched};
  const auto at = [&](int u, int v) { return depth.metres[size_t(v) * size_t(w) + size_t(u)]; };
  const auto vertex = [&](int u, int v) {
    uint32_t& id = index[size_t(v) * size_t(w) + size_t(u)];
    if (id == 0xFFFFFFFFu) {
      const float d = at(u, v);
      touched.push_back(uint32_t(v) * uint32_t(w) + uint32_t(u));
      id = uint32_t(mesh.vertices.size() / 3);
      mesh.vertices.push_back((float(u) - in.cx) * d / in.fx);
      mesh.vertices.push_back((float(v) - in.cy) * d / in.fy);
      mesh.vertices.push_back(d);
    }
    return id;
  };
  const auto connected = [&](float a, float b, float c) {
    const float lo = std::min({a, b, c}), hi = std::max({a, b, c});
    return hi - lo <= o.edge_relative * lo + o.edge_absolute;
  };
  const auto tri = [&](int ua, int va, int ub, int vb, int uc, int vc) {
    if (!connected(at(ua, va), at(ub, vb), at(uc, vc))) return;
    const uint32_t a = vertex(ua, va), b = vertex(ub, vb), c = vertex(uc, vc);
    mesh.triangles.push_back(a);
    mesh.triangles.push_back(b);
    mesh.triangles.push_back(c);
  };
  if (quads.empty()) mesh.triangles.reserve(size_t(w) * size_t(h) * 6);
  const auto quad = [&](int u, int v) {
    // Quad corners: a (u,v) b (u+1,v) c (u,v+1) d (u+1,v+1).
    const float da = at(u, v), db = at(u + 1, v), dc = at(u, v + 1), dd = at(u + 1, v + 1);
    const bool va = valid_depth(da), vb = valid_depth(db), vc = valid_depth(dc), vd = valid_depth(dd);
    if (va && vb && vc && vd) {
      // Split along the diagonal whose depths agree better (follows creases).
      if (std::fabs(da - dd) <= std::fabs(db - dc)) {
        tri(u, v, u + 1, v, u + 1, v + 1);
        tri(u, v, u + 1, v + 1, u, v + 1);
      } else {
        tri(u, v, u + 1, v, u, v + 1);
        tri(u + 1, v, u + 1, v + 1, u, v + 1);
      }
    } else if (va && vb && vd) {
      tri(u, v, u + 1, v, u + 1, v + 1);
    } else if (va && vd && vc) {
      tri(u, v, u + 1, v + 1, u, v + 1);
    } else if (va && vb && vc) {
      tri(u, v, u + 1, v, u, v + 1);
    } else if (vb && vd && vc) {
      tri(u + 1, v, u + 1, v + 1, u, v + 1);
    }
  };
  if (list) {
    for (uint32_t q : *list) quad(int(q % uint32_t(w)), int(q / uint32_t(w)));
  } else {
    for (int v = 0; v + 1 < h; ++v)
      for (int u = 0; u + 1 < w; ++u)
        if (quads.empty() || quads[size_t(v) * size_t(w) + size_t(u)]) quad(u, v);
  }
  return mesh;
}

// A voxel (or block) whose code needs a ray: its index and the camera-frame
// direction of the ray through it.
struct PendingRay {
  uint32_t index;
  float dir[3];
};

// Casts the pending rays, in list order, against a mesh of just the pixel
// quads they can meet: afterwards rays[j], which[j] (the index) and hits[j]
// hold ray j. The buffers keep their storage from call to call.
void cast_pending(const std::vector<std::vector<PendingRay>>& pending, size_t total, const DepthImage& depth,
                  const Intrinsics& in, const MaskOptions& o, const VoxelGeometry& geo, std::vector<uint8_t>& quads,
                  std::vector<Ray>& rays, std::vector<uint32_t>& which, std::vector<RayHit>& hits, Laps& laps) {
  // The quad flags stay all-zero between calls (reset through the list of
  // the quads flagged here).
  const size_t npix = size_t(depth.width) * size_t(depth.height);
  if (quads.size() != npix) quads.assign(npix, 0);
  thread_local std::vector<uint32_t> flagged_storage;
  std::vector<uint32_t>& flagged = flagged_storage;
  flagged.clear();
  struct Reset {  // also on an exception
    std::vector<uint8_t>& quads;
    std::vector<uint32_t>& flagged;
    ~Reset() {
      for (uint32_t q : flagged) quads[q] = 0;
    }
  } reset{quads, flagged};
  rays.assign(total, Ray{});
  which.resize(total);
  hits.resize(total);
  size_t k = 0;
  for (const auto& list : pending)
    for (const PendingRay& p : list) {
      rays[k].dir[0] = p.dir[0];
      rays[k].dir[1] = p.dir[1];
      rays[k].dir[2] = p.dir[2];
      rays[k].tnear = 0.0f;
      which[k] = p.index;
      geo.flag_quads(p.dir, quads.data(), flagged);
      ++k;
    }
  int64_t triangles = 0;
  if (total > 0) {
    // Few quads: their sorted list, else a scan of the flags (the same order).
    const bool few = flagged.size() <= npix / 16;
    if (few) std::sort(flagged.begin(), flagged.end());
    const DepthMesh mesh = triangulate(depth, in, o, quads, few ? &flagged : nullptr);
    triangles = int64_t(mesh.triangles.size() / 3);
    laps.lap(&MaskTimings::mesh);
    RayScene scene(BuildQuality::medium);
    scene.add_mesh(mesh.vertices, mesh.triangles, 0);
    scene.commit();
    laps.lap(&MaskTimings::bvh);
    scene.intersect(rays, hits);
    laps.lap(&MaskTimings::rays);
  }
  if (o.timings) {
    o.timings->rays_cast += int64_t(total);
    o.timings->triangles += triangles;
  }
}

}  // namespace

DepthMesh build_depth_mesh(const DepthImage& depth, const Intrinsics& in, const MaskOptions& o) {
  return triangulate(depth, in, o, {});
}

int ceiling_row(const LabelVolume& labels) {
  // Top row down, so that the first row found is the highest: the highest
  // ceiling voxel, else the highest occupied voxel, else the top row.
  const GridDims d = labels.dims;
  const auto row = [&](int y, int z) { return labels.data.data() + d.index(0, y, z); };
  for (int y = d.y - 1; y >= 0; --y)
    for (int z = 0; z < d.z; ++z)
      if (std::memchr(row(y, z), 1, size_t(d.x))) return y;
  for (int y = d.y - 1; y >= 0; --y)
    for (int z = 0; z < d.z; ++z) {
      const uint8_t* r = row(y, z);
      int occupied = 0;
      for (int x = 0; x < d.x; ++x) occupied |= int(r[x] != 0 && r[x] != 255);
      if (occupied) return y;
    }
  return d.y - 1;
}

FloatVolume compute_mask_codes(const DepthImage& depth, const Intrinsics& in, const Pose& pose,
                               const std::array<float, 3>& origin, const LabelVolume& labels, const MaskOptions& o) {
  Laps laps(o.timings);
  check_inputs(depth, in, pose, origin, o);
  const std::string who = label_for(o);
  const GridDims g = o.dims;
  if (!(labels.dims == g) || labels.data.size() != size_t(g.count()))
    fail(who, "ground truth is " + dims_text(labels.dims) + ", expected " + dims_text(g));
  laps.lap(&MaskTimings::checks);
  const float unit = o.voxel_size;
  // R (row-major) and t of camera-to-world.
  const float r00 = pose[0], r01 = pose[1], r02 = pose[2], tx = pose[3];
  const float r10 = pose[4], r11 = pose[5], r12 = pose[6], ty = pose[7];
  const float r20 = pose[8], r21 = pose[9], r22 = pose[10], tz = pose[11];

  // Surface voxels exactly as SSCNet's TSDF marks them (protocol section 4.2).
  std::vector<uint8_t> surface(size_t(g.count()), 0);
  laps.lap(&MaskTimings::buffers);
  for (int v = 0; v < depth.height; ++v)
    for (int u = 0; u < depth.width; ++u) {
      const float dpt = depth.metres[size_t(v) * size_t(depth.width) + size_t(u)];
      if (!valid_depth(dpt)) continue;
      const float cx = (float(u) - in.cx) * dpt / in.fx, cy = (float(v) - in.cy) * dpt / in.fy, cz = dpt;
      const float wx = r00 * cx + r01 * cy + r02 * cz + tx;
      const float wy = r10 * cx + r11 * cy + r12 * cz + ty;
      const float wz = r20 * cx + r21 * cy + r22 * cz + tz;
      const int ix = int(std::floor((wy - origin[1]) / unit));
      const int iy = int(std::floor((wz - origin[2]) / unit));
      const int iz = int(std::floor((wx - origin[0]) / unit));
      if (g.contains(ix, iy, iz)) surface[size_t(g.index(ix, iy, iz))] = 1;
    }
  laps.lap(&MaskTimings::surface);

  const int ceil_y = ceiling_row(labels);
  laps.lap(&MaskTimings::room);
  FloatVolume codes(g, mask_code::free_space);
  laps.lap(&MaskTimings::buffers);

  // Pass 1, one z slice per iteration (static split; every voxel's code depends
  // on that voxel alone, so nothing depends on the thread count). A ray from the
  // camera through a voxel centre that projects to (pu, pv) can only meet the
  // triangles of the pixel quad containing (pu, pv) (the mesh is a height field
  // over the image), and a triangle's depth along the ray lies between its
  // corners' depths. So when the voxel is nearer than every valid corner of that
  // quad it is free, when it is farther than every corner and the nearest pixel
  // is valid it is occluded, whatever the ray would hit. Only the voxels in
  // between (near the observed surface or a depth edge) and those whose nearest
  // pixel has no depth need the ray itself; they are cast in pass 2 against a
  // mesh of just the quads they need.
  const VoxelGeometry geo(depth, in, pose, origin, unit);
  std::vector<std::vector<PendingRay>> pending(size_t(g.z));
#pragma omp parallel for schedule(static)
  for (int z = 0; z < g.z; ++z) {
    std::vector<PendingRay>& mine = pending[size_t(z)];
    for (int y = 0; y < g.y; ++y)
      for (int x = 0; x < g.x; ++x) {
        const size_t i = size_t(g.index(x, y, z));
        float& code = codes.data[i];
        const uint8_t l = labels.data[i];
        if (l == 255) {
          code = mask_code::outside_room;
          continue;
        }
        if (y > ceil_y) {
          code = mask_code::above_ceiling;
          continue;
        }
        if (surface[i]) {
          code = mask_code::surface;
          continue;
        }
        PendingRay p{uint32_t(i), {0, 0, 0}};
        bool dn_valid = false;
        const float c = geo.code(x, y, z, p.dir, dn_valid);
        if (c == VoxelGeometry::kPending) mine.push_back(p);
        else code = c;
      }
  }
  laps.lap(&MaskTimings::classify);

  // Pass 2: the rays, in voxel order, against the quads they can meet.
  size_t total = 0;
  for (const auto& p : pending) total += p.size();
  if (total == 0) return codes;
  std::vector<Ray> rays;
  std::vector<uint32_t> which;
  std::vector<uint8_t> quads;
  std::vector<RayHit> hits;
  cast_pending(pending, total, depth, in, o, geo, quads, rays, which, hits, laps);
  pending.clear();
  pending.shrink_to_fit();
#pragma omp parallel for schedule(static)
  for (int64_t j = 0; j < int64_t(total); ++j)
    codes.data[which[size_t(j)]] = geo.resolve(rays[size_t(j)].dir, hits[size_t(j)]);
  laps.lap(&MaskTimings::resolve);
  return codes;
}

namespace {

// The camera-frame centres and projections of voxels x0 .. x0+n-1 of row
// (y, z): lane by lane the same IEEE operations as VoxelGeometry::code (no
// reassociation, no contraction), so that the divisions vectorise.
__attribute__((optimize("no-trapping-math", "fp-contract=off"))) void project_voxel_row(
    const VoxelGeometry& G, int x0, int n, int y, int z, float* __restrict ox, float* __restrict oy,
    float* __restrict oz, float* __restrict opu, float* __restrict opv) {
  const float wx = (float(z) + 0.5f) * G.unit + G.o0 - G.tx;
  const float wz = (float(y) + 0.5f) * G.unit + G.o2 - G.tz;
  const float r00 = G.r00, r10 = G.r10, r20 = G.r20, r01 = G.r01, r11 = G.r11, r21 = G.r21, r02 = G.r02,
              r12 = G.r12, r22 = G.r22, unit = G.unit, o1 = G.o1, ty = G.ty, fx = G.fx, fy = G.fy, cx = G.cx,
              cy = G.cy;
#pragma omp simd
  for (int k = 0; k < n; ++k) {
    const float wy = (float(x0 + k) + 0.5f) * unit + o1 - ty;
    const float ccx = r00 * wx + r10 * wy + r20 * wz;
    const float ccy = r01 * wx + r11 * wy + r21 * wz;
    const float ccz = r02 * wx + r12 * wy + r22 * wz;
    ox[k] = ccx;
    oy[k] = ccy;
    oz[k] = ccz;
    opu[k] = fx * ccx / ccz + cx;
    opv[k] = fy * ccy / ccz + cy;
  }
}

// The surface voxel of pixels u0 .. u0 + n - 1 of row v (d: the row), pixel
// u0 + k's in loc[k] and blk[k], as its block and its index in the block (-1:
// no valid depth, or outside the grid): compute_mask_codes' surface
// arithmetic, lane by lane the same IEEE operations (no reassociation, no
// contraction) and no floor call, so that the loop vectorises. Also built for
// x86-64-v4 (AVX-512), chosen at load time (target_clones): the same values.
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math", "fp-contract=off"))) void
surface_row(
    int u0, int n, int v, const float* __restrict d, float fx, float fy, float icx, float icy, const float* P,
    const float* origin, float unit, GridDims g, int f, int32_t* __restrict loc, int32_t* __restrict blk) {
  const float vy = float(v) - icy;
  const float r00 = P[0], r01 = P[1], r02 = P[2], tx = P[3], r10 = P[4], r11 = P[5], r12 = P[6], ty = P[7],
              r20 = P[8], r21 = P[9], r22 = P[10], tz = P[11];
  const float o0 = origin[0], o1 = origin[1], o2 = origin[2];
  const float X = float(g.x), Y = float(g.y), Z = float(g.z);
  const int32_t bx = g.x / f, by = g.y / f;
  int shift = 0;  // f is a power of two
  while ((1 << shift) < f) ++shift;
#pragma omp simd
  for (int k = 0; k < n; ++k) {
    const int u = u0 + k;
    const float dpt = d[u];
    const int32_t ok = int32_t(dpt > 0.0f) & int32_t(dpt <= 3.402823466e38f);  // valid_depth
    const float cx = (float(u) - icx) * dpt / fx, cy = vy * dpt / fy, cz = dpt;
    const float wx = r00 * cx + r01 * cy + r02 * cz + tx;
    const float wy = r10 * cx + r11 * cy + r12 * cz + ty;
    const float wz = r20 * cx + r21 * cy + r22 * cz + tz;
    // floor(q) >= 0 <=> q >= 0 and floor(q) < n <=> q < n (n an integer), and
    // for q >= 0 floor is the int conversion: no floor needed.
    const float qx = (wy - o1) / unit;
    const float qy = (wz - o2) / unit;
    const float qz = (wx - o0) / unit;
    const int32_t in = ok & int32_t(qx >= 0.0f) & int32_t(qy >= 0.0f) & int32_t(qz >= 0.0f) & int32_t(qx < X) &
                       int32_t(qy < Y) & int32_t(qz < Z);
    const int32_t ix = in ? int32_t(qx) : 0, iy = in ? int32_t(qy) : 0, iz = in ? int32_t(qz) : 0;
    const int32_t m = f - 1;
    loc[k] = in ? ((iz & m) * f + (iy & m)) * f + (ix & m) : -1;
    blk[k] = ((iz >> shift) * by + (iy >> shift)) * bx + (ix >> shift);
  }
}

// Camera z, u and v of the block corners (i0 + i, j, k), i = 0 .. n-1, in
// float (16 lanes, no double division; session 18, the region without ground
// truth 4-5% faster, the same masks): block_region's tests keep margins far
// above its error (about 1e-4 px and 1e-6 m at NYU's scale against 0.05 px
// and 1e-4 m + 1e-5 relative), into three rows (the lattice's z, u and v
// planes). The plane offsets wx, wz are formed in double, then rounded.
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math", "fp-contract=off"))) void
lattice_row(int k, int j, int i0, int n, int f, float unit, const float* pose, const float* origin,
            const Intrinsics& in, float* __restrict rz, float* __restrict ru, float* __restrict rv) {
  const float wx = float(double(k) * f * unit + origin[0] - pose[3]);
  const float wz = float(double(j) * f * unit + origin[2] - pose[11]);
  const float fu = in.fx, fv = in.fy, cu = in.cx, cv = in.cy, step = float(f) * unit;
  const float oy = origin[1] - pose[7];
  const float p0 = pose[0], p1 = pose[1], p2 = pose[2], p4 = pose[4], p5 = pose[5], p6 = pose[6], p8 = pose[8],
               p9 = pose[9], p10 = pose[10];
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    const float wy = float(i0 + i) * step + oy;
    const float cx = p0 * wx + p4 * wy + p8 * wz;
    const float cy = p1 * wx + p5 * wy + p9 * wz;
    const float cz = p2 * wx + p6 * wy + p10 * wz;
    const float iz = cz > 0 ? 1.0f / cz : 0.0f;
    rz[i] = cz;
    ru[i] = fu * cx * iz + cu;
    rv[i] = fv * cy * iz + cv;
  }
}

// The pyramid's finest level for image rows r0 and r1 (r1 = r0 for an odd
// last row): per 2x2 tile u (columns 2u, 2u + 1; the last column alone when
// pw is odd) the min and max of the valid depths (+inf / -inf without any)
// and whether any / all of them are valid.
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math"))) void tile_row(
    const float* __restrict r0, const float* __restrict r1, int pw, float* __restrict lo, float* __restrict hi,
    uint8_t* __restrict any, uint8_t* __restrict all) {
  const float inf = std::numeric_limits<float>::infinity(), big = std::numeric_limits<float>::max();
  const int pairs = pw / 2;
#pragma omp simd
  for (int u = 0; u < pairs; ++u) {
    const float a = r0[2 * u], b = r0[2 * u + 1], c = r1[2 * u], e = r1[2 * u + 1];
    const bool va = a > 0.0f && a <= big, vb = b > 0.0f && b <= big, vc = c > 0.0f && c <= big,
               ve = e > 0.0f && e <= big;  // valid_depth
    // Plain selects: std::min is not inlined under a different optimize attribute.
    const float a0 = va ? a : inf, b0 = vb ? b : inf, c0 = vc ? c : inf, e0 = ve ? e : inf;
    const float a1 = va ? a : -inf, b1 = vb ? b : -inf, c1 = vc ? c : -inf, e1 = ve ? e : -inf;
    const float l0 = a0 < b0 ? a0 : b0, l1 = c0 < e0 ? c0 : e0, m0 = a1 > b1 ? a1 : b1, m1 = c1 > e1 ? c1 : e1;
    lo[u] = l0 < l1 ? l0 : l1;
    hi[u] = m0 > m1 ? m0 : m1;
    any[u] = uint8_t(va | vb | vc | ve);
    all[u] = uint8_t(va & vb & vc & ve);
  }
  if (pw % 2) {
    const float a = r0[pw - 1], c = r1[pw - 1];
    const bool va = valid_depth(a), vc = valid_depth(c);
    const float a0 = va ? a : inf, c0 = vc ? c : inf, a1 = va ? a : -inf, c1 = vc ? c : -inf;
    lo[pairs] = a0 < c0 ? a0 : c0;
    hi[pairs] = a1 > c1 ? a1 : c1;
    any[pairs] = uint8_t(va | vc);
    all[pairs] = uint8_t(va & vc);
  }
}

// Min and max of the valid depths and whether all / any pixels are valid, over
// aligned 2^k tiles of the image, k >= 1 (a mip pyramid). query() covers a pixel
// rectangle with at most 3x3 tiles of one level: a superset of the rectangle,
// which is all the block tests below need (they only get more cautious).
class DepthPyramid {
 public:
  struct Summary {
    float lo = std::numeric_limits<float>::infinity(), hi = -std::numeric_limits<float>::infinity();
    bool all = true, any = false;
  };
  // The finest level holds 2x2 pixel tiles (a query of one or two pixels
  // gets a 2x2 tile around them: still a superset).
  void build(const DepthImage& depth) {
    const int pw = depth.width, ph = depth.height;
    int w = (pw + 1) / 2, h = (ph + 1) / 2;
    size_t n = 0;
    for (int lw = w, lh = h;; lw = (lw + 1) / 2, lh = (lh + 1) / 2) {
      n += size_t(lw) * size_t(lh);
      if (lw == 1 && lh == 1) break;
    }
    cells_.resize(n);
    dims_.clear();
    offset_.clear();
    const float* d = depth.metres.data();
    const float inf = std::numeric_limits<float>::infinity();
    // A tile's pixels (children) past the image's (level's) last row or
    // column are read as that last one: min, max, any and all are the same.
    // The finest level row by row through tile_row (vectorised), then packed.
#pragma omp parallel
    {
      // Row scratch kept per thread (no allocation per frame).
      thread_local std::vector<float> lo, hi;
      thread_local std::vector<uint8_t> any, all;
      lo.resize(size_t(w) + 1), hi.resize(size_t(w) + 1), any.resize(size_t(w) + 1), all.resize(size_t(w) + 1);
#pragma omp for schedule(static)
      for (int v = 0; v < h; ++v) {
        tile_row(d + size_t(2 * v) * size_t(pw), d + size_t(std::min(2 * v + 1, ph - 1)) * size_t(pw), pw, lo.data(),
                 hi.data(), any.data(), all.data());
        Cell* out = cells_.data() + size_t(v) * size_t(w);
        for (int u = 0; u < w; ++u) out[u] = Cell{lo[size_t(u)], hi[size_t(u)], any[size_t(u)], all[size_t(u)]};
      }
    }
    dims_.push_back({w, h});
    offset_.push_back(0);
    size_t off = 0;
    while (w > 1 || h > 1) {
      const int nw = (w + 1) / 2, nh = (h + 1) / 2;
      const Cell* prev = cells_.data() + off;
      off += size_t(w) * size_t(h);
      Cell* next = cells_.data() + off;
#pragma omp parallel for schedule(static) if (nw * nh >= 4096)
      for (int v = 0; v < nh; ++v) {
        const Cell* r0 = prev + size_t(2 * v) * size_t(w);
        const Cell* r1 = prev + size_t(std::min(2 * v + 1, h - 1)) * size_t(w);
        for (int u = 0; u < nw; ++u) {
          const int a = 2 * u, b = std::min(2 * u + 1, w - 1);
          const Cell* c4[4] = {&r0[a], &r0[b], &r1[a], &r1[b]};
          Cell c{inf, -inf, 0, 1};
          for (const Cell* e : c4) {
            c.lo = std::min(c.lo, e->lo);
            c.hi = std::max(c.hi, e->hi);
            c.valid |= e->valid;  // any
            c.all &= e->all;
          }
          next[size_t(v) * size_t(nw) + size_t(u)] = c;
        }
      }
      w = nw, h = nh;
      dims_.push_back({w, h});
      offset_.push_back(off);
    }
  }
  // Pixels u0..u1, v0..v1 (inclusive, inside the image).
  Summary query(int u0, int v0, int u1, int v1) const {
    size_t k = 0;  // level k holds tiles of 2^(k+1) pixels
    while (k + 1 < dims_.size() && (((u1 >> (k + 1)) - (u0 >> (k + 1))) > 2 || ((v1 >> (k + 1)) - (v0 >> (k + 1))) > 2))
      ++k;
    Summary q;
    const int lw = dims_[k][0], sh = int(k) + 1;
    for (int v = v0 >> sh; v <= (v1 >> sh); ++v)
      for (int u = u0 >> sh; u <= (u1 >> sh); ++u) {
        const Cell& c = cells_[offset_[k] + size_t(v) * size_t(lw) + size_t(u)];
        q.lo = std::min(q.lo, c.lo);
        q.hi = std::max(q.hi, c.hi);
        q.any |= c.valid != 0;
        q.all &= c.all != 0;
      }
    return q;
  }

 private:
  struct Cell {
    float lo, hi;
    uint8_t valid, all;  // valid: any pixel of the tile valid
  };
  engine::ScratchVector<Cell> cells_;  // about 1 MiB at 640x480
  std::vector<std::array<int, 2>> dims_;
  std::vector<size_t> offset_;
};

// Valid-pixel counts of a depth image for pixel rectangles, as a summed-area
// table modulo 2^16: entry (u, v) of the (w + 1) x (h + 1) table holds the
// valid pixels of rows < v and columns < u, mod 65536. A rectangle's count
// from its four corners (mod 65536) is exact when the rectangle has at most
// kExact pixels. 600 KiB at 640x480, on huge pages. (A 32-bit table, 1.2
// MiB, measured slower in 4 of 4 alternated rounds, presumably because it
// does not stay in the L2 cache that observed_row's gathers read.)
class ValidCounts {
 public:
  static constexpr int kExact = 65535;
  void build(const DepthImage& depth) {
    const int w = depth.width, h = depth.height;
    stride_ = w + 1;
    // One entry more: observed_row_avx512 gathers 4 bytes for each 2.
    s_.resize(size_t(stride_) * size_t(h + 1) + 1);
    uint16_t* s = s_.data();
    std::fill(s, s + stride_, uint16_t(0));
    s_.back() = 0;
    const float* d = depth.metres.data();
    const size_t sw = size_t(stride_);
    // Each thread a band of rows: row prefix sums added to the band's
    // previous row (in cache), then every band after the first gets the
    // totals of the bands above it, its rows shared out between the threads.
    // (uint16_t sums wrap: mod 65536.)
    // (The ISA is read here, not in the threads: an SSC_ISA the CPU lacks is
    // an ssc::Error, which must not be thrown inside the parallel region.)
    const bool avx512 = detail::block_codes_available();
#pragma omp parallel
    {
      const int nt = omp_get_num_threads(), t = omp_get_thread_num();
      const int r0 = int(int64_t(h) * t / nt), r1 = int(int64_t(h) * (t + 1) / nt);
      for (int v = r0; v < r1; ++v) {
        uint16_t* out = s + size_t(v + 1) * sw;
        const uint16_t* up = s + size_t(v) * sw;
        const float* row = d + size_t(v) * size_t(w);
        if (avx512) {
          detail::valid_prefix_row_avx512(row, w, v == r0 ? nullptr : up, out);
          continue;
        }
        uint16_t acc = 0;
        out[0] = 0;
        if (v == r0)
          for (int u = 0; u < w; ++u) out[u + 1] = acc = uint16_t(acc + valid_depth(row[u]));
        else
          for (int u = 0; u < w; ++u) out[u + 1] = uint16_t(up[u + 1] + (acc = uint16_t(acc + valid_depth(row[u]))));
      }
#pragma omp barrier
      // Band b's rows, v in [h b / nt, h (b + 1) / nt), hold counts from the
      // band's first row; the last rows of the bands above it add up to the
      // rest. Bands in order, the later ones' rows split over the threads.
      for (int b = 1; b < nt; ++b) {
        const int b0 = int(int64_t(h) * b / nt), b1 = int(int64_t(h) * (b + 1) / nt);
        const uint16_t* above = s + size_t(b0) * sw;  // final: its band was done in the step before
        const int q0 = b0 + (b1 - b0) * t / nt, q1 = b0 + (b1 - b0) * (t + 1) / nt;
        for (int v = q0; v < q1; ++v) {
          uint16_t* out = s + size_t(v + 1) * sw;
          for (size_t u = 1; u < sw; ++u) out[u] = uint16_t(out[u] + above[u]);
        }
#pragma omp barrier
      }
    }
  }
  // Whether u0..u1 x v0..v1 (inclusive, inside the image) may hold a valid
  // pixel: false only when it holds none.
  bool any(int u0, int v0, int u1, int v1) const {
    if (int64_t(u1 - u0 + 1) * int64_t(v1 - v0 + 1) > kExact) return true;
    const uint16_t* s = s_.data();
    const size_t a = size_t(v0) * size_t(stride_), b = size_t(v1 + 1) * size_t(stride_);
    return uint16_t(s[b + size_t(u1 + 1)] - s[a + size_t(u1 + 1)] - s[b + size_t(u0)] + s[a + size_t(u0)]) != 0;
  }
  const uint16_t* data() const { return s_.data(); }

 private:
  engine::ScratchVector<uint16_t> s_;
  int stride_ = 0;
};

// Min and max as plain selects, with observed_row's attributes (std::min
// does not inline under a different optimize attribute).
__attribute__((always_inline, optimize("no-trapping-math"))) inline float mn(float a, float b) { return a < b ? a : b; }
__attribute__((always_inline, optimize("no-trapping-math"))) inline float mx(float a, float b) { return a > b ? a : b; }

// Pixel rectangles of points whose projections lie in [ulo, uhi] x [vlo, vhi]
// (with BoundsTest's margin m, far above the float error of the per-voxel
// arithmetic), not clamped to the image:
// - u0..u1 x v0..v1 = floor(lo - m) .. floor(hi + m) + 1: the corners of
//   every pixel quad holding such a projection, and every pixel whose centre
//   is such a point;
// - nearest nu0..nu1 x nv0..nv1 = floor(lo - m + 0.5) .. floor(hi + m + 0.5):
//   the pixels nearest to them (std::round, halves away from zero: for
//   projections >= 0, floor(p + 0.5)).
// The bounds are clamped to a little beyond the image first, so that the
// integer conversions stay defined. (observed_row's attributes, so that it
// inlines there and vectorises.)
struct PixelRect {
  int u0, u1, v0, v1, nu0, nu1, nv0, nv1;
};
// floor of a clamped bound (|x| < 2^31) as truncation less one below zero
// (no libm call, no range select as in floor_exact).
__attribute__((always_inline, optimize("no-trapping-math"))) inline int floor_int(float x) {
  const int t = int(x);
  return t - int(x < float(t));
}
__attribute__((always_inline, optimize("no-trapping-math"))) inline PixelRect pixel_rect(float ulo, float uhi,
                                                                                         float vlo, float vhi, int w,
                                                                                         int h) {
  constexpr float m = detail::kBoundsMarginPx;
  const float uw = float(w) + 1.0f, vh = float(h) + 1.0f;
  // (NaN goes to -2, as in observed_row_avx512.)
  float a = ulo - m, b = uhi + m, c = vlo - m, e = vhi + m;
  a = !(a >= -2.0f) ? -2.0f : (a > uw ? uw : a);
  b = !(b >= -2.0f) ? -2.0f : (b > uw ? uw : b);
  c = !(c >= -2.0f) ? -2.0f : (c > vh ? vh : c);
  e = !(e >= -2.0f) ? -2.0f : (e > vh ? vh : e);
  return PixelRect{floor_int(a),        floor_int(b) + 1,     floor_int(c),        floor_int(e) + 1,
                   floor_int(a + 0.5f), floor_int(b + 0.5f), floor_int(c + 0.5f), floor_int(e + 0.5f)};
}

using detail::kUndecided;
using detail::kUndecidedNear;

// The observed region's bounds test (no room) for the n blocks of one block
// row, from the camera z, u and v of the lattice rows holding their corners
// (index c: +z plane c >> 1, +y row c & 1; block i's corners are i and i + 1
// of each) against the valid-pixel counts `sat` (ValidCounts::data(), mod
// 65536: a rectangle of more pixels than ValidCounts::kExact is neither out
// nor in by its counts):
// - out (0): every corner behind the camera; or in front by more than 0.1 m
//   (the box then projects into the hull of its corners') with no valid
//   pixel in pixel_rect's u0..u1 x v0..v1 (clamped to the image): a voxel
//   there is out of view, or its nearest pixel has no depth and the pixel
//   quad under it no corner with depth (no triangle, no hit), and no valid
//   pixel's back-projection lands in the block (no surface voxel);
// - in (1): inside the image with every pixel of pixel_rect's nearest
//   rectangle valid (each voxel's nearest pixel has depth: 0, 1 or -1);
// - kUndecided, or kUndecidedNear when a corner is at most 0.1 m in front.
// BoundsTest's decisions for this rule, with exact counts in place of the
// pyramid's supersets and tighter rectangles (T, not T widened by a pixel,
// for out; N, not T, for in). detail::observed_row_avx512 is the same, lane
// by lane, with hardware gathers. g++ 12 leaves this loop scalar: it cannot
// emulate gathers of 16-bit elements (-fopt-info-vec-all; with the 32-bit
// table it vectorised, gathers emulated element by element).
__attribute__((target_clones("arch=x86-64-v4", "default"), optimize("no-trapping-math"))) void observed_row(
    const float* const* zr, const float* const* ur, const float* const* vr, int n, int w, int h,
    const uint16_t* __restrict sat, uint8_t* __restrict out) {
  const float *z0 = zr[0], *z1 = zr[1], *z2 = zr[2], *z3 = zr[3];
  const float *u0p = ur[0], *u1p = ur[1], *u2p = ur[2], *u3p = ur[3];
  const float *v0p = vr[0], *v1p = vr[1], *v2p = vr[2], *v3p = vr[3];
  const int32_t sw = w + 1;
  constexpr float m = detail::kBoundsMarginPx;
#pragma omp simd
  for (int i = 0; i < n; ++i) {
    const float zlo = mn(mn(mn(z0[i], z0[i + 1]), mn(z1[i], z1[i + 1])), mn(mn(z2[i], z2[i + 1]), mn(z3[i], z3[i + 1])));
    const float zhi = mx(mx(mx(z0[i], z0[i + 1]), mx(z1[i], z1[i + 1])), mx(mx(z2[i], z2[i + 1]), mx(z3[i], z3[i + 1])));
    const float ulo =
        mn(mn(mn(u0p[i], u0p[i + 1]), mn(u1p[i], u1p[i + 1])), mn(mn(u2p[i], u2p[i + 1]), mn(u3p[i], u3p[i + 1])));
    const float uhi =
        mx(mx(mx(u0p[i], u0p[i + 1]), mx(u1p[i], u1p[i + 1])), mx(mx(u2p[i], u2p[i + 1]), mx(u3p[i], u3p[i + 1])));
    const float vlo =
        mn(mn(mn(v0p[i], v0p[i + 1]), mn(v1p[i], v1p[i + 1])), mn(mn(v2p[i], v2p[i + 1]), mn(v3p[i], v3p[i + 1])));
    const float vhi =
        mx(mx(mx(v0p[i], v0p[i + 1]), mx(v1p[i], v1p[i + 1])), mx(mx(v2p[i], v2p[i + 1]), mx(v3p[i], v3p[i + 1])));
    const PixelRect r = pixel_rect(ulo, uhi, vlo, vhi, w, h);
    // The quads' corners, clamped to the image (empty when it misses it).
    const int a0 = r.u0 > 0 ? r.u0 : 0, a1 = r.u1 < w - 1 ? r.u1 : w - 1;
    const int b0 = r.v0 > 0 ? r.v0 : 0, b1 = r.v1 < h - 1 ? r.v1 : h - 1;
    // (Conditions as 0/1 integers combined with & and |: && and || between
    // comparisons of different types do not vectorise.)
    const int32_t hits = int32_t(a0 <= a1) & int32_t(b0 <= b1);
    // Every index clamped into the table whether or not it is used (32-bit,
    // no selects of addresses: the loads then gather).
    const int32_t ia0 = a0 < w ? a0 : w, ia1 = a1 + 1 > 0 ? a1 + 1 : 0, ib0 = (b0 < h ? b0 : h) * sw,
                  ib1 = (b1 + 1 > 0 ? b1 + 1 : 0) * sw;
    const int32_t any = (sat[ib1 + ia1] - sat[ib0 + ia1] - sat[ib1 + ia0] + sat[ib0 + ia0]) & 0xFFFF;
    const int32_t any_exact = int32_t((a1 - a0 + 1) * (b1 - b0 + 1) <= ValidCounts::kExact);
    // The nearest pixels, when inside the image (then nu0, nv0 >= 0, nu1 <= w - 1
    // and nv1 <= h - 1; clamped all the same).
    const int32_t inside = int32_t(ulo - m >= 0.0f) & int32_t(vlo - m >= 0.0f) & int32_t(uhi + m <= float(w - 1)) &
                           int32_t(vhi + m <= float(h - 1));
    const int c1 = r.nu1 < w - 1 ? r.nu1 : w - 1, d1 = r.nv1 < h - 1 ? r.nv1 : h - 1;
    const int32_t e0 = r.nu0 > 0 ? (r.nu0 < w ? r.nu0 : w) : 0, f0 = r.nv0 > 0 ? (r.nv0 < h ? r.nv0 : h) : 0;
    const int32_t ic0 = e0, ic1 = c1 + 1 > 0 ? c1 + 1 : 0, id0 = f0 * sw, id1 = (d1 + 1 > 0 ? d1 + 1 : 0) * sw;
    const int32_t all = (sat[id1 + ic1] - sat[id0 + ic1] - sat[id1 + ic0] + sat[id0 + ic0]) & 0xFFFF;
    const int32_t area = (c1 - r.nu0 + 1) * (d1 - r.nv0 + 1);
    const int32_t full = inside & int32_t(area <= ValidCounts::kExact) & int32_t(all == area);
    const int32_t behind = int32_t(zhi < detail::kBehindZ), near = int32_t(!(zlo > detail::kFrontZ));
    const int32_t off_image = int32_t(uhi < -0.5f - m) | int32_t(vhi < -0.5f - m) | int32_t(ulo > float(w) - 0.5f + m) |
                              int32_t(vlo > float(h) - 0.5f + m);
    const int32_t none = off_image | (hits ^ 1) | (any_exact & int32_t(any == 0));
    const int32_t verdict = behind ? 0 : near ? int32_t(kUndecidedNear) : none ? 0 : full ? 1 : int32_t(kUndecided);
    out[i] = uint8_t(verdict);
  }
}

// The region rule on an interval [lo, hi] of possible block sums: 1 holds for
// every sum in it, 0 for none, -1 undecided.
int decide_sum(BlockRule rule, int64_t lo, int64_t hi, int64_t n3) {
  const int64_t a = -n3, b = rule == BlockRule::scored ? n3 - 1 : n3;
  if (hi < a || lo > b) return 0;
  if (lo >= a && hi <= b) return 1;
  return -1;
}

// Bytes of surface bits a block of n3 voxels holds (RegionBuffers::surface):
// one bit per voxel, at least a byte.
constexpr int64_t surface_bytes_per_block(int64_t n3) { return n3 / 8 > 1 ? n3 / 8 : 1; }

// Groups of kBlockGroup^3 blocks are tested as one box first. Where the box
// gets one code (verdict), so does every block in it: a block's voxel centres
// are among the box's, its bounds lie inside the box's (up to the float
// rounding of the corners, far inside the margins), and the tests read a
// subset of the box's pixels for a smaller rectangle, so the box's verdict
// holds for the block. (Testing a block of a settled group again, as the
// vectors of 16 do, may leave it undecided instead: also safe.)
constexpr int kBlockGroup = 4;

// block_region's verdicts by validity (the observed rule, no room) for every
// block of bg into mask (bg's order): 0, 1, kUndecided or kUndecidedNear.
// The groups first, from every kBlockGroup-th block corner, then the blocks
// of every vector of 16 (4 groups) that holds an undecided group
// (observed_row); of those left undecided, the ones whose sample voxel (f / 2,
// f / 2, f / 2) has a nearest pixel with depth are in (that voxel is 0, 1 or
// -1). The corners come from `corners` where a test reads them. Returns the
// kUndecidedNear blocks and the blocks tested one by one. group_lattice,
// group_verdict: the caller's buffers.
struct ValidityVerdicts {
  int64_t near = 0, tested = 0;
};

// The block corners' camera z, u and v from the pose (lattice_row), for the
// tests that compute them where they read them instead of keeping the whole
// lattice (by validity).
struct CornerRows {
  int f;
  float unit;
  const float* pose;
  const float* origin;
  const Intrinsics* in;
  void operator()(int k, int j, int i0, int n, float* z, float* u, float* v) const {
    lattice_row(k, j, i0, n, f, unit, pose, origin, *in, z, u, v);
  }
};

ValidityVerdicts verdicts_by_validity(const CornerRows& corners, GridDims bg, const VoxelGeometry& geo,
                                      const ValidCounts& counts, std::vector<float>& group_lattice,
                                      std::vector<uint8_t>& group_verdict, uint8_t* mask) {
  const int w = geo.w, h = geo.h, f = corners.f;
  constexpr int kGroup = kBlockGroup;
  const GridDims gg{(bg.x + kGroup - 1) / kGroup, (bg.y + kGroup - 1) / kGroup, (bg.z + kGroup - 1) / kGroup};
  const int lx = bg.x + 1, ly = bg.y + 1;
  const bool avx512 = detail::block_codes_available();
  // Verdicts of n blocks into out from the lattice rows holding their
  // corners (c: +z plane c >> 1, +y row c & 1; block i's corners are i and
  // i + 1 of each).
  const auto verdicts = [&](const float* const* zr, const float* const* ur, const float* const* vr, int n,
                            uint8_t* out) {
    if (avx512) detail::observed_row_avx512(zr, ur, vr, n, w, h, counts.data(), out);
    else observed_row(zr, ur, vr, n, w, h, counts.data(), out);
  };
  // The groups' corners: every kGroup-th lattice point, the last one of
  // each axis where the grid ends inside a group (from the lattice rows
  // through them).
  const int gx = gg.x + 1, gy = gg.y + 1, gz = gg.z + 1;
  const size_t gcorners = size_t(gx) * size_t(gy) * size_t(gz);
  std::vector<float>& gl = group_lattice;
  gl.resize(3 * gcorners);
  std::vector<uint8_t>& gv = group_verdict;
  gv.resize(size_t(gg.count()));
  int64_t n_near = 0, n_tested = 0;
  // The blocks' corners are computed row by row where a vector needs them,
  // into two planes per thread (plane k in slot k % 2), kept while the
  // thread's rows (static: consecutive) read them: a row of blocks reads the
  // rows by and by + 1 of the planes bz and bz + 1.
  thread_local std::vector<float> row_storage;
  thread_local std::vector<int> row_plane;
#pragma omp parallel reduction(+ : n_near, n_tested)
  {
    std::vector<float>& rows = row_storage;
    std::vector<int>& plane_of = row_plane;  // per slot: the plane its rows hold, -1 none
    rows.resize(size_t(2 * ly) * 3 * size_t(lx));
    plane_of.assign(size_t(2 * ly), -1);
    // The groups' corners (through the first slot) and verdicts.
#pragma omp for schedule(static)
    for (int r = 0; r < gy * gz; ++r) {
      const int j = r % gy, k = r / gy;
      float* t = rows.data();
      corners(std::min(k * kGroup, bg.z), std::min(j * kGroup, bg.y), 0, lx, t, t + lx, t + 2 * lx);
      for (int i = 0; i < gx; ++i) {
        const size_t from = size_t(std::min(i * kGroup, bg.x));
        const size_t to = size_t(r) * size_t(gx) + size_t(i);
        gl[to] = t[from], gl[gcorners + to] = t[lx + from], gl[2 * gcorners + to] = t[2 * lx + from];
      }
    }
#pragma omp for schedule(static)
    for (int r = 0; r < gg.y * gg.z; ++r) {
      const int j = r % gg.y, k = r / gg.y;
      const float* zr[4];
      const float* ur[4];
      const float* vr[4];
      for (int c = 0; c < 4; ++c) {
        const size_t row = (size_t(k + (c >> 1)) * size_t(gy) + size_t(j + (c & 1))) * size_t(gx);
        zr[c] = gl.data() + row, ur[c] = gl.data() + gcorners + row, vr[c] = gl.data() + 2 * gcorners + row;
      }
      verdicts(zr, ur, vr, gg.x, gv.data() + size_t(gg.index(0, j, k)));
    }
    const auto row = [&](int j, int k) -> float* {
      const size_t slot = size_t(k % 2) * size_t(ly) + size_t(j);
      float* r = rows.data() + slot * 3 * size_t(lx);
      if (plane_of[slot] != k) corners(k, j, 0, lx, r, r + lx, r + 2 * lx), plane_of[slot] = k;
      return r;
    };
#pragma omp for schedule(static)
    for (int r = 0; r < bg.y * bg.z; ++r) {
      const int by = r % bg.y, bz = r / bg.y;
      uint8_t* out = mask + size_t(bg.index(0, by, bz));
      const uint8_t* g_row = gv.data() + size_t(gg.index(0, by / kGroup, bz / kGroup));
      static_assert(16 % kGroup == 0, "a vector's blocks are whole groups");
      const float* zr[4] = {nullptr, nullptr, nullptr, nullptr};
      const float* ur[4];
      const float* vr[4];
      for (int i0 = 0; i0 < bg.x; i0 += 16) {
        const int n = std::min(16, bg.x - i0);
        bool settled = true;
        for (int q = i0 / kGroup; q <= (i0 + n - 1) / kGroup; ++q) settled &= g_row[q] < kUndecided;
        if (settled) {
          for (int bx = i0; bx < i0 + n; ++bx) out[bx] = g_row[bx / kGroup];
          continue;
        }
        if (!zr[0])
          for (int c = 0; c < 4; ++c) {
            const float* p = row(by + (c & 1), bz + (c >> 1));
            zr[c] = p, ur[c] = p + lx, vr[c] = p + 2 * lx;
          }
        const float* zi[4] = {zr[0] + i0, zr[1] + i0, zr[2] + i0, zr[3] + i0};
        const float* ui[4] = {ur[0] + i0, ur[1] + i0, ur[2] + i0, ur[3] + i0};
        const float* vi[4] = {vr[0] + i0, vr[1] + i0, vr[2] + i0, vr[3] + i0};
        verdicts(zi, ui, vi, n, out + i0);
        n_tested += n;
        // The undecided ones: in when their sample voxel's nearest pixel has
        // depth (about half of them on the NYU frame).
        if (avx512) {
          detail::observed_sample_avx512(geo, i0, n, by, bz, f, out + i0);
        } else {
          for (int bx = i0; bx < i0 + n; ++bx) {
            if (out[bx] < kUndecided) continue;
            float dir[3];
            bool dn_valid = false;
            geo.code(bx * f + f / 2, by * f + f / 2, bz * f + f / 2, dir, dn_valid);
            if (dn_valid) out[bx] = 1;
          }
        }
      }
      for (int bx = 0; bx < bg.x; ++bx) n_near += out[bx] == kUndecidedNear;
    }
  }
  return ValidityVerdicts{n_near, n_tested};
}

// block_region's per-call buffers (one set per calling thread, kept between
// calls).
struct RegionBuffers {
  // The buffers of a megabyte and more on huge pages (engine::ScratchAlloc:
  // a single-frame run touches them once).
  engine::ScratchVector<int32_t> pixel_voxel;  // each pixel's surface voxel: index in its block, -1 = none
  engine::ScratchVector<uint8_t> surface;      // surface bits, block by block (bytes_per_block each)
  std::vector<uint8_t> block_surface, quads;
  std::vector<uint16_t> n_outside, n_above;
  engine::ScratchVector<float> lattice;  // camera z, u, v of the block corners
  engine::ScratchVector<int32_t> block_sum;
  std::vector<Ray> rays;
  std::vector<RayHit> hits;
  std::vector<uint32_t> which;
  DepthPyramid pyramid;
  ValidCounts valid_counts;
  std::vector<float> group_lattice;     // by validity: the groups' corners (z, u, v planes)
  std::vector<uint8_t> group_verdict;   // and their verdicts
};

// Per block of f^3 voxels of the room's grid: its voxels outside the room
// (label 255, code -4) and those inside it above the ceiling row (-5). The
// labels are read plane by plane (a z plane is contiguous: one sequential
// stream per slab of blocks, which the prefetchers follow; block by block the
// reads were 16 short streams), counted per voxel column x into a slab's
// table of block rows, then summed over each block's f columns. This is
// bound by reading the labels: AVX-512 rows and sums measured no faster.
void count_room_voxels(const LabelVolume& labels, int f, GridDims bg, int ceil_y, std::vector<uint16_t>& n_outside,
                       std::vector<uint16_t>& n_above) {
  const GridDims g = labels.dims;
  const uint8_t* L = labels.data.data();
#pragma omp parallel
  {
    // Per block row by and voxel column x: the slab's counts so far (at most
    // f^2 <= 64 each: bytes).
    const size_t stride = size_t(g.x);  // a block row's columns
    std::vector<uint8_t> c255(size_t(bg.y) * stride), cab(size_t(bg.y) * stride);
#pragma omp for schedule(static)
    for (int bz = 0; bz < bg.z; ++bz) {
      std::fill(c255.begin(), c255.end(), 0);
      std::fill(cab.begin(), cab.end(), 0);
      for (int dz = 0; dz < f; ++dz)
        for (int y = 0; y < g.y; ++y) {
          const uint8_t* row = L + g.index(0, y, bz * f + dz);
          uint8_t* a = c255.data() + size_t(y / f) * stride;
          if (y > ceil_y) {
            uint8_t* b = cab.data() + size_t(y / f) * stride;
            for (int x = 0; x < g.x; ++x) {
              const uint8_t out = row[x] == 255;
              a[x] += out;
              b[x] += uint8_t(1 - out);
            }
          } else {
            for (int x = 0; x < g.x; ++x) a[x] += uint8_t(row[x] == 255);
          }
        }
      for (int by = 0; by < bg.y; ++by) {
        const uint8_t* a = c255.data() + size_t(by) * stride;
        const uint8_t* b = cab.data() + size_t(by) * stride;
        for (int bx = 0; bx < bg.x; ++bx) {
          int na = 0, nb = 0;
          for (int dx = 0; dx < f; ++dx) {
            na += a[bx * f + dx];
            nb += b[bx * f + dx];
          }
          const size_t bi = size_t(bg.index(bx, by, bz));
          n_outside[bi] = uint16_t(na);
          n_above[bi] = uint16_t(nb);
        }
      }
    }
  }
}

struct SurfaceCounts {
  int64_t valid = 0;   // pixels with a valid depth
  int64_t inside = 0;  // of them, those whose surface voxel lies in the room (with labels)
};

// The surface voxel of every pixel as a bit (block by block, bytes_per_block
// bytes a block of f^3 voxels) and per block whether it holds one: the same
// float operations as compute_mask_codes; and the counts of the room
// agreement check (compute_eval_codes') on the same points.
SurfaceCounts mark_surface_voxels(const DepthImage& depth, const Intrinsics& in, const Pose& pose,
                                  const std::array<float, 3>& origin, float unit, GridDims g, int f,
                                  const LabelVolume* labels, const std::vector<uint16_t>& n_outside,
                                  engine::ScratchVector<int32_t>& pixel_voxel, engine::ScratchVector<int32_t>& pixel_block,
                                  engine::ScratchVector<uint8_t>& surface, std::vector<uint8_t>& block_surface) {
  const int w = depth.width, h = depth.height;
  const GridDims bg{g.x / f, g.y / f, g.z / f};
  const int64_t n3 = int64_t(f) * f * f, bytes_per_block = surface_bytes_per_block(n3);
  int64_t valid = 0, inside = 0;
  int n3_shift = 0;  // n3 = 2^n3_shift (f is 1, 2, 4 or 8)
  while ((int64_t(1) << n3_shift) < n3) ++n3_shift;
  const bool avx512 = detail::block_codes_available();  // the runs by compress-stores (compact_runs_avx512)
#pragma omp parallel for schedule(static) reduction(+ : valid, inside)
  for (int v = 0; v < h; ++v) {
    const float* row = depth.metres.data() + size_t(v) * size_t(w);
    int32_t* loc = pixel_voxel.data() + size_t(v) * size_t(w);
    int32_t* blk = pixel_block.data() + size_t(v) * size_t(w);
    surface_row(0, w, v, row, in.fx, in.fy, in.cx, in.cy, pose.data(), origin.data(), unit, g, f, loc, blk);
    // Neighbouring pixels mostly share a voxel: the row's runs of pixels in
    // one voxel are compacted first, branch-free and in place (loc[j]: the
    // run's voxel as b * n3 + i, or -1; blk[j]: its first pixel; n <= u, so
    // nothing is overwritten before it is read).
    int n = 0;
    int32_t nvalid = 0;
    if (avx512) {
      n = detail::compact_runs_avx512(row, w, n3_shift, loc, blk, nvalid);
    } else {
      int32_t prev = -2;
      for (int u = 0; u < w; ++u) {
        nvalid += int32_t(valid_depth(row[u]));
        const int32_t i = loc[u];
        const int32_t key = i < 0 ? -1 : blk[u] * int32_t(n3) + i;
        loc[n] = key;
        blk[n] = u;
        n += int(key != prev);
        prev = key;
      }
    }
    valid += nvalid;
    // Then one atomic or per run, only for a bit not set yet (the same bits
    // whatever the threads' order).
    for (int j = 0; j < n; ++j) {
      const int32_t key = loc[j];
      if (key < 0) continue;
      const int64_t b = key >> n3_shift;
      const int i = key & int32_t(n3 - 1);
      const int64_t count = (j + 1 < n ? blk[j + 1] : w) - blk[j];
      uint8_t* byte = surface.data() + size_t(b * bytes_per_block + (i >> 3));
      const uint8_t bit = uint8_t(1u << (i & 7));
      if (!(__atomic_load_n(byte, __ATOMIC_RELAXED) & bit)) __atomic_fetch_or(byte, bit, __ATOMIC_RELAXED);
      if (!__atomic_load_n(&block_surface[size_t(b)], __ATOMIC_RELAXED))
        __atomic_store_n(&block_surface[size_t(b)], uint8_t(1), __ATOMIC_RELAXED);
      if (labels) {  // the label is read only in blocks partly outside the room
        const int64_t no = n_outside[size_t(b)];
        if (no == n3) continue;
        if (no == 0) {
          inside += count;
          continue;
        }
        const int64_t bxi = b % bg.x, byi = (b / bg.x) % bg.y, bzi = b / (int64_t(bg.x) * bg.y);
        const int lx0 = i % f, ly0 = (i / f) % f, lz0 = i / (f * f);
        if (labels->data[size_t(g.index(int(bxi) * f + lx0, int(byi) * f + ly0, int(bzi) * f + lz0))] != 255)
          inside += count;
      }
    }
  }
  return SurfaceCounts{valid, inside};
}

// The camera z, u and v bounds of a box from its 8 corners' (indices into
// the lattice planes Z, U, V).
struct CornerHull {
  float zlo, zhi, ulo, uhi, vlo, vhi;
};
CornerHull corner_hull(const float* Z, const float* U, const float* V, const size_t* corner) {
  const float inf = std::numeric_limits<float>::infinity();
  CornerHull b{inf, -inf, inf, -inf, inf, -inf};
  for (int k = 0; k < 8; ++k) {
    const size_t i = corner[k];
    b.zlo = std::min(b.zlo, Z[i]), b.zhi = std::max(b.zhi, Z[i]);
    b.ulo = std::min(b.ulo, U[i]), b.uhi = std::max(b.uhi, U[i]);
    b.vlo = std::min(b.vlo, V[i]), b.vhi = std::max(b.vhi, V[i]);
  }
  return b;
}
// Camera z bounds with a margin far above the float error of the per-voxel
// arithmetic (and of the corners' rounding): every voxel (and point) of the
// box lies between depth_below(zlo) and depth_above(zhi).
inline float depth_below(float zlo) { return zlo * (1.0f - 1e-5f) - 1e-4f; }
inline float depth_above(float zhi) { return zhi * (1.0f + 1e-5f) + 1e-4f; }

// Whether every voxel centre inside the box with these 8 corners (camera z,
// u, v each) gets one code c from compute_mask_codes' pass 1 or from a ray
// (surface and room aside): all behind the camera or out of the image (-3),
// all nearer than every valid depth around their projections with no pixel
// missing there (1), all farther (-1), or no valid pixel near them at all
// (-2: no triangle can be hit, since every quad containing a projected
// point has its corners within one pixel of it, and the nearest pixel has
// no depth). The corners bound the centres (linear-fractional projection:
// extremes at vertices); the margins are far above the float error.
// all_valid: the centres are in front of the camera and project inside the
// image next to valid pixels only, so that each gets 0, 1 or -1.
struct BoundsTest {
  const DepthPyramid& pyramid;
  const float *Z, *U, *V;  // the lattice's planes
  int w, h;
  static constexpr float margin_px = detail::kBoundsMarginPx;
  bool operator()(const size_t* corner, float& c, bool& all_valid) const {
    all_valid = false;
    const CornerHull b = corner_hull(Z, U, V, corner);
    const float zlo = b.zlo, zhi = b.zhi, ulo = b.ulo, uhi = b.uhi, vlo = b.vlo, vhi = b.vhi;
    if (zhi < detail::kBehindZ) {
      c = mask_code::out_of_view;
      return true;
    }
    if (!(zlo > detail::kFrontZ)) return false;
    if (uhi < -0.5f - margin_px || vhi < -0.5f - margin_px || ulo > float(w) - 0.5f + margin_px ||
        vlo > float(h) - 0.5f + margin_px) {
      c = mask_code::out_of_view;
      return true;
    }
    if (!(ulo - margin_px >= 0.0f && vlo - margin_px >= 0.0f && uhi + margin_px <= float(w - 1) &&
          vhi + margin_px <= float(h - 1)))
      return false;
    // Every bound is in [0, w - 1] or [0, h - 1] here: floor is the int
    // conversion (std::floor is a libm call in the baseline x86-64 build).
    const int u0 = int(ulo - margin_px), v0 = int(vlo - margin_px);
    const int u1 = std::min(int(uhi + margin_px) + 1, w - 1), v1 = std::min(int(vhi + margin_px) + 1, h - 1);
    const DepthPyramid::Summary q = pyramid.query(u0, v0, u1, v1);
    all_valid = q.all;
    if (q.all && depth_above(zhi) < q.lo) {
      c = mask_code::free_space;
      return true;
    }
    if (q.all && depth_below(zlo) > q.hi) {
      c = mask_code::occluded;
      return true;
    }
    if (!q.any) {
      const DepthPyramid::Summary q1 =
          pyramid.query(std::max(u0 - 1, 0), std::max(v0 - 1, 0), std::min(u1 + 1, w - 1), std::min(v1 + 1, h - 1));
      if (!q1.any) {
        c = mask_code::missing_depth;
        return true;
      }
    }
    return false;
  }
};

}  // namespace

namespace {

// block_region's blocks left to decide among n <= 64 consecutive blocks of a
// row, as bits: with `verdicts` (by validity) those undecided (kUndecided or
// kUndecidedNear); otherwise those the room does not put out: any voxel
// active (observed), or (scored) a sum that can reach -n3: -4 nout - 5 nab +
// nact >= -n3, i.e. 5 nout + 6 nab <= 2 n3. This is the room's whole
// verdict: its lowest sum, -4 nout - 5 nab - 3 nact, is below -n3 for every
// block, so the room never puts one in (decide_sum over the room's bounds is
// 0 for the others, -1 for these). SSE2 (every x86-64) 8 or 16 at a time, the
// rest one by one.
uint64_t open_blocks(const uint8_t* verdicts, const uint16_t* n_out, const uint16_t* n_ab, int n, bool observed,
                     int64_t n3) {
  uint64_t bits = 0;
  int q = 0;
  if (verdicts) {
    const __m128i one = _mm_set1_epi8(1);  // verdicts are 0..3: kUndecided and kUndecidedNear are > 1
    for (; q + 16 <= n; q += 16) {
      const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(verdicts + q));
      bits |= uint64_t(uint32_t(_mm_movemask_epi8(_mm_cmpgt_epi8(v, one)))) << q;
    }
    for (; q < n; ++q) bits |= uint64_t(verdicts[q] >= kUndecided) << q;
    return bits;
  }
  // 16-bit lanes: counts <= n3 <= 512, so 6 * 512 + 5 * 512 fits.
  const __m128i k5 = _mm_set1_epi16(5), k6 = _mm_set1_epi16(6), all = _mm_set1_epi16(short(n3)),
                lim = _mm_set1_epi16(short(2 * n3 + 1));
  for (; q + 8 <= n; q += 8) {
    const __m128i o = _mm_loadu_si128(reinterpret_cast<const __m128i*>(n_out + q));
    const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(n_ab + q));
    const __m128i open = observed ? _mm_cmplt_epi16(_mm_add_epi16(o, a), all)  // nact != 0
                                  : _mm_cmplt_epi16(_mm_add_epi16(_mm_mullo_epi16(o, k5), _mm_mullo_epi16(a, k6)), lim);
    bits |= uint64_t(uint32_t(_mm_movemask_epi8(_mm_packs_epi16(open, _mm_setzero_si128())) & 0xFF)) << q;
  }
  for (; q < n; ++q) {
    const int64_t nout = n_out[q], nab = n_ab[q];
    bits |= uint64_t(observed ? nout + nab != n3 : 5 * nout + 6 * nab <= 2 * n3) << q;
  }
  return bits;
}

}  // namespace

LabelVolume block_region(const DepthImage& depth, const Intrinsics& in, const Pose& pose,
                         const std::array<float, 3>& origin, const LabelVolume* labels, int factor, BlockRule rule,
                         const MaskOptions& o) {
  Laps laps(o.timings);
  check_inputs(depth, in, pose, origin, o);
  const std::string who = label_for(o);
  const GridDims g = o.dims;
  if (labels && (!(labels->dims == g) || labels->data.size() != size_t(g.count())))
    fail(who, "ground truth is " + dims_text(labels->dims) + ", expected " + dims_text(g));
  const int f = factor;
  if ((f != 1 && f != 2 && f != 4 && f != 8) || g.x % f || g.y % f || g.z % f)
    fail(who, "cannot decide " + std::to_string(f) + "^3 blocks of a " + dims_text(g) +
                  " grid (the factor must be 1, 2, 4 or 8 and divide every side)");
  const GridDims bg{g.x / f, g.y / f, g.z / f};
  const int64_t n3 = int64_t(f) * f * f;
  const bool observed = rule == BlockRule::observed;
  const int w = depth.width, h = depth.height;
  const float unit = o.voxel_size;
  const VoxelGeometry geo(depth, in, pose, origin, unit);
  laps.lap(&MaskTimings::checks);

  // Per-call buffers, kept by this thread between calls (no fresh pages per
  // frame). (Plain references, so that the OpenMP threads below use this
  // thread's buffers.)
  thread_local RegionBuffers buffers;
  engine::ScratchVector<int32_t>& pixel_voxel = buffers.pixel_voxel;
  engine::ScratchVector<uint8_t>& surface = buffers.surface;
  std::vector<uint8_t>& block_surface = buffers.block_surface;
  std::vector<uint16_t>& n_outside = buffers.n_outside;
  std::vector<uint16_t>& n_above = buffers.n_above;
  engine::ScratchVector<float>& lattice = buffers.lattice;
  DepthPyramid& pyramid = buffers.pyramid;
  // Without ground truth the observed region needs neither the depth bounds
  // nor, for most blocks, the surface voxels: a block is settled from the
  // validity of the pixels its projection covers (valid-pixel counts, exact
  // for rectangles of up to ValidCounts::kExact pixels), and only a block
  // that its voxels' own codes leave open looks for a surface voxel among the
  // pixels it covers.
  const bool by_validity = observed && !labels;
  // One bit per voxel, block-major (a block's bits in bytes_per_block bytes):
  // 1/8 of the grid's bytes, and a block's bits share a cache line.
  const int64_t bytes_per_block = surface_bytes_per_block(n3);
  engine::ScratchVector<int32_t>& pixel_block = buffers.block_sum;  // reused below for the sums
  const auto surface_buffers = [&] {
    pixel_voxel.resize(size_t(w) * size_t(h));
    pixel_block.resize(std::max(size_t(w) * size_t(h), size_t(bg.count())));
    surface.assign(size_t(bg.count() * bytes_per_block), 0);
    block_surface.assign(size_t(bg.count()), 0);
  };
  if (by_validity) pixel_block.resize(size_t(bg.count()));
  else surface_buffers();
  laps.lap(&MaskTimings::buffers);

  // The room: the ceiling row, and per block the voxels outside the room (-4)
  // and inside it above the ceiling (-5).
  // (Not read by validity: no room.)
  const int ceil_y = labels ? ceiling_row(*labels) : g.y - 1;
  if (!by_validity) {
    n_outside.assign(size_t(bg.count()), 0);
    n_above.assign(size_t(bg.count()), 0);
  }
  if (labels) count_room_voxels(*labels, f, bg, ceil_y, n_outside, n_above);
  laps.lap(&MaskTimings::room);

  // Surface voxels (as compute_mask_codes: the same float operations), and the
  // room-agreement check of compute_eval_codes on the same points.
  bool surface_bits = !by_validity;
  const auto surface_marks = [&] {
    return mark_surface_voxels(depth, in, pose, origin, unit, g, f, labels, n_outside, pixel_voxel, pixel_block,
                               surface, block_surface);
  };
  if (surface_bits) {
    const SurfaceCounts sc = surface_marks();
    if (labels && o.min_room_agreement > 0)
      check_room_agreement(who, sc.valid > 0 ? double(sc.inside) / double(sc.valid) : 0.0, o.min_room_agreement);
  }
  laps.lap(&MaskTimings::surface);

  // Block corners in the camera (lattice_row, float; the tests below keep
  // margins far above its error and the per-voxel arithmetic's).
  // (By validity each test computes the corners it reads: CornerRows.)
  const int lx = bg.x + 1, ly = bg.y + 1, lz = bg.z + 1;
  const size_t corners = by_validity ? 0 : size_t(lx) * size_t(ly) * size_t(lz);
  lattice.resize(corners * 3);
  const float *Z = lattice.data(), *U = Z + corners, *V = U + corners;
  const CornerRows corner_rows{f, unit, pose.data(), origin.data(), &in};
  if (!by_validity) {
#pragma omp parallel for schedule(static)
    for (int k = 0; k < lz; ++k)
      for (int j = 0; j < ly; ++j) {
        const size_t row = (size_t(k) * size_t(ly) + size_t(j)) * size_t(lx);
        corner_rows(k, j, 0, lx, lattice.data() + row, lattice.data() + corners + row,
                    lattice.data() + 2 * corners + row);
      }
  }
  // The lattice index of corner c (bit 0: +x, 1: +y, 2: +z) of the box of
  // blocks [x0, x1) x [y0, y1) x [z0, z1).
  const auto corner_index = [lx, ly](const int* x, const int* y, const int* z, int c) {
    return (size_t(z[c >> 2 & 1]) * size_t(ly) + size_t(y[c >> 1 & 1])) * size_t(lx) + size_t(x[c & 1]);
  };
  if (by_validity) buffers.valid_counts.build(depth);
  else pyramid.build(depth);
  laps.lap(&MaskTimings::classify);

  // Every block: decided from bounds where possible, else voxel by voxel
  // (compute_mask_codes' pass 1); what is still open then waits for its rays.
  struct Open {
    uint32_t block;
    int32_t known;  // sum of the codes decided so far
  };
  thread_local std::vector<std::vector<Open>> open_storage;
  thread_local std::vector<std::vector<PendingRay>> pending_storage;
  std::vector<std::vector<Open>>& open_by_slab = open_storage;
  std::vector<std::vector<PendingRay>>& pending_by_slab = pending_storage;
  open_by_slab.resize(size_t(bg.z));
  pending_by_slab.resize(size_t(bg.z));
  LabelVolume mask(bg, 0);
  const uint8_t* L = labels ? labels->data.data() : nullptr;
  int64_t n_tested = 0, n_by_voxel = 0, n_analytic = 0;  // MaskTimings' block counts
  const ValidCounts& valid_counts = buffers.valid_counts;

  // Groups of kGroup^3 blocks are tested as one box first (kBlockGroup).
  constexpr int kGroup = kBlockGroup;
  const GridDims gg{(bg.x + kGroup - 1) / kGroup, (bg.y + kGroup - 1) / kGroup, (bg.z + kGroup - 1) / kGroup};

  // By validity: the verdicts, or kUndecided / kUndecidedNear, into the mask.
  int64_t n_near = 0;
  if (by_validity) {
    const ValidityVerdicts v = verdicts_by_validity(corner_rows, bg, geo, valid_counts, buffers.group_lattice,
                                                    buffers.group_verdict, mask.data.data());
    n_near = v.near, n_tested = v.tested;
    // A block within 0.1 m of the camera plane: its corners' projection does
    // not bound its voxels', so the surface voxels are marked for all.
    if (n_near > 0) {
      laps.lap(&MaskTimings::classify);
      surface_buffers();
      surface_marks();
      surface_bits = true;
      laps.lap(&MaskTimings::surface);
    }
  }
  // The bounds test of a box of blocks (BoundsTest above). On the other path
  // (a room, or a scored rule) the groups get BoundsTest; with the observed
  // rule, a box whose voxels can only be 0, 1 or -1 (all_valid) settles its
  // blocks as well.
  const BoundsTest uniform{pyramid, Z, U, V, w, h};
  struct GroupTest {
    bool one = false, all_valid = false;
    float code = 0.0f;
  };
  thread_local std::vector<GroupTest> group_storage;
  std::vector<GroupTest>& groups = group_storage;
  if (!by_validity) {
    groups.assign(size_t(gg.count()), GroupTest{});
#pragma omp parallel for schedule(static)
    for (int64_t k = 0; k < gg.count(); ++k) {
      const int gxi = int(k % gg.x), gyi = int((k / gg.x) % gg.y), gzi = int(k / (int64_t(gg.x) * gg.y));
      const int x[2] = {gxi * kGroup, std::min(gxi * kGroup + kGroup, bg.x)};
      const int y[2] = {gyi * kGroup, std::min(gyi * kGroup + kGroup, bg.y)};
      const int z[2] = {gzi * kGroup, std::min(gzi * kGroup + kGroup, bg.z)};
      size_t cs[8];
      for (int c = 0; c < 8; ++c) cs[c] = corner_index(x, y, z, c);
      GroupTest& t = groups[size_t(k)];
      t.one = uniform(cs, t.code, t.all_valid);
    }
  }
  // Blocks of 4^3 voxels go through the AVX-512 evaluation where the CPU has it.
  const bool avx512 = detail::block_codes_available();
  const bool simd = f == 4 && avx512;
#pragma omp parallel
  {
    std::vector<PendingRay> mine;
    thread_local std::vector<int32_t> row_voxel, row_block;  // has_surface's, sized on first use
    detail::BlockCodes bc;
    // Whether a surface voxel lies in block bi, without the surface bits (by
    // validity, no block near the camera plane): the pixels whose
    // back-projection can land in it are those its corners' projection
    // covers (a box in front of the camera projects into the hull of its
    // corners'), each through surface_row's arithmetic.
    const auto has_surface = [&](int bx, int by, int bz, int32_t bi) {
      // Its corners (c: bit 0 +x, bit 1 +y, bit 2 +z), two per lattice row.
      float cz[8], cu[8], cv[8];
      for (int c = 0; c < 8; c += 2) corner_rows(bz + (c >> 2), by + (c >> 1 & 1), bx, 2, cz + c, cu + c, cv + c);
      static constexpr size_t kCorners[8] = {0, 1, 2, 3, 4, 5, 6, 7};
      const CornerHull b = corner_hull(cz, cu, cv, kCorners);
      // A pixel's back-projection has its depth as camera z, inside the
      // corners' z range when it lands in the block.
      const float dlo = depth_below(b.zlo), dhi = depth_above(b.zhi);
      row_voxel.resize(size_t(w)), row_block.resize(size_t(w));
      const PixelRect r = pixel_rect(b.ulo, b.uhi, b.vlo, b.vhi, w, h);
      const int u0 = std::max(r.u0, 0), u1 = std::min(r.u1, w - 1), v0 = std::max(r.v0, 0), v1 = std::min(r.v1, h - 1);
      if (u0 > u1 || v0 > v1 || !valid_counts.any(u0, v0, u1, v1)) return false;
      for (int v = v0; v <= v1; ++v) {
        if (!valid_counts.any(u0, v, u1, v)) continue;
        // Only the pixels whose depth is in range go through surface_row.
        const float* row = depth.metres.data() + size_t(v) * size_t(w);
        int first = u1 + 1, last = u0 - 1;
        if (avx512) {  // (any block size)
          if (!detail::depth_span_avx512(row, u0, u1, dlo, dhi, first, last)) continue;
        } else {
          for (int u = u0; u <= u1; ++u)
            if (row[u] >= dlo && row[u] <= dhi) first = std::min(first, u), last = u;
          if (first > last) continue;
        }
        surface_row(first, last - first + 1, v, row, in.fx, in.fy, in.cx, in.cy, pose.data(), origin.data(), unit, g,
                    f, row_voxel.data(), row_block.data());
        for (int k = 0; k <= last - first; ++k)
          if (row_voxel[size_t(k)] >= 0 && row_block[size_t(k)] == bi) return true;
      }
      return false;
    };
    // Block bi's verdict from its voxels (compute_mask_codes' pass 1 and
    // analytic): 1, 0, or -1 with the block in `opens` and its rays in `pend`.
    const auto by_voxel = [&](size_t bi, int bx, int by, int bz, int64_t nout, bool all_valid, int64_t& analytic,
                              std::vector<Open>& opens, std::vector<PendingRay>& pend) {
      int64_t sum = 0, pv = 0, pi = 0;
      bool seen = false;
      mine.clear();
      // Only blocks that hold them read the room and the surface (the
      // 240-grid arrays: a cache miss per voxel row).
      const uint8_t* LL = nout > 0 ? L : nullptr;
      const bool any_surface = surface_bits && block_surface[bi] != 0;
      // Without the surface bits (observed only): asked once the voxels'
      // codes leave the block open, which a surface voxel settles.
      const auto surface_settles = [&] { return !surface_bits && has_surface(bx, by, bz, int32_t(bi)); };
      float rx[64], ry[64], rz[64], ru[64], rv[64];
      const int sx = bx * f, sy = by * f, sz = bz * f, side = f;
      // With all_valid (scored, no surface voxel): the first voxel not
      // free decides (sum < n3); `seen` then means "not free".
      const bool until_not_free = all_valid;
      // A voxel's code once known (pass 1 or analytic); kPending: its ray
      // gives -1 or 1, or -2 when it hits nothing and the nearest pixel
      // has no depth.
      const auto take = [&](float code, bool dn_valid, const PendingRay& p) {
        if (code == VoxelGeometry::kPending) {
          if (dn_valid) ++pv, seen |= observed;  // observed: it gets 1 or -1
          else ++pi, mine.push_back(p);
          if (!observed && dn_valid) mine.push_back(p);
          return;
        }
        sum += int64_t(code);
        seen |= until_not_free ? code != mask_code::free_space
                               : (code == mask_code::free_space || code == mask_code::occluded);
      };
      if (simd) {
        // All 64 voxels at once (the same codes, visibility_avx512.cpp);
        // only what it leaves pending goes through analytic one by one.
        uint64_t outside = 0, above = 0, surf = 0;
        if (LL)
          for (int dz = 0; dz < 4; ++dz)
            for (int dy = 0; dy < 4; ++dy) {
              const uint8_t* row = LL + g.index(sx, sy + dy, sz + dz);
              for (int dx = 0; dx < 4; ++dx) outside |= uint64_t(row[dx] == 255) << ((dz * 4 + dy) * 4 + dx);
            }
        for (int dy = 0; dy < 4; ++dy)
          if (sy + dy > ceil_y) above |= 0x000F000F000F000Full << (4 * dy);
        if (any_surface) std::memcpy(&surf, surface.data() + size_t(bi) * bytes_per_block, 8);  // 64 bits
        above &= ~outside;
        surf &= ~(outside | above);
        const uint64_t live = ~(outside | above | surf);
        const detail::BlockStop stop = observed         ? detail::BlockStop::observed
                                       : until_not_free ? detail::BlockStop::not_free
                                                        : detail::BlockStop::none;
        if (surf && stop != detail::BlockStop::none) {
          seen = true;  // a surface voxel: 0 (observed: in; not free)
        } else {
          // Stopped early: observed, or not free (the verdict either way).
          seen = detail::block_codes_avx512(geo, sx, sy, sz, live, stop, bc);
          const auto pop = [](uint64_t m) { return engine::popcount(m); };  // SWAR: no libgcc call
          if (!observed)  // (the observed rule reads no sum)
            sum = -4 * pop(outside) - 5 * pop(above) + pop(bc.free_space & live) - pop(bc.occluded & live) -
                  2 * pop(bc.missing & live) - 3 * pop(bc.out_of_view & live);
          if (!seen) seen = surface_settles();
          if (!seen)
            for (uint64_t m = bc.pending & live; m; m &= m - 1) {
              const int li = __builtin_ctzll(m);
              const PendingRay p{uint32_t(bi), {bc.x[li], bc.y[li], bc.z[li]}};
              ++analytic;
              take(geo.analytic(p.dir, o.edge_relative, o.edge_absolute), (bc.pending_valid >> li) & 1, p);
            }
        }
      }
      for (int dz = 0; !simd && dz < side && !((observed || until_not_free) && seen); ++dz)
        for (int dy = 0; dy < side && !((observed || until_not_free) && seen); ++dy) {
          project_voxel_row(geo, sx, side, sy + dy, sz + dz, rx, ry, rz, ru, rv);
          for (int dx = 0; dx < side; ++dx) {
            const int x = sx + dx, y = sy + dy, z = sz + dz;
            const size_t i = size_t(g.index(x, y, z));
            if (LL && LL[i] == 255) {
              sum += -4;
              continue;
            }
            if (y > ceil_y) {
              sum += -5;
              continue;
            }
            const int li = (dz * f + dy) * f + dx;
            if (any_surface && (surface[size_t(int64_t(bi) * bytes_per_block + (li >> 3))] >> (li & 7) & 1)) {
              seen = true;
              continue;
            }
            PendingRay p{uint32_t(bi), {0, 0, 0}};
            bool dn_valid = false;
            float code = geo.code_from(rx[dx], ry[dx], rz[dx], ru[dx], rv[dx], p.dir, dn_valid);
            if (code == VoxelGeometry::kPending)
              code = geo.analytic(p.dir, o.edge_relative, o.edge_absolute), ++analytic;
            take(code, dn_valid, p);
          }
        }
      if (!simd && !seen) seen = surface_settles();
      int verdict;
      if (observed) verdict = seen ? 1 : (pi == 0 ? 0 : -1);
      else if (until_not_free && seen) verdict = 1;
      else verdict = decide_sum(rule, sum - pv - 2 * pi, sum + pv + pi, n3);
      if (verdict < 0) {
        opens.push_back(Open{uint32_t(bi), int32_t(sum)});
        pend.insert(pend.end(), mine.begin(), mine.end());
      }
      return verdict;
    };
    // Slabs handed out one at a time (the near-surface work clusters in
    // depth); each block's result depends on that block alone and the slabs'
    // lists are read in slab order, so nothing depends on the schedule.
#pragma omp for schedule(dynamic, 1) reduction(+ : n_tested, n_by_voxel, n_analytic)
    for (int bz = 0; bz < bg.z; ++bz) {
      std::vector<Open>& opens = open_by_slab[size_t(bz)];
      std::vector<PendingRay>& pend = pending_by_slab[size_t(bz)];
      opens.clear();
      pend.clear();
      for (int by = 0; by < bg.y; ++by)
        for (int bx0 = 0; bx0 < bg.x; bx0 += 64) {
          // The blocks of this row left to decide, found branch-free first (most
          // are not: by validity, those the verdicts settled; otherwise those
          // the room alone puts out, its voxels outside the room or above the
          // ceiling: a sum below -n3 whatever the others' codes are; the room
          // never puts a block in). The others keep the mask's 0 or verdict.
          const int nb = std::min(64, bg.x - bx0);
          const size_t b0 = size_t(bg.index(bx0, by, bz));
          uint64_t todo = by_validity ? open_blocks(mask.data.data() + b0, nullptr, nullptr, nb, observed, n3)
                                      : open_blocks(nullptr, n_outside.data() + b0, n_above.data() + b0, nb, observed, n3);
          for (; todo; todo &= todo - 1) {
            const int bx = bx0 + __builtin_ctzll(todo);
            const size_t bi = size_t(bg.index(bx, by, bz));
            if (by_validity) {
              ++n_by_voxel;
              const int verdict = by_voxel(bi, bx, by, bz, 0, false, n_analytic, opens, pend);
              mask.data[bi] = uint8_t(verdict > 0);  // an open block waits for its rays
              continue;
            }
            const int64_t nout = n_outside[bi], nab = n_above[bi], nact = n3 - nout - nab;
            const int64_t known = -4 * nout - 5 * nab;
            // (open_blocks left it open: the room alone decides it neither way.)
            int verdict = -1;
            // One code for every active voxel, from the block's projection; or
            // codes that can only be 0, 1 or -1.
            bool all_valid = false;
            const int x[2] = {bx, bx + 1}, y[2] = {by, by + 1}, z[2] = {bz, bz + 1};
            size_t cs[8];
            for (int c = 0; c < 8; ++c) cs[c] = corner_index(x, y, z, c);
            float c = 0.0f;
            const GroupTest& gt = groups[size_t(gg.index(bx / kGroup, by / kGroup, bz / kGroup))];
            bool one;
            if (gt.one || (observed && gt.all_valid)) one = gt.one, c = gt.code, all_valid = gt.all_valid;
            else one = uniform(cs, c, all_valid), ++n_tested;
            if (one && !block_surface[bi]) {
              if (observed) verdict = (c == mask_code::free_space || c == mask_code::occluded) ? 1 : 0;
              else verdict = decide_sum(rule, known + int64_t(c) * nact, known + int64_t(c) * nact, n3);
            } else if (all_valid && observed) {
              verdict = 1;  // some voxel is 0, 1 or -1
            } else if (all_valid && nact == n3) {
              // Every code in {0, 1, -1}: the sum is in [-n3, n3], so the rule
              // holds unless (scored) every voxel is free; a surface voxel
              // settles that.
              if (rule == BlockRule::scored_or_free || block_surface[bi]) verdict = 1;
            } else {
              all_valid = false;
            }
            if (verdict < 0) ++n_by_voxel, verdict = by_voxel(bi, bx, by, bz, nout, all_valid, n_analytic, opens, pend);
            if (verdict >= 0) mask.data[bi] = uint8_t(verdict);
          }
        }
    }
  }
  if (o.timings) {
    o.timings->blocks_tested += n_tested;
    o.timings->blocks_by_voxel += n_by_voxel;
    o.timings->voxels_analytic += n_analytic;
  }
  laps.lap(&MaskTimings::classify);

  // The rays of the open blocks, in block order, against the quads they can
  // meet (the same quads compute_mask_codes would triangulate for them).
  size_t total = 0, nopen = 0;
  for (const auto& p : pending_by_slab) total += p.size();
  for (const auto& p : open_by_slab) nopen += p.size();
  if (nopen == 0) {
    laps.lap(&MaskTimings::resolve);
    return mask;
  }
  std::vector<Ray>& rays = buffers.rays;
  std::vector<uint32_t>& which = buffers.which;
  std::vector<RayHit>& hits = buffers.hits;
  cast_pending(pending_by_slab, total, depth, in, o, geo, buffers.quads, rays, which, hits, laps);
  // Sums of the open blocks (observed: whether a ray gave 1 or -1).
  engine::ScratchVector<int32_t>& block_sum = buffers.block_sum;
  for (const auto& list : open_by_slab)
    for (const Open& b : list) block_sum[b.block] = observed ? 0 : b.known;
  for (size_t j = 0; j < total; ++j) {
    const float c = geo.resolve(rays[j].dir, hits[j]);
    if (observed) block_sum[which[j]] |= int32_t(c == mask_code::free_space || c == mask_code::occluded);
    else block_sum[which[j]] += int32_t(c);
  }
  for (const auto& list : open_by_slab)
    for (const Open& b : list) {
      const int64_t sum = block_sum[b.block];
      mask.data[b.block] = uint8_t(observed ? sum != 0 : decide_sum(rule, sum, sum, n3) == 1);
    }
  laps.lap(&MaskTimings::resolve);
  return mask;
}

FloatVolume downsample_codes(const FloatVolume& codes, int factor) {
  const GridDims d = codes.dims;
  if (factor < 1 || d.x % factor || d.y % factor || d.z % factor)
    fail("masks", "cannot downsample a " + dims_text(d) +
                      " code volume by " + std::to_string(factor));
  const GridDims o{d.x / factor, d.y / factor, d.z / factor};
  FloatVolume out(o, 0.0f);
  const double inv = 1.0 / double(factor * factor * factor);
#pragma omp parallel for schedule(static)
  for (int z = 0; z < o.z; ++z)
    for (int y = 0; y < o.y; ++y)
      for (int x = 0; x < o.x; ++x) {
        // Fixed summation order: exact for these small integer codes anyway.
        double sum = 0;
        for (int dz = 0; dz < factor; ++dz)
          for (int dy = 0; dy < factor; ++dy)
            for (int dx = 0; dx < factor; ++dx)
              sum += codes.at(x * factor + dx, y * factor + dy, z * factor + dz);
        out.at(x, y, z) = float(sum * inv);
      }
  return out;
}

FloatVolume compute_eval_codes(const DepthImage& depth, const Intrinsics& in, const SceneBin& scene, int resolution,
                               const MaskOptions& options) {
  MaskOptions o = options;
  o.dims = scene.labels.dims;
  Laps laps(o.timings);
  if (resolution != o.dims.x && (o.dims.x % resolution != 0 || resolution <= 0))
    fail(label_for(o), "resolution " + std::to_string(resolution) + " does not divide the grid width " + std::to_string(o.dims.x));
  check_inputs(depth, in, scene.pose, scene.origin, o);
  if (o.min_room_agreement > 0) {
    check_room_agreement(label_for(o),
                         depth_room_agreement(depth, in, scene.pose, scene.origin, scene.labels, o.voxel_size),
                         o.min_room_agreement);
  }
  laps.lap(&MaskTimings::checks);
  FloatVolume full = compute_mask_codes(depth, in, scene.pose, scene.origin, scene.labels, o);
  if (resolution == o.dims.x) return full;
  Laps down(o.timings);
  FloatVolume out = downsample_codes(full, o.dims.x / resolution);
  down.lap(&MaskTimings::downsample);
  return out;
}

double depth_room_agreement(const DepthImage& depth, const Intrinsics& in, const Pose& pose,
                            const std::array<float, 3>& origin, const LabelVolume& labels, float unit) {
  const GridDims g = labels.dims;
  int64_t valid = 0, inside = 0;
  for (int v = 0; v < depth.height; ++v)
    for (int u = 0; u < depth.width; ++u) {
      const float dpt = depth.metres[size_t(v) * size_t(depth.width) + size_t(u)];
      if (!valid_depth(dpt)) continue;
      ++valid;
      const float cx = (float(u) - in.cx) * dpt / in.fx, cy = (float(v) - in.cy) * dpt / in.fy, cz = dpt;
      const float wx = pose[0] * cx + pose[1] * cy + pose[2] * cz + pose[3];
      const float wy = pose[4] * cx + pose[5] * cy + pose[6] * cz + pose[7];
      const float wz = pose[8] * cx + pose[9] * cy + pose[10] * cz + pose[11];
      const int ix = int(std::floor((wy - origin[1]) / unit));
      const int iy = int(std::floor((wz - origin[2]) / unit));
      const int iz = int(std::floor((wx - origin[0]) / unit));
      if (g.contains(ix, iy, iz) && labels.data[size_t(g.index(ix, iy, iz))] != 255) ++inside;
    }
  return valid > 0 ? double(inside) / double(valid) : 0.0;
}

std::array<int64_t, 7> count_codes(const FloatVolume& codes) {
  std::array<int64_t, 7> n{};
  for (float c : codes.data) {
    if (c == 0.0f) ++n[0];
    else if (c == 1.0f) ++n[1];
    else if (c == -1.0f) ++n[2];
    else if (c == -2.0f) ++n[3];
    else if (c == -3.0f) ++n[4];
    else if (c == -4.0f) ++n[5];
    else if (c == -5.0f) ++n[6];
  }
  return n;
}

}  // namespace ssc
