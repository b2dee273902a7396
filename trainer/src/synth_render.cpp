// Meshing, Embree depth rendering, the Kinect noise model and voxelisation for
// `ssc synth` (docs/synth.md).
#include <algorithm>
#include <cmath>

#include "ssc/raycast.h"
#include "ssc/synth.h"

namespace ssc::synth {
namespace {

constexpr float kVoxel = 0.02f;
constexpr int kCylinderSides = 16;

// Floor slab: voxel centres in (-0.03, 0.005] m are floor, below is outside.
constexpr float kFloorBottom = -0.03f, kFloorTop = 0.005f;
// Ceiling slab: centres in [H - 0.005, H + 0.03) are ceiling, above is outside.
constexpr float kCeilingBelow = 0.005f, kCeilingAbove = 0.03f;

struct Mesh {
  std::vector<float> v;
  std::vector<uint32_t> t;
  std::vector<uint8_t> label;  // per triangle
  uint32_t vertex(float x, float y, float z) {
    v.insert(v.end(), {x, y, z});
    return static_cast<uint32_t>(v.size() / 3 - 1);
  }
  void tri(uint32_t a, uint32_t b, uint32_t c, uint8_t l) {
    t.insert(t.end(), {a, b, c});
    label.push_back(l);
  }
  void quad(uint32_t a, uint32_t b, uint32_t c, uint32_t d, uint8_t l) {
    tri(a, b, c, l);
    tri(a, c, d, l);
  }
};

void mesh_primitive(Mesh& m, const Primitive& p) {
  if (p.kind == Primitive::box) {
    const float c = std::cos(p.yaw), s = std::sin(p.yaw);
    uint32_t idx[8];
    for (int k = 0; k < 8; ++k) {
      const float lx = (k & 1) ? p.hx : -p.hx, ly = (k & 2) ? p.hy : -p.hy;
      idx[k] = m.vertex(p.cx + c * lx - s * ly, p.cy + s * lx + c * ly, (k & 4) ? p.z1 : p.z0);
    }
    const uint8_t l = p.label;
    m.quad(idx[0], idx[2], idx[3], idx[1], l);  // bottom
    m.quad(idx[4], idx[5], idx[7], idx[6], l);  // top
    m.quad(idx[0], idx[1], idx[5], idx[4], l);  // -y
    m.quad(idx[2], idx[6], idx[7], idx[3], l);  // +y
    m.quad(idx[0], idx[4], idx[6], idx[2], l);  // -x
    m.quad(idx[1], idx[3], idx[7], idx[5], l);  // +x
    return;
  }
  const uint32_t bottom = m.vertex(p.cx, p.cy, p.z0), top = m.vertex(p.cx, p.cy, p.z1);
  uint32_t ring[kCylinderSides][2];
  // The polygon is inscribed in the voxelised disc (vertices on the circle), so
  // rendered surfaces lie inside the labelled solid.
  for (int k = 0; k < kCylinderSides; ++k) {
    const float a = 6.2831853f * k / kCylinderSides;
    const float x = p.cx + p.hx * std::cos(a), y = p.cy + p.hx * std::sin(a);
    ring[k][0] = m.vertex(x, y, p.z0);
    ring[k][1] = m.vertex(x, y, p.z1);
  }
  for (int k = 0; k < kCylinderSides; ++k) {
    const int n = (k + 1) % kCylinderSides;
    m.quad(ring[k][0], ring[n][0], ring[n][1], ring[k][1], p.label);
    m.tri(bottom, ring[n][0], ring[k][0], p.label);
    m.tri(top, ring[k][1], ring[n][1], p.label);
  }
}

Mesh build_mesh(const Layout& L) {
  Mesh m;
  const Room& room = L.room;
  const float H = room.height;
  for (const Rect& r : room.parts) {
    // floor and ceiling of each part (parts of an L overlap: coplanar, harmless)
    m.quad(m.vertex(r.x0, r.y0, 0), m.vertex(r.x1, r.y0, 0), m.vertex(r.x1, r.y1, 0), m.vertex(r.x0, r.y1, 0), 2);
    m.quad(m.vertex(r.x0, r.y0, H), m.vertex(r.x0, r.y1, H), m.vertex(r.x1, r.y1, H), m.vertex(r.x1, r.y0, H), 1);
  }
  // Walls: the inner faces of the boundary of the union; a face is kept where
  // one side is inside and the other outside (so the L's inner seams vanish).
  std::vector<float> xs, ys;
  for (const Rect& r : room.parts) {
    xs.insert(xs.end(), {r.x0, r.x1});
    ys.insert(ys.end(), {r.y0, r.y1});
  }
  std::sort(xs.begin(), xs.end());
  xs.erase(std::unique(xs.begin(), xs.end()), xs.end());
  std::sort(ys.begin(), ys.end());
  ys.erase(std::unique(ys.begin(), ys.end()), ys.end());
  const float e = 1e-3f;
  for (size_t j = 0; j < ys.size(); ++j)
    for (size_t i = 0; i + 1 < xs.size(); ++i) {
      const float mx = 0.5f * (xs[i] + xs[i + 1]);
      if (room.inside(mx, ys[j] - e) != room.inside(mx, ys[j] + e))
        m.quad(m.vertex(xs[i], ys[j], 0), m.vertex(xs[i + 1], ys[j], 0), m.vertex(xs[i + 1], ys[j], H),
               m.vertex(xs[i], ys[j], H), 3);
    }
  for (size_t i = 0; i < xs.size(); ++i)
    for (size_t j = 0; j + 1 < ys.size(); ++j) {
      const float my = 0.5f * (ys[j] + ys[j + 1]);
      if (room.inside(xs[i] - e, my) != room.inside(xs[i] + e, my))
        m.quad(m.vertex(xs[i], ys[j], 0), m.vertex(xs[i], ys[j + 1], 0), m.vertex(xs[i], ys[j + 1], H),
               m.vertex(xs[i], ys[j], H), 3);
    }
  for (const Opening& o : L.openings) mesh_primitive(m, o.solid);
  for (const Primitive& p : L.objects) mesh_primitive(m, p);
  return m;
}

// Counter-based randomness for the noise model: one value per (pixel, stream).
inline uint64_t mix(uint64_t seed, uint64_t pixel, uint64_t stream) {
  uint64_t s = seed ^ (pixel * 0x9E3779B97F4A7C15ull) ^ (stream * 0xC2B2AE3D27D4EB4Full);
  return splitmix64(s);
}
inline double unit(uint64_t seed, uint64_t pixel, uint64_t stream) {
  return static_cast<double>(mix(seed, pixel, stream) >> 11) * 0x1.0p-53;
}

// Fills voxels whose centre lies in primitive p with `label`.
void fill_primitive(LabelVolume& vol, const std::array<float, 3>& o, const Primitive& p, uint8_t label) {
  const float c = std::cos(p.yaw), s = std::sin(p.yaw);
  float ex, ey;
  if (p.kind == Primitive::box) {
    ex = std::fabs(c) * p.hx + std::fabs(s) * p.hy;
    ey = std::fabs(s) * p.hx + std::fabs(c) * p.hy;
  } else {
    ex = ey = p.hx;
  }
  // grid z <-> world X, grid x <-> world Y, grid y <-> world Z; centre = (i + 0.5) * 0.02 + origin
  auto lo = [](float w0, float origin) { return static_cast<int>(std::ceil((w0 - origin) / kVoxel - 0.5f)); };
  auto hi = [](float w1, float origin) { return static_cast<int>(std::floor((w1 - origin) / kVoxel - 0.5f)); };
  const int z0 = std::max(0, lo(p.cx - ex, o[0])), z1 = std::min(vol.dims.z - 1, hi(p.cx + ex, o[0]));
  const int x0 = std::max(0, lo(p.cy - ey, o[1])), x1 = std::min(vol.dims.x - 1, hi(p.cy + ey, o[1]));
  const int y0 = std::max(0, lo(p.z0, o[2])), y1 = std::min(vol.dims.y - 1, hi(p.z1, o[2]));
  if (z0 > z1 || x0 > x1 || y0 > y1) return;
  const float r2 = p.hx * p.hx;
  for (int gz = z0; gz <= z1; ++gz) {
    const float X = (gz + 0.5f) * kVoxel + o[0] - p.cx;
    for (int gx = x0; gx <= x1; ++gx) {
      const float Y = (gx + 0.5f) * kVoxel + o[1] - p.cy;
      bool in;
      if (p.kind == Primitive::box) {
        const float lx = c * X + s * Y, ly = -s * X + c * Y;
        in = std::fabs(lx) <= p.hx && std::fabs(ly) <= p.hy;
      } else {
        in = X * X + Y * Y <= r2;
      }
      if (!in) continue;
      for (int gy = y0; gy <= y1; ++gy) vol.at(gx, gy, gz) = label;
    }
  }
}

}  // namespace

LabelVolume voxelise(const Layout& L, const std::array<float, 3>& o) {
  LabelVolume vol(kGrid240, 255);
  const Room& room = L.room;
  const GridDims d = vol.dims;
  // The two column profiles (inside the footprint; in the wall band).
  std::vector<uint8_t> inside_col(static_cast<size_t>(d.y)), wall_col(static_cast<size_t>(d.y));
  for (int gy = 0; gy < d.y; ++gy) {
    const float Z = (gy + 0.5f) * kVoxel + o[2];
    uint8_t in = 255;
    if (Z > kFloorBottom && Z <= kFloorTop) in = 2;
    else if (Z > kFloorTop && Z < room.height - kCeilingBelow) in = 0;
    else if (Z >= room.height - kCeilingBelow && Z < room.height + kCeilingAbove) in = 1;
    inside_col[static_cast<size_t>(gy)] = in;
    wall_col[static_cast<size_t>(gy)] = (Z > kFloorBottom && Z < room.height + kCeilingAbove) ? 3 : 255;
  }
  for (int gz = 0; gz < d.z; ++gz) {
    const float X = (gz + 0.5f) * kVoxel + o[0];
    for (int gx = 0; gx < d.x; ++gx) {
      const float Y = (gx + 0.5f) * kVoxel + o[1];
      const float dist = room.outside_distance(X, Y);
      const std::vector<uint8_t>* col = nullptr;
      if (dist == 0.0f) col = &inside_col;
      else if (dist <= room.wall_thickness) col = &wall_col;
      if (!col) continue;
      for (int gy = 0; gy < d.y; ++gy) vol.at(gx, gy, gz) = (*col)[static_cast<size_t>(gy)];
    }
  }
  for (const Opening& op : L.openings) fill_primitive(vol, o, op.solid, op.solid.label);
  for (const Primitive& p : L.objects) fill_primitive(vol, o, p, p.label);
  return vol;
}

Render render_depth(const Layout& L, const Pose& pose, const Intrinsics& intr) {
  const Mesh mesh = build_mesh(L);
  RayScene scene(BuildQuality::low);
  scene.add_mesh(mesh.v, mesh.t, 0);
  scene.commit();

  Render out;
  const int W = intr.width, H = intr.height;
  out.depth.width = W;
  out.depth.height = H;
  out.depth.metres.assign(static_cast<size_t>(W) * H, 0.0f);
  out.label.assign(static_cast<size_t>(W) * H, 0);
  out.cos_angle.assign(static_cast<size_t>(W) * H, 0.0f);
  // Rows in blocks, so the ray buffers stay small. A block stays under
  // RayScene's parallel threshold: scenes are parallelised one level up, and
  // --threads 1 must mean one thread.
  constexpr int kRows = 6;
  std::vector<Ray> rays(static_cast<size_t>(W) * kRows);
  std::vector<RayHit> hits(rays.size());
  for (int v0 = 0; v0 < H; v0 += kRows) {
    const int rows = std::min(kRows, H - v0);
    const size_t n = static_cast<size_t>(rows) * W;
    for (int dv = 0; dv < rows; ++dv)
      for (int u = 0; u < W; ++u) {
        // SSCNet back-projects pixel (u, v) as ((u-cx)d/fx, (v-cy)d/fy, d): the
        // ray through integer pixel coordinates, z_cam = 1 so t is the depth.
        const float dx = (u - intr.cx) / intr.fx, dy = (v0 + dv - intr.cy) / intr.fy;
        Ray& r = rays[static_cast<size_t>(dv) * W + u];
        for (int i = 0; i < 3; ++i) {
          r.origin[i] = pose[static_cast<size_t>(i * 4 + 3)];
          r.dir[i] = pose[static_cast<size_t>(i * 4)] * dx + pose[static_cast<size_t>(i * 4 + 1)] * dy +
                     pose[static_cast<size_t>(i * 4 + 2)];
        }
        r.tnear = 0.0f;
        r.tfar = 100.0f;
      }
    scene.intersect(std::span<const Ray>(rays.data(), n), std::span<RayHit>(hits.data(), n));
    for (size_t k = 0; k < n; ++k) {
      const RayHit& h = hits[k];
      if (!h.hit()) continue;
      const size_t pix = static_cast<size_t>(v0) * W + k;
      const Ray& r = rays[k];
      const float len = std::sqrt(r.dir[0] * r.dir[0] + r.dir[1] * r.dir[1] + r.dir[2] * r.dir[2]);
      const float cosang =
          std::fabs(h.normal[0] * r.dir[0] + h.normal[1] * r.dir[1] + h.normal[2] * r.dir[2]) / len;
      // depth rounded to the millimetre, as the PNG stores it
      out.depth.metres[pix] = std::round(h.t * 1000.0f) / 1000.0f;
      out.label[pix] = mesh.label[h.primitive];
      out.cos_angle[pix] = cosang;
    }
  }
  return out;
}

void add_kinect_noise(Render& render, const Intrinsics& intr, uint64_t seed) {
  const int W = render.depth.width, H = render.depth.height;
  const std::vector<float> clean = render.depth.metres;
  std::vector<float>& z = render.depth.metres;
  const size_t N = clean.size();
  // Kinect v1: baseline 7.5 cm, disparity in 1/8 pixel steps.
  const double bf = 0.075 * intr.fx;
  std::vector<uint8_t> drop(N, 0);

  // 1. Projector shadows and edge flicker, from the clean depth.
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const size_t p = static_cast<size_t>(v) * W + u;
      const float zp = clean[p];
      if (zp <= 0) continue;
      // Shadow: a nearer surface up to its disparity difference to the right
      // hides this pixel from the projector (offset along +x_cam).
      const int reach = std::min(48, W - 1 - u);
      for (int k = 1; k <= reach; ++k) {
        const float zq = clean[p + static_cast<size_t>(k)];
        if (zq > 0 && zq < zp - 0.05f && bf * (1.0 / zq - 1.0 / zp) >= k) {
          drop[p] = 1;
          break;
        }
      }
      // Edge: a depth jump to a 4-neighbour; the farther side drops out more.
      const int du[4] = {1, -1, 0, 0}, dv[4] = {0, 0, 1, -1};
      bool far_side = false, near_side = false;
      for (int k = 0; k < 4; ++k) {
        const int uu = u + du[k], vv = v + dv[k];
        if (uu < 0 || vv < 0 || uu >= W || vv >= H) continue;
        const float zq = clean[static_cast<size_t>(vv) * W + uu];
        if (zq <= 0) continue;
        const float jump = 0.03f + 0.03f * zp;
        if (zq < zp - jump) far_side = true;
        if (zq > zp + jump) near_side = true;
      }
      if (far_side && unit(seed, p, 1) < 0.6) drop[p] = 1;
      if (near_side && unit(seed, p, 2) < 0.15) drop[p] = 1;
    }

