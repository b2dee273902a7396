#include "ssc/render.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "ssc/formats/error.h"
#include "ssc/raycast.h"

namespace ssc {

const Palette& sscnet_palette() {
  static const Palette p = {{22, 191, 206}, {214, 38, 40},   {43, 160, 43},  {158, 216, 229},
                            {114, 158, 206}, {204, 204, 91}, {255, 186, 119}, {147, 102, 188},
                            {30, 119, 181},  {188, 188, 33}, {255, 127, 12},  {196, 175, 214}};
  return p;
}

VoxelMesh voxel_faces(const LabelVolume& labels, const std::array<float, 3>& origin, float s,
                      const std::vector<bool>& hidden) {
  const GridDims d = labels.dims;
  if (labels.data.size() != size_t(d.count())) fail("render", "label volume data does not match its dimensions");
  if (!(s > 0) || !std::isfinite(s)) fail("render", "voxel size must be positive");
  const auto shown = [&](int x, int y, int z) {
    if (!d.contains(x, y, z)) return false;
    const uint8_t l = labels.at(x, y, z);
    return l > 0 && l < 255 && !(l < hidden.size() && hidden[l]);
  };
  VoxelMesh m;
  m.origin = origin;
  m.voxel_size = s;
  m.lo = {1e30f, 1e30f, 1e30f};
  m.hi = {-1e30f, -1e30f, -1e30f};
  // Face k: grid axis a = k / 2, side = k % 2 (0: low, 1: high).
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) {
        if (!shown(x, y, z)) continue;
        const uint8_t l = labels.at(x, y, z);
        for (int k = 0; k < 6; ++k) {
          const int a = k / 2, side = k % 2;
          int n[3] = {x, y, z};
          n[a] += side ? 1 : -1;
          if (shown(n[0], n[1], n[2])) continue;
          // The four corners in grid units, then world (X = z, Y = x, Z = y).
          const int b = (a + 1) % 3, c = (a + 2) % 3;
          const uint32_t base = uint32_t(m.vertices.size() / 3);
          for (int q = 0; q < 4; ++q) {
            float g[3] = {float(x), float(y), float(z)};
            g[a] += float(side);
            g[b] += float(q == 1 || q == 2);
            g[c] += float(q >= 2);
            const float w[3] = {g[2] * s + origin[0], g[0] * s + origin[1], g[1] * s + origin[2]};
            for (int i = 0; i < 3; ++i) {
              m.vertices.push_back(w[i]);
              m.lo[size_t(i)] = std::min(m.lo[size_t(i)], w[i]);
              m.hi[size_t(i)] = std::max(m.hi[size_t(i)], w[i]);
            }
          }
          const uint32_t tri[6] = {base, base + 1, base + 2, base, base + 2, base + 3};
          m.triangles.insert(m.triangles.end(), tri, tri + 6);
          const uint8_t world_axis = uint8_t(a == 0 ? 1 : a == 1 ? 2 : 0);
          for (int t = 0; t < 2; ++t) {
            m.face_label.push_back(l);
            m.face_axis.push_back(world_axis);
          }
        }
      }
  return m;
}

VoxelView camera_view(const Pose& pose, int width, int height) {
  if (width < 8 || height < 8 || width > 8192 || height > 8192) fail("render", "picture size must be 8..8192 on a side");
  VoxelView v;
  v.width = width;
  v.height = height;
  v.eye = {pose[3], pose[7], pose[11]};
  v.rotation = {pose[0], pose[1], pose[2], pose[4], pose[5], pose[6], pose[8], pose[9], pose[10]};
  v.fx = 518.8579f * float(width) / 640.0f;
  v.fy = 518.8579f * float(height) / 480.0f;
  v.cx = float(width) / 2.0f;
  v.cy = float(height) / 2.0f;
  return v;
}

