#include "ssc/raycast.h"

#include <embree3/rtcore.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <mutex>
#include <string>

#include "ssc/formats/error.h"

namespace ssc {
namespace {

// Embree reports errors through a callback that may run on any thread (also
// inside its own build tasks). The callback must not throw through Embree, so
// it records the message and the calling wrapper function throws afterwards.
std::mutex g_error_mutex;
std::string g_error_message;  // guarded by g_error_mutex; first unreported error

const char* error_name(RTCError code) {
  switch (code) {
    case RTC_ERROR_NONE: return "no error";
    case RTC_ERROR_UNKNOWN: return "unknown error";
    case RTC_ERROR_INVALID_ARGUMENT: return "invalid argument";
    case RTC_ERROR_INVALID_OPERATION: return "invalid operation";
    case RTC_ERROR_OUT_OF_MEMORY: return "out of memory";
    case RTC_ERROR_UNSUPPORTED_CPU: return "unsupported CPU";
    case RTC_ERROR_CANCELLED: return "cancelled";
  }
  return "error";
}

void on_embree_error(void*, RTCError code, const char* str) {
  std::lock_guard lock(g_error_mutex);
  if (g_error_message.empty())
    g_error_message = std::string(error_name(code)) + (str && *str ? std::string(": ") + str : std::string());
}

// Throws the recorded error, if any, naming what the wrapper was doing.
void check_embree(RTCDevice device, const char* doing) {
  const RTCError code = device ? rtcGetDeviceError(device) : RTC_ERROR_NONE;
  std::string message;
  {
    std::lock_guard lock(g_error_mutex);
    message.swap(g_error_message);
  }
  if (code == RTC_ERROR_NONE && message.empty()) return;
  if (message.empty()) message = error_name(code);
  throw Error(std::string("embree: ") + doing + ": " + message);
}

struct Device {
  RTCDevice handle = nullptr;
  bool ray16 = false;
  Device() {
    handle = rtcNewDevice("verbose=0");
    if (!handle) {
      const RTCError code = rtcGetDeviceError(nullptr);
      throw Error(std::string("embree: cannot create a device: ") + error_name(code));
    }
    rtcSetDeviceErrorFunction(handle, on_embree_error, nullptr);
    ray16 = rtcGetDeviceProperty(handle, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) != 0;
  }
  ~Device() { rtcReleaseDevice(handle); }
};

Device& shared_device() {
  static Device device;  // thread-safe initialisation; released at exit
  return device;
}

bool finite3(const float* p) { return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]); }

// A ray Embree should see; anything else is reported as a miss without asking.
bool usable(const Ray& r) {
  return finite3(r.origin) && finite3(r.dir) && (r.dir[0] != 0 || r.dir[1] != 0 || r.dir[2] != 0) &&
         !std::isnan(r.tnear) && !std::isnan(r.tfar) && r.tnear <= r.tfar && r.tnear >= 0;
}

constexpr int64_t kParallelThreshold = 4096;

}  // namespace

struct RayScene::Impl {
  Device* device = nullptr;
  RTCScene scene = nullptr;
  BuildQuality quality = BuildQuality::medium;
  std::vector<uint32_t> user_ids;  // by Embree geometry id (= mesh index)
  size_t triangles = 0;
  bool committed = false;

  ~Impl() {
    if (scene) rtcReleaseScene(scene);
  }

  void require_committed(const char* what) const {
    if (!committed) throw Error(std::string("raycast: ") + what + " before commit()");
  }

  void fill_hit(RayHit& out, float t, unsigned geom, unsigned prim, float nx, float ny, float nz, float u,
                float v) const {
    out = RayHit{};
    if (geom == RTC_INVALID_GEOMETRY_ID) return;
    out.t = t;
    out.mesh = geom;
    out.user_id = user_ids[geom];
    out.primitive = prim;
    const float len = std::sqrt(nx * nx + ny * ny + nz * nz);
    if (len > 0) {
      out.normal[0] = nx / len;
      out.normal[1] = ny / len;
      out.normal[2] = nz / len;
    }
    out.u = u;
    out.v = v;
  }

