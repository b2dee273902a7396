#include "ssc/visibility.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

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

namespace {

// Triangulates the quads whose flag is set (all quads when `quads` is empty).
// Quad (u, v) spans pixels u..u+1, v..v+1 and is flagged at quads[v*w + u].
DepthMesh triangulate(const DepthImage& depth, const Intrinsics& in, const MaskOptions& o,
                      const std::vector<uint8_t>& quads) {
  const int w = depth.width, h = depth.height;
  if (w <= 0 || h <= 0 || depth.metres.size() != size_t(w) * size_t(h)) fail(label_for(o), "depth buffer does not match its size");
  DepthMesh mesh;
  std::vector<uint32_t> index(size_t(w) * size_t(h), 0xFFFFFFFFu);
  const auto at = [&](int u, int v) { return depth.metres[size_t(v) * size_t(w) + size_t(u)]; };
  const auto vertex = [&](int u, int v) {
    uint32_t& id = index[size_t(v) * size_t(w) + size_t(u)];
    if (id == 0xFFFFFFFFu) {
      const float d = at(u, v);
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
  for (int v = 0; v + 1 < h; ++v)
    for (int u = 0; u + 1 < w; ++u) {
      if (!quads.empty() && !quads[size_t(v) * size_t(w) + size_t(u)]) continue;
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
    }
  return mesh;
}

}  // namespace

DepthMesh build_depth_mesh(const DepthImage& depth, const Intrinsics& in, const MaskOptions& o) {
  return triangulate(depth, in, o, {});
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

  const int ceil_y = ceiling_row(labels);
  FloatVolume codes(g, mask_code::free_space);
  const int w = depth.width, h = depth.height;
  const auto pix = [&](int u, int v) { return depth.metres[size_t(v) * size_t(w) + size_t(u)]; };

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
  struct Pending {
    uint32_t voxel;
    float dir[3];
  };
  std::vector<std::vector<Pending>> pending(size_t(g.z));
#pragma omp parallel for schedule(static)
  for (int z = 0; z < g.z; ++z) {
    std::vector<Pending>& mine = pending[size_t(z)];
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
        const float pu = in.fx * cx / cz + in.cx, pv = in.fy * cy / cz + in.cy;
        const float ru = std::round(pu), rv = std::round(pv);
        if (!(ru >= 0.0f && rv >= 0.0f && ru <= float(w - 1) && rv <= float(h - 1))) {
          code = mask_code::out_of_view;
          continue;
        }
        const float dn = pix(int(ru), int(rv));
        if (valid_depth(dn)) {
          const int u0 = std::clamp(int(std::floor(pu)), 0, w - 1), v0 = std::clamp(int(std::floor(pv)), 0, h - 1);
          const int u1 = std::min(u0 + 1, w - 1), v1 = std::min(v0 + 1, h - 1);
          float lo = dn, hi = dn;
          for (float dv : {pix(u0, v0), pix(u1, v0), pix(u0, v1), pix(u1, v1)})
            if (valid_depth(dv)) {
              lo = std::min(lo, dv);
              hi = std::max(hi, dv);
            }
          if (cz < lo) {
            code = mask_code::free_space;
            continue;
          }
          if (cz > hi) {
            code = mask_code::occluded;
            continue;
          }
        }
        mine.push_back(Pending{uint32_t(i), {cx, cy, cz}});
      }
  }

  // Pass 2: the rays, in voxel order, against the quads they can meet.
  size_t total = 0;
  for (const auto& p : pending) total += p.size();
  if (total == 0) return codes;
  std::vector<Ray> rays(total);
  std::vector<uint32_t> which(total);
  std::vector<uint8_t> quads(size_t(w) * size_t(h), 0);
  size_t k = 0;
  for (const auto& list : pending)
    for (const Pending& p : list) {
      rays[k].dir[0] = p.dir[0];
      rays[k].dir[1] = p.dir[1];
      rays[k].dir[2] = p.dir[2];
      rays[k].tnear = 0.0f;
      which[k] = p.voxel;
      // The quad containing the projection, and its neighbours, so that a ray
      // on a quad border still sees the triangles on both sides.
      const float pu = in.fx * p.dir[0] / p.dir[2] + in.cx, pv = in.fy * p.dir[1] / p.dir[2] + in.cy;
      const int u0 = int(std::floor(pu)), v0 = int(std::floor(pv));
      for (int dv = -1; dv <= 1; ++dv)
        for (int du = -1; du <= 1; ++du) {
          const int qu = u0 + du, qv = v0 + dv;
          if (qu >= 0 && qv >= 0 && qu + 1 < w && qv + 1 < h) quads[size_t(qv) * size_t(w) + size_t(qu)] = 1;
        }
      ++k;
    }
  pending.clear();
  pending.shrink_to_fit();
  const DepthMesh mesh = triangulate(depth, in, o, quads);
  RayScene scene(BuildQuality::medium);
  scene.add_mesh(mesh.vertices, mesh.triangles, 0);
  scene.commit();
  std::vector<RayHit> hits(total);
  scene.intersect(rays, hits);
#pragma omp parallel for schedule(static)
  for (int64_t j = 0; j < int64_t(total); ++j) {
    float& code = codes.data[which[size_t(j)]];
    const RayHit& hit = hits[size_t(j)];
    if (hit.hit()) {
      // The voxel centre is at t = 1: anything nearer occludes it.
      code = hit.t < 1.0f ? mask_code::occluded : mask_code::free_space;
      continue;
    }
    // No triangle on this ray: the voxel projects into a hole, next to an
    // image border, or into a dropped discontinuity triangle.
    const Ray& r = rays[size_t(j)];
    const float cz = r.dir[2];
    const float pu = in.fx * r.dir[0] / cz + in.cx, pv = in.fy * r.dir[1] / cz + in.cy;
    const float dn = pix(int(std::round(pu)), int(std::round(pv)));
    if (!valid_depth(dn)) {
      code = mask_code::missing_depth;
      continue;
    }
    // Between the quad's depths (a silhouette): the nearest pixel decides, as in
    // SSCNet's TSDF rule.
    code = (dn - cz) >= 0.0f ? mask_code::free_space : mask_code::occluded;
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
  check_inputs(depth, in, scene.pose, scene.origin, o);
  if (o.min_room_agreement > 0) {
    const double share = depth_room_agreement(depth, in, scene.pose, scene.origin, scene.labels, o.voxel_size);
    if (share < o.min_room_agreement) {
      char buf[200];
      std::snprintf(buf, sizeof buf,
                    "depth does not match the ground truth: only %.1f%% of its valid pixels fall inside the room "
                    "(at least %.0f%% expected)",
                    100.0 * share, 100.0 * o.min_room_agreement);
      fail(label_for(o), buf);
    }
  }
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