namespace {
std::array<float, 3> normalized(std::array<float, 3> a) {
  const float n = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  return n > 0 ? std::array<float, 3>{a[0] / n, a[1] / n, a[2] / n} : a;
}
std::array<float, 3> cross(const std::array<float, 3>& a, const std::array<float, 3>& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
}  // namespace

VoxelView overview_view(const VoxelMesh& mesh, const Pose* pose, int width, int height) {
  if (width < 8 || height < 8 || width > 8192 || height > 8192) fail("render", "picture size must be 8..8192 on a side");
  VoxelView v;
  v.width = width;
  v.height = height;
  v.fx = v.fy = 1.2f * float(std::min(width, height));
  v.cx = float(width) / 2.0f;
  v.cy = float(height) / 2.0f;
  std::array<float, 3> lo = mesh.lo, hi = mesh.hi;
  if (lo[0] > hi[0]) lo = hi = {0, 0, 0};
  const std::array<float, 3> target = {(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2};
  const float radius =
      0.5f * std::sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) + (hi[1] - lo[1]) * (hi[1] - lo[1]) + (hi[2] - lo[2]) * (hi[2] - lo[2]));
  // Azimuth of the depth camera's view (or +Y), turned 25 degrees, looking 50 degrees down.
  std::array<float, 3> fwd = {0, 1, 0};
  if (pose) {
    const std::array<float, 3> f = {(*pose)[2], (*pose)[6], 0.0f};
    if (std::fabs(f[0]) + std::fabs(f[1]) > 1e-3f) fwd = normalized(f);
  }
  const float az = 25.0f * 3.14159265f / 180.0f, el = 50.0f * 3.14159265f / 180.0f;
  const std::array<float, 3> h = {fwd[0] * std::cos(az) - fwd[1] * std::sin(az), fwd[0] * std::sin(az) + fwd[1] * std::cos(az), 0};
  const std::array<float, 3> z = normalized({h[0] * std::cos(el), h[1] * std::cos(el), -std::sin(el)});
  const float half_fov = std::atan(std::min(v.cx / v.fx, v.cy / v.fy));
  // The bounding sphere is loose for a room-shaped box: 0.9 of its tangent distance frames it.
  const float dist = 0.9f * std::max(radius, 0.1f) / std::tan(half_fov);
  v.eye = {target[0] - z[0] * dist, target[1] - z[1] * dist, target[2] - z[2] * dist};
  const std::array<float, 3> x = normalized(cross(z, {0, 0, 1}));
  const std::array<float, 3> y = cross(z, x);
  v.rotation = {x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]};
  return v;
}

RgbImage render_voxels(const VoxelMesh& mesh, const Palette& palette, const VoxelView& view) {
  for (uint8_t l : mesh.face_label)
    if (l >= palette.size()) fail("render", "label " + std::to_string(l) + " has no palette colour");
  const int w = view.width, h = view.height;
  RgbImage img(w, h, 255, 255, 255);
  if (mesh.triangles.empty()) return img;
  RayScene scene(BuildQuality::medium);
  scene.add_mesh(mesh.vertices, mesh.triangles, 0);
  scene.commit();
  constexpr int kSS = 2;  // 2x2 samples per pixel
  const std::array<float, 3> light = normalized({0.35f, 0.55f, 0.9f});
  const auto& R = view.rotation;
  std::vector<float> accum(size_t(w) * size_t(h) * 3, 0.0f);
  const int rows_per_batch = 32;
  std::vector<Ray> rays;
  std::vector<RayHit> hits;
  std::vector<float> samples;
  for (int row0 = 0; row0 < h; row0 += rows_per_batch) {
    const int row1 = std::min(h, row0 + rows_per_batch);
    rays.assign(size_t(row1 - row0) * size_t(w) * kSS * kSS, Ray{});
    size_t k = 0;
    for (int py = row0; py < row1; ++py)
      for (int px = 0; px < w; ++px)
        for (int sy = 0; sy < kSS; ++sy)
          for (int sx = 0; sx < kSS; ++sx, ++k) {
            const float u = float(px) + (float(sx) + 0.5f) / kSS, v = float(py) + (float(sy) + 0.5f) / kSS;
            const float dc[3] = {(u - view.cx) / view.fx, (v - view.cy) / view.fy, 1.0f};
            Ray& r = rays[k];
            for (int i = 0; i < 3; ++i) {
              r.origin[i] = view.eye[size_t(i)];
              r.dir[i] = R[size_t(i * 3)] * dc[0] + R[size_t(i * 3 + 1)] * dc[1] + R[size_t(i * 3 + 2)] * dc[2];
            }
          }
    hits.resize(rays.size());
    samples.resize(rays.size() * 3);
    scene.intersect(rays, hits);
#pragma omp parallel for schedule(static)
    for (int64_t j = 0; j < int64_t(rays.size()); ++j) {
      const RayHit& hit = hits[size_t(j)];
      const Ray& r = rays[size_t(j)];
      float rgb[3] = {255, 255, 255};
      if (hit.hit()) {
        const uint32_t t = hit.primitive;
        const auto& c = palette[mesh.face_label[t]];
        const int axis = mesh.face_axis[t];
        std::array<float, 3> n = {0, 0, 0};
        n[size_t(axis)] = r.dir[axis] > 0 ? -1.0f : 1.0f;
        const std::array<float, 3> d = normalized({r.dir[0], r.dir[1], r.dir[2]});
        const float lambert = std::max(0.0f, n[0] * light[0] + n[1] * light[1] + n[2] * light[2]);
        const float head = std::fabs(n[0] * d[0] + n[1] * d[1] + n[2] * d[2]);
        float shade = 0.32f + 0.43f * lambert + 0.25f * head;
        // Dark voxel edges: the hit's position within its face.
        float edge = 1.0f;
        for (int i = 0; i < 3; ++i) {
          if (i == axis) continue;
          const float p = (r.origin[i] + hit.t * r.dir[i] - mesh.origin[size_t(i)]) / mesh.voxel_size;
          const float f = p - std::floor(p);
          if (std::min(f, 1.0f - f) < 0.05f) edge = 0.55f;
        }
        shade *= edge;
        for (int i = 0; i < 3; ++i) rgb[i] = std::min(255.0f, float(c[size_t(i)]) * shade);
      }
      for (int i = 0; i < 3; ++i) samples[size_t(j) * 3 + size_t(i)] = rgb[i];
    }
    // Sample j belongs to pixel j / (kSS*kSS) of this batch; fixed order sums.
    for (size_t j = 0; j < rays.size(); ++j) {
      const size_t pix = size_t(row0) * size_t(w) + j / (kSS * kSS);
      for (size_t i = 0; i < 3; ++i) accum[pix * 3 + i] += samples[j * 3 + i];
    }
  }
  for (size_t i = 0; i < accum.size(); ++i) img.rgb[i] = uint8_t(std::lround(std::clamp(accum[i] / (kSS * kSS), 0.0f, 255.0f)));
  return img;
}