  // 2. Holes: a few blobs (dark or specular patches), seeded per image.
  {
    uint64_t s = seed ^ 0xB10Bull;
    const int blobs = static_cast<int>(splitmix64(s) % 5);
    for (int b = 0; b < blobs; ++b) {
      const int cu = static_cast<int>(splitmix64(s) % static_cast<uint64_t>(W));
      const int cv = static_cast<int>(splitmix64(s) % static_cast<uint64_t>(H));
      const int ru = 3 + static_cast<int>(splitmix64(s) % 14), rv = 3 + static_cast<int>(splitmix64(s) % 10);
      for (int v = std::max(0, cv - rv); v <= std::min(H - 1, cv + rv); ++v)
        for (int u = std::max(0, cu - ru); u <= std::min(W - 1, cu + ru); ++u) {
          const float a = static_cast<float>(u - cu) / ru, c = static_cast<float>(v - cv) / rv;
          if (a * a + c * c <= 1.0f) drop[static_cast<size_t>(v) * W + u] = 1;
        }
    }
  }

  // 3. The invalid frame of NYU's registered depth. On NYU0001 the zero-pixel
  //    share is 76% in the 40 leftmost columns, 44% in the 40 rightmost and 73%
  //    in the 40 top rows, i.e. a frame of roughly 30 / 18 / 29 pixels.
  {
    uint64_t s = seed ^ 0xF4A3Eull;
    const int left = 26 + static_cast<int>(splitmix64(s) % 9), right = 12 + static_cast<int>(splitmix64(s) % 7);
    const int top = 20 + static_cast<int>(splitmix64(s) % 7);
    for (int v = 0; v < H; ++v)
      for (int u = 0; u < W; ++u)
        if (u < left || u >= W - right || v < top) drop[static_cast<size_t>(v) * W + u] = 1;
  }