  // Rays [begin, end) -> hits, in packets of 16 where the CPU supports them.
  void intersect_range(const Ray* rays, RayHit* hits, int64_t begin, int64_t end) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    if (device->ray16) {
      alignas(64) RTCRayHit16 packet;
      alignas(64) int valid[16];
      for (int64_t base = begin; base < end; base += 16) {
        const int n = static_cast<int>(std::min<int64_t>(16, end - base));
        int active = 0;
        for (int k = 0; k < 16; ++k) {
          const bool on = k < n && usable(rays[base + k]);
          valid[k] = on ? -1 : 0;
          active += on;
          const Ray& r = rays[base + (k < n ? k : 0)];
          packet.ray.org_x[k] = r.origin[0];
          packet.ray.org_y[k] = r.origin[1];
          packet.ray.org_z[k] = r.origin[2];
          packet.ray.dir_x[k] = r.dir[0];
          packet.ray.dir_y[k] = r.dir[1];
          packet.ray.dir_z[k] = r.dir[2];
          packet.ray.tnear[k] = r.tnear;
          packet.ray.tfar[k] = r.tfar;
          packet.ray.time[k] = 0;
          packet.ray.mask[k] = 0xFFFFFFFFu;
          packet.ray.id[k] = static_cast<unsigned>(k);
          packet.ray.flags[k] = 0;
          packet.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
          packet.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
        }
        if (active) rtcIntersect16(valid, scene, &context, &packet);
        for (int k = 0; k < n; ++k) {
          const unsigned geom = valid[k] ? packet.hit.geomID[k] : RTC_INVALID_GEOMETRY_ID;
          fill_hit(hits[base + k], packet.ray.tfar[k], geom, packet.hit.primID[k], packet.hit.Ng_x[k],
                   packet.hit.Ng_y[k], packet.hit.Ng_z[k], packet.hit.u[k], packet.hit.v[k]);
        }
      }
      return;
    }
    for (int64_t i = begin; i < end; ++i) {
      const Ray& r = rays[i];
      if (!usable(r)) {
        hits[i] = RayHit{};
        continue;
      }
      RTCRayHit rh;
      rh.ray.org_x = r.origin[0];
      rh.ray.org_y = r.origin[1];
      rh.ray.org_z = r.origin[2];
      rh.ray.dir_x = r.dir[0];
      rh.ray.dir_y = r.dir[1];
      rh.ray.dir_z = r.dir[2];
      rh.ray.tnear = r.tnear;
      rh.ray.tfar = r.tfar;
      rh.ray.time = 0;
      rh.ray.mask = 0xFFFFFFFFu;
      rh.ray.id = 0;
      rh.ray.flags = 0;
      rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
      rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
      rtcIntersect1(scene, &context, &rh);
      fill_hit(hits[i], rh.ray.tfar, rh.hit.geomID, rh.hit.primID, rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z, rh.hit.u,
               rh.hit.v);
    }
  }

  void occluded_range(const Ray* rays, uint8_t* blocked, int64_t begin, int64_t end) const {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    for (int64_t i = begin; i < end; ++i) {
      const Ray& r = rays[i];
      if (!usable(r)) {
        blocked[i] = 0;
        continue;
      }
      RTCRay ray;
      ray.org_x = r.origin[0];
      ray.org_y = r.origin[1];
      ray.org_z = r.origin[2];
      ray.dir_x = r.dir[0];
      ray.dir_y = r.dir[1];
      ray.dir_z = r.dir[2];
      ray.tnear = r.tnear;
      ray.tfar = r.tfar;
      ray.time = 0;
      ray.mask = 0xFFFFFFFFu;
      ray.id = 0;
      ray.flags = 0;
      rtcOccluded1(scene, &context, &ray);
      // Embree sets tfar to -inf when the ray is blocked.
      blocked[i] = ray.tfar == -std::numeric_limits<float>::infinity() ? 1 : 0;
    }
  }
};

RayScene::RayScene(BuildQuality quality) : impl_(std::make_unique<Impl>()) {
  impl_->device = &shared_device();
  impl_->quality = quality;
  impl_->scene = rtcNewScene(impl_->device->handle);
  check_embree(impl_->device->handle, "creating a scene");
  if (!impl_->scene) throw Error("embree: creating a scene failed");
  // Robust traversal: rays through a shared edge of two triangles (room corners,
  // box edges) must not slip through the crack.
  rtcSetSceneFlags(impl_->scene, RTC_SCENE_FLAG_ROBUST);
  rtcSetSceneBuildQuality(impl_->scene, quality == BuildQuality::low    ? RTC_BUILD_QUALITY_LOW
                                        : quality == BuildQuality::high ? RTC_BUILD_QUALITY_HIGH
                                                                        : RTC_BUILD_QUALITY_MEDIUM);
  check_embree(impl_->device->handle, "configuring a scene");
}

RayScene::~RayScene() = default;
RayScene::RayScene(RayScene&&) noexcept = default;
RayScene& RayScene::operator=(RayScene&&) noexcept = default;