RgbImage render_depth(const DepthImage& depth, float lo, float hi) {
  if (depth.width <= 0 || depth.height <= 0 || depth.metres.size() != size_t(depth.width) * size_t(depth.height))
    fail("render", "depth buffer does not match its size");
  if (!(hi > lo)) {
    lo = 0.0f;
    hi = 0.0f;
    for (float d : depth.metres)
      if (d > 0 && std::isfinite(d)) hi = std::max(hi, d);
    if (hi <= 0) hi = 1.0f;
  }
  RgbImage img(depth.width, depth.height, 0, 0, 0);
  for (size_t i = 0; i < depth.metres.size(); ++i) {
    const float d = depth.metres[i];
    if (!(d > 0) || !std::isfinite(d)) continue;
    const double t = std::clamp(double(d - lo) / double(hi - lo), 0.0, 1.0);
    // Turbo colour map, polynomial fit (Mikhailov, Google 2019).
    const double r = 0.13572138 + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    const double g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    const double b = 0.10667330 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    img.rgb[i * 3] = uint8_t(std::lround(std::clamp(r, 0.0, 1.0) * 255));
    img.rgb[i * 3 + 1] = uint8_t(std::lround(std::clamp(g, 0.0, 1.0) * 255));
    img.rgb[i * 3 + 2] = uint8_t(std::lround(std::clamp(b, 0.0, 1.0) * 255));
  }
  return img;
}

