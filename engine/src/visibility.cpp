#include "ssc/visibility.h"

#include <omp.h>

#include <algorithm>
#include <cmath>

#include "ssc/formats/error.h"
#include "ssc/raycast.h"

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

}  // namespace

DepthMesh build_depth_mesh(const DepthImage& depth, const Intrinsics& in, const MaskOptions& o) {
  const int w = depth.width, h = depth.height;
  if (w <= 0 || h <= 0 || depth.metres.size() != size_t(w) * size_t(h)) fail(label_for(o), "depth buffer does not match its size");
  DepthMesh mesh;
  std::vector<uint32_t> index(size_t(w) * size_t(h), 0xFFFFFFFFu);
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u) {
      const float d = depth.metres[size_t(v) * size_t(w) + size_t(u)];
      if (!valid_depth(d)) continue;
      index[size_t(v) * size_t(w) + size_t(u)] = uint32_t(mesh.vertices.size() / 3);
      mesh.vertices.push_back((float(u) - in.cx) * d / in.fx);
      mesh.vertices.push_back((float(v) - in.cy) * d / in.fy);
      mesh.vertices.push_back(d);
    }
  const auto at = [&](int u, int v) { return depth.metres[size_t(v) * size_t(w) + size_t(u)]; };
  const auto connected = [&](float a, float b, float c) {
    const float lo = std::min({a, b, c}), hi = std::max({a, b, c});
    return hi - lo <= o.edge_relative * lo + o.edge_absolute;
  };
  mesh.triangles.reserve(size_t(w) * size_t(h) * 6);
  for (int v = 0; v + 1 < h; ++v)
    for (int u = 0; u + 1 < w; ++u) {
      // Quad corners: a (u,v) b (u+1,v) c (u,v+1) d (u+1,v+1).
      const float da = at(u, v), db = at(u + 1, v), dc = at(u, v + 1), dd = at(u + 1, v + 1);
      const bool va = valid_depth(da), vb = valid_depth(db), vc = valid_depth(dc), vd = valid_depth(dd);
      const uint32_t ia = index[size_t(v) * size_t(w) + size_t(u)], ib = index[size_t(v) * size_t(w) + size_t(u + 1)];
      const uint32_t ic = index[size_t(v + 1) * size_t(w) + size_t(u)], id = index[size_t(v + 1) * size_t(w) + size_t(u + 1)];
      const auto tri = [&](uint32_t p, uint32_t q, uint32_t r) {
        mesh.triangles.push_back(p);
        mesh.triangles.push_back(q);
        mesh.triangles.push_back(r);
      };
      if (va && vb && vc && vd) {
        // Split along the diagonal whose depths agree better (follows creases).
        if (std::fabs(da - dd) <= std::fabs(db - dc)) {
          if (connected(da, db, dd)) tri(ia, ib, id);
          if (connected(da, dd, dc)) tri(ia, id, ic);
        } else {
          if (connected(da, db, dc)) tri(ia, ib, ic);
          if (connected(db, dd, dc)) tri(ib, id, ic);
        }
      } else if (va && vb && vd) {
        if (connected(da, db, dd)) tri(ia, ib, id);
      } else if (va && vd && vc) {
        if (connected(da, dd, dc)) tri(ia, id, ic);
      } else if (va && vb && vc) {
        if (connected(da, db, dc)) tri(ia, ib, ic);
      } else if (vb && vd && vc) {
        if (connected(db, dd, dc)) tri(ib, id, ic);
      }
    }
  return mesh;
}

int ceiling_row(const LabelVolume& labels) {
  const GridDims d = labels.dims;
  int top_ceiling = -1, top_occupied = -1;
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y) {
      const uint8_t* row = labels.data.data() + d.index(0, y, z);
      for (int x = 0; x < d.x; ++x) {
        const uint8_t l = row[x];
        if (l == 1) top_ceiling = std::max(top_ceiling, y);
        if (l != 0 && l != 255) top_occupied = std::max(top_occupied, y);
      }
    }
  if (top_ceiling >= 0) return top_ceiling;
  if (top_occupied >= 0) return top_occupied;
  return d.y - 1;
}