uint32_t RayScene::add_mesh(std::span<const float> vertices, std::span<const uint32_t> triangles, uint32_t user_id) {
  if (!impl_) throw Error("raycast: add_mesh on a moved-from scene");
  if (impl_->committed) throw Error("raycast: add_mesh after commit()");
  if (vertices.size() % 3 != 0)
    throw Error("raycast: vertex array of " + std::to_string(vertices.size()) + " floats is not a multiple of 3");
  if (triangles.size() % 3 != 0)
    throw Error("raycast: index array of " + std::to_string(triangles.size()) + " is not a multiple of 3");
  const size_t nv = vertices.size() / 3, nt = triangles.size() / 3;
  if (nv > 0xFFFFFFFFull || nt > 0xFFFFFFFFull) throw Error("raycast: mesh too large for 32-bit indices");
  for (size_t i = 0; i < vertices.size(); ++i)
    if (!std::isfinite(vertices[i]))
      throw Error("raycast: vertex " + std::to_string(i / 3) + " of mesh " + std::to_string(impl_->user_ids.size()) +
                  " is not finite");
  for (size_t i = 0; i < triangles.size(); ++i)
    if (triangles[i] >= nv)
      throw Error("raycast: triangle " + std::to_string(i / 3) + " indexes vertex " + std::to_string(triangles[i]) +
                  " of " + std::to_string(nv));

  RTCDevice dev = impl_->device->handle;
  RTCGeometry geom = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
  check_embree(dev, "creating a triangle mesh");
  // Embree wants at least one vertex/triangle buffer element; an empty mesh
  // gets a single degenerate triangle, which never reports a hit.
  const size_t bv = std::max<size_t>(nv, 1), bt = std::max<size_t>(nt, 1);
  auto* vb = static_cast<float*>(
      rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), bv));
  auto* ib = static_cast<uint32_t*>(
      rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(uint32_t), bt));
  if (!vb || !ib) {
    rtcReleaseGeometry(geom);
    check_embree(dev, "allocating mesh buffers");
    throw Error("embree: allocating mesh buffers failed");
  }
  if (nv) std::memcpy(vb, vertices.data(), vertices.size() * sizeof(float));
  else std::fill(vb, vb + 3, 0.0f);
  if (nt) std::memcpy(ib, triangles.data(), triangles.size() * sizeof(uint32_t));
  else std::fill(ib, ib + 3, 0u);
  rtcCommitGeometry(geom);
  const unsigned id = rtcAttachGeometry(impl_->scene, geom);
  rtcReleaseGeometry(geom);
  check_embree(dev, "adding a triangle mesh");
  if (id != impl_->user_ids.size()) throw Error("embree: unexpected geometry id");
  impl_->user_ids.push_back(user_id);
  impl_->triangles += nt;
  return id;
}

void RayScene::commit() {
  if (!impl_) throw Error("raycast: commit on a moved-from scene");
  if (impl_->committed) return;
  rtcCommitScene(impl_->scene);
  check_embree(impl_->device->handle, "building the BVH");
  impl_->committed = true;
}

bool RayScene::committed() const { return impl_ && impl_->committed; }
size_t RayScene::mesh_count() const { return impl_ ? impl_->user_ids.size() : 0; }
size_t RayScene::triangle_count() const { return impl_ ? impl_->triangles : 0; }

void RayScene::intersect(std::span<const Ray> rays, std::span<RayHit> hits) const {
  if (!impl_) throw Error("raycast: intersect on a moved-from scene");
  impl_->require_committed("intersect");
  if (hits.size() != rays.size())
    throw Error("raycast: " + std::to_string(rays.size()) + " rays but room for " + std::to_string(hits.size()) +
                " hits");
  const int64_t n = static_cast<int64_t>(rays.size());
  const Impl& impl = *impl_;
  if (n < kParallelThreshold || omp_in_parallel()) {
    impl.intersect_range(rays.data(), hits.data(), 0, n);
  } else {
    // Chunks of 1024 rays (a multiple of the packet width), statically split.
    const int64_t chunks = (n + 1023) / 1024;
#pragma omp parallel for schedule(static)
    for (int64_t c = 0; c < chunks; ++c)
      impl.intersect_range(rays.data(), hits.data(), c * 1024, std::min(n, (c + 1) * 1024));
  }
  check_embree(impl_->device->handle, "intersecting rays");
}

RayHit RayScene::intersect(const Ray& ray) const {
  RayHit hit;
  intersect(std::span<const Ray>(&ray, 1), std::span<RayHit>(&hit, 1));
  return hit;
}

void RayScene::occluded(std::span<const Ray> rays, std::span<uint8_t> blocked) const {
  if (!impl_) throw Error("raycast: occluded on a moved-from scene");
  impl_->require_committed("occluded");
  if (blocked.size() != rays.size())
    throw Error("raycast: " + std::to_string(rays.size()) + " rays but room for " + std::to_string(blocked.size()) +
                " results");
  const int64_t n = static_cast<int64_t>(rays.size());
  const Impl& impl = *impl_;
  if (n < kParallelThreshold || omp_in_parallel()) {
    impl.occluded_range(rays.data(), blocked.data(), 0, n);
  } else {
    const int64_t chunks = (n + 1023) / 1024;
#pragma omp parallel for schedule(static)
    for (int64_t c = 0; c < chunks; ++c)
      impl.occluded_range(rays.data(), blocked.data(), c * 1024, std::min(n, (c + 1) * 1024));
  }
  check_embree(impl_->device->handle, "occlusion rays");
}

bool RayScene::occluded(const Ray& ray) const {
  uint8_t b = 0;
  occluded(std::span<const Ray>(&ray, 1), std::span<uint8_t>(&b, 1));
  return b != 0;
}

}  // namespace ssc