namespace {

// 5x7 glyphs, one byte per row (bit 4 = left column), top row first.
struct Glyph {
  char c;
  uint8_t rows[7];
};
constexpr Glyph kFont[] = {
    {' ', {0, 0, 0, 0, 0, 0, 0}},
    {'0', {0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E}},
    {'1', {0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E}},
    {'2', {0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F}},
    {'3', {0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E}},
    {'4', {0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02}},
    {'5', {0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E}},
    {'6', {0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E}},
    {'7', {0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08}},
    {'8', {0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E}},
    {'9', {0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C}},
    {'A', {0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11}},
    {'B', {0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E}},
    {'C', {0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E}},
    {'D', {0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C}},
    {'E', {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F}},
    {'F', {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10}},
    {'G', {0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F}},
    {'H', {0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11}},
    {'I', {0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E}},
    {'J', {0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C}},
    {'K', {0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11}},
    {'L', {0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F}},
    {'M', {0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11}},
    {'N', {0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11}},
    {'O', {0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E}},
    {'P', {0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10}},
    {'Q', {0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D}},
    {'R', {0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11}},
    {'S', {0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E}},
    {'T', {0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04}},
    {'U', {0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E}},
    {'V', {0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04}},
    {'W', {0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A}},
    {'X', {0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11}},
    {'Y', {0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04}},
    {'Z', {0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F}},
    {'-', {0, 0, 0, 0x1F, 0, 0, 0}},
    {'.', {0, 0, 0, 0, 0, 0x0C, 0x0C}},
    {',', {0, 0, 0, 0, 0x0C, 0x04, 0x08}},
    {':', {0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0}},
    {'(', {0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02}},
    {')', {0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08}},
    {'/', {0, 0x01, 0x02, 0x04, 0x08, 0x10, 0}},
    {'%', {0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03}},
    {'+', {0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0}},
    {'_', {0, 0, 0, 0, 0, 0, 0x1F}},
    {'=', {0, 0, 0x1F, 0, 0x1F, 0, 0}},
    {'*', {0, 0x04, 0x15, 0x0E, 0x15, 0x04, 0}},
    {'\'', {0x0C, 0x04, 0x08, 0, 0, 0, 0}},
    {'!', {0x04, 0x04, 0x04, 0x04, 0x04, 0, 0x04}},
    {'?', {0x0E, 0x11, 0x01, 0x02, 0x04, 0, 0x04}},
    {'#', {0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A}},
    {'[', {0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E}},
    {']', {0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E}},
    {'<', {0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02}},
    {'>', {0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08}},
    {'&', {0x0C, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0D}},
};

const Glyph& glyph(char c) {
  if (c >= 'a' && c <= 'z') c = char(c - 'a' + 'A');
  for (const Glyph& g : kFont)
    if (g.c == c) return g;
  for (const Glyph& g : kFont)
    if (g.c == '?') return g;
  return kFont[0];
}

}  // namespace

int text_width(const std::string& text, int scale) { return text.empty() ? 0 : int(text.size()) * 6 * scale - scale; }

void draw_text(RgbImage& img, int x, int y, const std::string& text, int scale, std::array<uint8_t, 3> colour) {
  for (size_t i = 0; i < text.size(); ++i) {
    const Glyph& g = glyph(text[i]);
    const int gx = x + int(i) * 6 * scale;
    for (int row = 0; row < 7; ++row)
      for (int col = 0; col < 5; ++col) {
        if (!(g.rows[row] & (0x10 >> col))) continue;
        for (int dy = 0; dy < scale; ++dy)
          for (int dx = 0; dx < scale; ++dx) {
            const int px = gx + col * scale + dx, py = y + row * scale + dy;
            if (px < 0 || py < 0 || px >= img.width || py >= img.height) continue;
            uint8_t* p = img.px(px, py);
            p[0] = colour[0];
            p[1] = colour[1];
            p[2] = colour[2];
          }
      }
  }
}

RgbImage compose_panels(const std::vector<RgbImage>& panels, const std::vector<std::string>& captions) {
  if (panels.empty()) fail("render", "nothing to compose");
  int width = 0, height = 0;
  for (const RgbImage& p : panels) {
    width += p.width;
    height = std::max(height, p.height);
  }
  bool any_caption = false;
  for (const auto& c : captions) any_caption = any_caption || !c.empty();
  const int scale = std::max(2, panels.front().width / 200);
  const int strip = any_caption ? 7 * scale + 4 * scale : 0;
  const int gap = panels.size() > 1 ? 4 : 0;
  width += gap * int(panels.size() - 1);
  RgbImage out(width, height + strip, 255, 255, 255);
  int x0 = 0;
  for (size_t i = 0; i < panels.size(); ++i) {
    const RgbImage& p = panels[i];
    for (int y = 0; y < p.height; ++y) std::memcpy(out.px(x0, y + strip), p.px(0, y), size_t(p.width) * 3);
    if (i < captions.size() && !captions[i].empty()) {
      int s = scale;
      while (s > 1 && text_width(captions[i], s) > p.width - 4) --s;
      draw_text(out, x0 + (p.width - text_width(captions[i], s)) / 2, (strip - 7 * s) / 2, captions[i], s, {20, 20, 20});
    }
    x0 += p.width + gap;
  }
  return out;
}