  // 4. Per pixel: range, grazing angle, materials, dropouts, noise, quantisation.
  for (size_t p = 0; p < N; ++p) {
    const double zc = clean[p];
    if (zc <= 0 || drop[p]) {
      z[p] = 0;
      continue;
    }
    if (zc < 0.45 || zc > 8.0) {  // outside the Kinect's working range
      z[p] = 0;
      continue;
    }
    const double cosang = render.cos_angle[p];
    double p_drop = 0.005;  // sporadic dropouts
    if (cosang < 0.1) p_drop = 1.0;
    else if (cosang < 0.3) p_drop = std::max(p_drop, 0.6 * (0.3 - cosang) / 0.2);
    switch (render.label[p]) {
      case 4: p_drop = std::max(p_drop, 0.6); break;    // window glass
      case 35: p_drop = std::max(p_drop, 0.7); break;   // mirror
      case 16: case 33: p_drop = std::max(p_drop, 0.25); break;  // dark screens
      default: break;
    }
    if (unit(seed, p, 3) < p_drop) {
      z[p] = 0;
      continue;
    }
    // Axial noise growing with the square of the distance (about 1.5 mm at 1 m).
    const double u1 = 1.0 - unit(seed, p, 4), u2 = unit(seed, p, 5);
    const double g = std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
    const double zn = zc + 0.0015 * zc * zc * g;
    // Disparity quantised to 1/8 pixel.
    const double disp = std::round(bf / zn * 8.0) / 8.0;
    const double zq = disp > 0 ? bf / disp : 0.0;
    z[p] = (zq > 0 && zq <= 8.0) ? static_cast<float>(std::round(zq * 1000.0) / 1000.0) : 0.0f;
  }
}

}  // namespace ssc::synth