FloatVolume compute_mask_codes(const DepthImage& depth, const Intrinsics& in, const Pose& pose,
                               const std::array<float, 3>& origin, const LabelVolume& labels, const MaskOptions& o) {
  check_inputs(depth, in, pose, origin, o);
  const std::string who = label_for(o);
  const GridDims g = o.dims;
  if (!(labels.dims == g) || labels.data.size() != size_t(g.count()))
    fail(who, "ground truth is " + std::to_string(labels.dims.x) + "x" + std::to_string(labels.dims.y) + "x" +
                  std::to_string(labels.dims.z) + ", expected " + std::to_string(g.x) + "x" + std::to_string(g.y) + "x" +
                  std::to_string(g.z));
  const float unit = o.voxel_size;
  // R (row-major) and t of camera-to-world.
  const float r00 = pose[0], r01 = pose[1], r02 = pose[2], tx = pose[3];
  const float r10 = pose[4], r11 = pose[5], r12 = pose[6], ty = pose[7];
  const float r20 = pose[8], r21 = pose[9], r22 = pose[10], tz = pose[11];

  // Surface voxels exactly as SSCNet's TSDF marks them (protocol section 4.2).
  std::vector<uint8_t> surface(size_t(g.count()), 0);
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

  const DepthMesh mesh = build_depth_mesh(depth, in, o);
  RayScene scene(BuildQuality::medium);
  scene.add_mesh(mesh.vertices, mesh.triangles, 0);
  scene.commit();

  const int ceil_y = ceiling_row(labels);
  FloatVolume codes(g, mask_code::free_space);
  const int w = depth.width, h = depth.height;
  const auto pix = [&](int u, int v) { return depth.metres[size_t(v) * size_t(w) + size_t(u)]; };

  // One z slice per iteration, statically split: every voxel's code depends on
  // that voxel alone, so the result does not depend on the thread count.
#pragma omp parallel
  {
    std::vector<Ray> rays;
    std::vector<RayHit> hits;
    std::vector<uint32_t> which;
    std::vector<float> zcam;
    rays.reserve(size_t(g.x) * size_t(g.y));
#pragma omp for schedule(static)
    for (int z = 0; z < g.z; ++z) {
      rays.clear();
      which.clear();
      zcam.clear();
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
          // Voxel centre, world then camera frame (p_cam = R^T (p_w - t)).
          const float wx = (float(z) + 0.5f) * unit + origin[0] - tx;
          const float wy = (float(x) + 0.5f) * unit + origin[1] - ty;
          const float wz = (float(y) + 0.5f) * unit + origin[2] - tz;
          const float cx = r00 * wx + r10 * wy + r20 * wz;
          const float cy = r01 * wx + r11 * wy + r21 * wz;
          const float cz = r02 * wx + r12 * wy + r22 * wz;
          if (!(cz > 0.0f)) {
            code = mask_code::out_of_view;
            continue;
          }
          const float ru = std::round(in.fx * cx / cz + in.cx), rv = std::round(in.fy * cy / cz + in.cy);
          if (!(ru >= 0.0f && rv >= 0.0f && ru <= float(w - 1) && rv <= float(h - 1))) {
            code = mask_code::out_of_view;
            continue;
          }
          Ray r;
          r.dir[0] = cx;
          r.dir[1] = cy;
          r.dir[2] = cz;
          r.tnear = 0.0f;
          rays.push_back(r);
          which.push_back(uint32_t(i));
          zcam.push_back(cz);
        }
      hits.resize(rays.size());
      scene.intersect(rays, hits);  // serial inside this parallel region
      for (size_t k = 0; k < rays.size(); ++k) {
        float& code = codes.data[which[k]];
        const RayHit& hit = hits[k];
        if (hit.hit()) {
          // The voxel centre is at t = 1: anything nearer occludes it.
          code = hit.t < 1.0f ? mask_code::occluded : mask_code::free_space;
          continue;
        }
        // No mesh on this ray: the voxel projects into a hole, next to an
        // image border, or into a dropped discontinuity triangle.
        const float cz = zcam[k];
        const float pu = in.fx * rays[k].dir[0] / cz + in.cx, pv = in.fy * rays[k].dir[1] / cz + in.cy;
        const int ru = int(std::lround(pu)), rv = int(std::lround(pv));
        const float dn = pix(ru, rv);
        if (!valid_depth(dn)) {
          code = mask_code::missing_depth;
          continue;
        }
        const int u0 = std::clamp(int(std::floor(pu)), 0, w - 1), v0 = std::clamp(int(std::floor(pv)), 0, h - 1);
        const int u1 = std::min(u0 + 1, w - 1), v1 = std::min(v0 + 1, h - 1);
        float lo = dn, hi = dn;
        for (float dv : {pix(u0, v0), pix(u1, v0), pix(u0, v1), pix(u1, v1)})
          if (valid_depth(dv)) {
            lo = std::min(lo, dv);
            hi = std::max(hi, dv);
          }
        // Along the ray, depth scales with z_cam: compare z with the neighbours'
        // depths; between them (a silhouette) the nearest pixel decides, as in
        // SSCNet's TSDF rule.
        if (cz < lo) code = mask_code::free_space;
        else if (cz > hi) code = mask_code::occluded;
        else code = (dn - cz) >= 0.0f ? mask_code::free_space : mask_code::occluded;
      }
    }
  }
  return codes;
}

FloatVolume downsample_codes(const FloatVolume& codes, int factor) {
  const GridDims d = codes.dims;
  if (factor < 1 || d.x % factor || d.y % factor || d.z % factor)
    fail("masks", "cannot downsample a " + std::to_string(d.x) + "x" + std::to_string(d.y) + "x" + std::to_string(d.z) +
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
  if (resolution != o.dims.x && (o.dims.x % resolution != 0 || resolution <= 0))
    fail(label_for(o), "resolution " + std::to_string(resolution) + " does not divide the grid width " + std::to_string(o.dims.x));
  FloatVolume full = compute_mask_codes(depth, in, scene.pose, scene.origin, scene.labels, o);
  if (resolution == o.dims.x) return full;
  return downsample_codes(full, o.dims.x / resolution);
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