std::string voxel_ply(const VoxelMesh& mesh, const Palette& palette, bool binary) {
  for (uint8_t l : mesh.face_label)
    if (l >= palette.size()) fail("export", "label " + std::to_string(l) + " has no palette colour");
  const size_t nv = mesh.vertices.size() / 3, nf = mesh.triangles.size() / 3;
  // Each face owns its 4 vertices, so a vertex's colour is its face's colour.
  std::vector<uint8_t> vcolour(nv * 3, 200);
  for (size_t t = 0; t < nf; ++t)
    for (int k = 0; k < 3; ++k) {
      const size_t v = mesh.triangles[t * 3 + size_t(k)];
      const auto& c = palette[mesh.face_label[t]];
      std::memcpy(&vcolour[v * 3], c.data(), 3);
    }
  std::string out = "ply\nformat ";
  out += binary ? "binary_little_endian 1.0\n" : "ascii 1.0\n";
  out += "comment ssc voxel mesh: exposed voxel faces, SSCNet class colours, world metres (Z up)\n";
  out += "element vertex " + std::to_string(nv) +
         "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n";
  out += "element face " + std::to_string(nf) + "\nproperty list uchar int vertex_indices\nend_header\n";
  if (binary) {
    out.reserve(out.size() + nv * 15 + nf * 13);
    for (size_t v = 0; v < nv; ++v) {
      out.append(reinterpret_cast<const char*>(&mesh.vertices[v * 3]), 12);  // little-endian host (x86-64)
      out.append(reinterpret_cast<const char*>(&vcolour[v * 3]), 3);
    }
    for (size_t t = 0; t < nf; ++t) {
      out.push_back(char(3));
      for (int k = 0; k < 3; ++k) {
        const int32_t idx = int32_t(mesh.triangles[t * 3 + size_t(k)]);
        out.append(reinterpret_cast<const char*>(&idx), 4);
      }
    }
  } else {
    char buf[128];
    for (size_t v = 0; v < nv; ++v) {
      std::snprintf(buf, sizeof buf, "%.5f %.5f %.5f %d %d %d\n", mesh.vertices[v * 3], mesh.vertices[v * 3 + 1],
                    mesh.vertices[v * 3 + 2], vcolour[v * 3], vcolour[v * 3 + 1], vcolour[v * 3 + 2]);
      out += buf;
    }
    for (size_t t = 0; t < nf; ++t) {
      std::snprintf(buf, sizeof buf, "3 %u %u %u\n", mesh.triangles[t * 3], mesh.triangles[t * 3 + 1], mesh.triangles[t * 3 + 2]);
      out += buf;
    }
  }
  return out;
}

}  // namespace ssc

// ---- loading volumes for pictures (formats readers) ----
#include "ssc/formats/npy.h"
#include "ssc/formats/taxonomy.h"

namespace ssc {

PictureLabels load_picture_labels(const std::string& path, const std::string& bin_path) {
  const auto ends_with = [](const std::string& s, const char* e) {
    const size_t n = std::strlen(e);
    return s.size() >= n && s.compare(s.size() - n, n, e) == 0;
  };
  PictureLabels out;
  LabelVolume room240;  // raw labels of the .bin (255 = outside the room)
  bool have_bin = false;
  std::array<float, 3> origin{};
  if (ends_with(path, ".bin")) {
    SceneBin scene = read_scene_bin(path);
    origin = scene.origin;
    room240 = scene.labels;
    have_bin = true;
    LabelVolume fine = scene.labels;
    map36to12_inplace(fine);
    out.labels = downsample_labels(fine, 4);
  } else {
    out.labels = read_label_volume(path);
  }
  if (!bin_path.empty() && bin_path != path) {
    SceneBin scene = read_scene_bin(bin_path);
    origin = scene.origin;
    room240 = std::move(scene.labels);
    have_bin = true;
  }
  for (uint8_t l : out.labels.data)
    if (l != 255 && l >= sscnet_palette().size())
      fail(path, "class id " + std::to_string(l) + " is not one of the 12 classes (0..11)");
  if (!have_bin) return out;
  const GridDims d = out.labels.dims;
  int factor = 0;
  for (int f : {1, 2, 4, 8})
    if (d == GridDims{240 / f, 144 / f, 240 / f}) factor = f;
  if (!factor)
    fail(path, "grid " + dims_text(d) +
                   " is not the .bin's 240x144x240 divided by 1, 2, 4 or 8");
  if (!(room240.dims == kGrid240)) fail(bin_path.empty() ? path : bin_path, "ground truth is not 240x144x240");
  out.origin = origin;
  out.voxel_size = 0.02f * float(factor);
  // Hide what lies outside the room: a coarse voxel whose block is all 255.
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) {
        bool inside = false;
        for (int dz = 0; dz < factor && !inside; ++dz)
          for (int dy = 0; dy < factor && !inside; ++dy)
            for (int dx = 0; dx < factor && !inside; ++dx)
              inside = room240.at(x * factor + dx, y * factor + dy, z * factor + dz) != 255;
        uint8_t& l = out.labels.at(x, y, z);
        if (!inside || l == 255) l = 0;
      }
  return out;
}

}  // namespace ssc
