#include <doctest/doctest.h>

#include <cmath>
#include <thread>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/raycast.h"

namespace {

// A unit-square quad in the plane z = `z`, facing -z or +z depending on winding.
void add_quad(ssc::RayScene& scene, float z, uint32_t id) {
  const std::vector<float> v = {-1, -1, z, 1, -1, z, 1, 1, z, -1, 1, z};
  const std::vector<uint32_t> t = {0, 1, 2, 0, 2, 3};
  scene.add_mesh(v, t, id);
}

ssc::Ray ray_z(float x, float y) {
  ssc::Ray r;
  r.origin[0] = x;
  r.origin[1] = y;
  r.origin[2] = 0;
  r.dir[0] = 0;
  r.dir[1] = 0;
  r.dir[2] = 1;
  return r;
}

}  // namespace

TEST_CASE("raycast_returns_the_nearest_mesh_with_its_user_id_distance_and_normal") {
  ssc::RayScene scene;
  add_quad(scene, 3.0f, 42);
  add_quad(scene, 2.0f, 7);
  scene.commit();
  const ssc::RayHit hit = scene.intersect(ray_z(0.25f, -0.5f));
  REQUIRE(hit.hit());
  CHECK(hit.user_id == 7);
  CHECK(hit.mesh == 1);
  CHECK(hit.t == doctest::Approx(2.0f));
  // (v1-v0)x(v2-v0) of the quad's triangles points along +z.
  CHECK(std::fabs(hit.normal[2]) == doctest::Approx(1.0f));
  CHECK(hit.normal[2] > 0);
  CHECK(hit.primitive < 2);
}

TEST_CASE("raycast_batches_give_the_same_hits_as_single_rays_and_misses_stay_misses") {
  ssc::RayScene scene;
  add_quad(scene, 1.5f, 3);
  scene.commit();
  std::vector<ssc::Ray> rays;
  for (int i = 0; i < 10007; ++i) rays.push_back(ray_z(-1.5f + 3.0f * (i % 101) / 100.0f, -0.5f + (i % 7) * 0.1f));
  std::vector<ssc::RayHit> hits(rays.size());
  scene.intersect(rays, hits);
  int n_hit = 0;
  for (size_t i = 0; i < rays.size(); i += 37) {
    const ssc::RayHit one = scene.intersect(rays[i]);
    CHECK(one.hit() == hits[i].hit());
    if (one.hit()) CHECK(one.t == hits[i].t);
  }
  for (size_t i = 0; i < rays.size(); ++i) {
    const bool inside = std::fabs(rays[i].origin[0]) < 1.0f;
    if (std::fabs(std::fabs(rays[i].origin[0]) - 1.0f) > 1e-4f) CHECK(hits[i].hit() == inside);
    n_hit += hits[i].hit();
  }
  CHECK(n_hit > 0);
  std::vector<uint8_t> blocked(rays.size());
  scene.occluded(rays, blocked);
  for (size_t i = 0; i < rays.size(); ++i) CHECK((blocked[i] != 0) == hits[i].hit());
}

TEST_CASE("raycast_respects_tfar_and_treats_invalid_rays_as_misses") {
  ssc::RayScene scene;
  add_quad(scene, 2.0f, 1);
  scene.commit();
  ssc::Ray r = ray_z(0, 0);
  r.tfar = 1.5f;
  CHECK_FALSE(scene.intersect(r).hit());
  CHECK_FALSE(scene.occluded(r));
  r.tfar = 2.5f;
  CHECK(scene.occluded(r));
  ssc::Ray bad = ray_z(0, 0);
  bad.dir[2] = 0;
  CHECK_FALSE(scene.intersect(bad).hit());
  bad = ray_z(NAN, 0);
  CHECK_FALSE(scene.intersect(bad).hit());
}

TEST_CASE("raycast_queries_from_several_threads_agree") {
  ssc::RayScene scene;
  add_quad(scene, 2.0f, 1);
  scene.commit();
  std::vector<ssc::Ray> rays;
  for (int i = 0; i < 2000; ++i) rays.push_back(ray_z(-1.2f + 0.0012f * i, 0.1f));
  std::vector<ssc::RayHit> a(rays.size()), b(rays.size());
  std::thread t1([&] { scene.intersect(rays, a); });
  std::thread t2([&] { scene.intersect(rays, b); });
  t1.join();
  t2.join();
  for (size_t i = 0; i < rays.size(); ++i) {
    CHECK(a[i].hit() == b[i].hit());
    CHECK(a[i].t == b[i].t);
  }
}

TEST_CASE("raycast_rejects_bad_meshes_and_queries_before_commit") {
  ssc::RayScene scene;
  const std::vector<float> v = {0, 0, 0, 1, 0, 0, 0, 1, 0};
  const std::vector<uint32_t> bad_index = {0, 1, 3};
  CHECK_THROWS_AS(scene.add_mesh(v, bad_index, 0), ssc::Error);
  const std::vector<float> nan_v = {0, 0, 0, 1, NAN, 0, 0, 1, 0};
  const std::vector<uint32_t> t = {0, 1, 2};
  CHECK_THROWS_WITH_AS(scene.add_mesh(nan_v, t, 0), doctest::Contains("not finite"), ssc::Error);
  const std::vector<float> short_v = {0, 0};
  CHECK_THROWS_AS(scene.add_mesh(short_v, t, 0), ssc::Error);
  CHECK_THROWS_WITH_AS(scene.intersect(ray_z(0, 0)), doctest::Contains("before commit"), ssc::Error);
  scene.add_mesh(v, t, 5);
  scene.add_mesh({}, {}, 6);  // empty meshes are allowed and never hit
  scene.commit();
  CHECK_THROWS_AS(scene.add_mesh(v, t, 0), ssc::Error);
  std::vector<ssc::Ray> rays(3);
  std::vector<ssc::RayHit> hits(2);
  CHECK_THROWS_AS(scene.intersect(rays, hits), ssc::Error);
  ssc::Ray r;
  r.origin[0] = 0.2f;
  r.origin[1] = 0.2f;
  r.origin[2] = -1;
  const ssc::RayHit h = scene.intersect(r);
  REQUIRE(h.hit());
  CHECK(h.user_id == 5);
}
