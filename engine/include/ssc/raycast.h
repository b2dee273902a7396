// A small Embree 3 wrapper for ray casting against triangle meshes.
//
//   ssc::RayScene scene;
//   scene.add_mesh(vertices, triangles, /*user_id=*/7);   // xyz floats, 3 indices per triangle
//   scene.commit();
//   std::vector<ssc::Ray> rays = ...;  std::vector<ssc::RayHit> hits(rays.size());
//   scene.intersect(rays, hits);       // hits[i].user_id == 7, hits[i].t, .normal ...
//
// Every Embree error (reported through rtcSetDeviceErrorFunction) and every bad
// argument (NaN vertices, indices out of range, querying an uncommitted scene)
// becomes an ssc::Error whose message starts with "embree:" or "raycast:".
// After commit() the queries are const and thread-safe: any number of threads may
// call intersect()/occluded() at once. Results depend only on the rays, never on
// the thread count.
#pragma once
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <vector>

namespace ssc {

struct Ray {
  float origin[3] = {0, 0, 0};
  float dir[3] = {0, 0, 1};  // need not be unit length; t is measured in units of |dir|
  float tnear = 0.0f;
  float tfar = std::numeric_limits<float>::infinity();
};

struct RayHit {
  static constexpr uint32_t kNone = 0xFFFFFFFFu;
  float t = std::numeric_limits<float>::infinity();  // origin + t*dir is the hit point
  uint32_t mesh = kNone;     // index of the mesh in add order (0, 1, ...)
  uint32_t user_id = kNone;  // the id given to add_mesh
  uint32_t primitive = kNone;  // triangle index within that mesh
  float normal[3] = {0, 0, 0};  // unit geometric normal, (v1-v0)x(v2-v0) orientation
  float u = 0, v = 0;           // barycentrics of the hit in the triangle
  bool hit() const { return mesh != kNone; }
};

enum class BuildQuality { low, medium, high };

class RayScene {
 public:
  // The Embree device is shared by every RayScene in the process (created on
  // first use); `quality` trades BVH build time for query speed.
  explicit RayScene(BuildQuality quality = BuildQuality::medium);
  ~RayScene();
  RayScene(RayScene&&) noexcept;
  RayScene& operator=(RayScene&&) noexcept;
  RayScene(const RayScene&) = delete;
  RayScene& operator=(const RayScene&) = delete;

  // vertices: 3 floats per vertex; triangles: 3 vertex indices per triangle.
  // Returns the mesh index. Non-finite vertices, indices out of range, sizes not
  // multiples of 3 are ssc::Error. An empty mesh is allowed (it never hits).
  uint32_t add_mesh(std::span<const float> vertices, std::span<const uint32_t> triangles, uint32_t user_id);
  // Builds the BVH; no meshes may be added afterwards.
  void commit();
  bool committed() const;
  size_t mesh_count() const;
  size_t triangle_count() const;

  // Nearest hit per ray. A ray with a non-finite origin/direction or a zero
  // direction is a miss. Batches larger than a few thousand rays are split over
  // OpenMP threads when not already inside a parallel region.
  void intersect(std::span<const Ray> rays, std::span<RayHit> hits) const;
  RayHit intersect(const Ray& ray) const;
  // 1 when anything lies on the ray within [tnear, tfar], else 0.
  void occluded(std::span<const Ray> rays, std::span<uint8_t> blocked) const;
  bool occluded(const Ray& ray) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace ssc
