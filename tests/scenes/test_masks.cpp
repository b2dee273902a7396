// Mask codes: an analytic scene with known answers, the real NYU sample against
// SSCNet's TSDF-sign rule, determinism over thread counts, bad input.
#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>
#include <cstdio>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/visibility.h"
#include "test_support.h"

using namespace ssc;

namespace {

// Camera at world (0, 0, 0.75) looking along world +X (grid z), x right = world
// -Y, y down = world -Z. A fronto-parallel wall at depth kWall.
constexpr float kWall = 1.52f;
constexpr float kUnit = 0.05f;

struct Analytic {
  Intrinsics in;
  Pose pose{};
  std::array<float, 3> origin{0.5f, -1.0f, 0.0f};
  DepthImage depth;
  LabelVolume labels;
  MaskOptions opt;

  Analytic() {
    in.width = 64;
    in.height = 48;
    in.fx = in.fy = 50.0f;
    in.cx = 32.0f;
    in.cy = 24.0f;
    pose = {0, 0, 1, 0.0f, -1, 0, 0, 0.0f, 0, -1, 0, 0.75f, 0, 0, 0, 1};
    depth.width = 64;
    depth.height = 48;
    depth.metres.assign(64 * 48, kWall);
    opt.dims = GridDims{40, 30, 40};
    opt.voxel_size = kUnit;
    labels = LabelVolume(opt.dims, 0);
  }
  // Camera coordinates of a voxel centre.
  std::array<float, 3> cam(int x, int y, int z) const {
    const float wx = (z + 0.5f) * kUnit + origin[0], wy = (x + 0.5f) * kUnit + origin[1], wz = (y + 0.5f) * kUnit + origin[2];
    return {-wy, -(wz - 0.75f), wx};
  }
};

}  // namespace

TEST_CASE("codes_of_a_wall_in_front_of_the_camera_are_free_before_occluded_behind_and_minus3_outside_view") {
  Analytic a;
  const FloatVolume c = compute_mask_codes(a.depth, a.in, a.pose, a.origin, a.labels, a.opt);
  const int surface_z = int(std::floor((kWall - a.origin[0]) / kUnit));
  int64_t checked_free = 0, checked_occ = 0, checked_out = 0;
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 30; ++y)
      for (int x = 0; x < 40; ++x) {
        const auto p = a.cam(x, y, z);
        const float u = a.in.fx * p[0] / p[2] + a.in.cx, v = a.in.fy * p[1] / p[2] + a.in.cy;
        const float code = c.at(x, y, z);
        if (z == surface_z) {
          // Inside the view the wall's points fill this slab.
          if (u > 1 && u < 62 && v > 1 && v < 46) CHECK(code == mask_code::surface);
          continue;
        }
        if (u < -1.5f || u > 64.5f || v < -1.5f || v > 48.5f) {
          CHECK(code == mask_code::out_of_view);
          ++checked_out;
        } else if (u > 1 && u < 62 && v > 1 && v < 46) {
          if (p[2] < kWall) {
            CHECK(code == mask_code::free_space);
            ++checked_free;
          } else {
            CHECK(code == mask_code::occluded);
            ++checked_occ;
          }
        }
      }
  CHECK(checked_free > 1000);
  CHECK(checked_occ > 1000);
  CHECK(checked_out > 1000);
}

TEST_CASE("ceiling_row_takes_the_highest_ceiling_row_else_occupied_else_the_top_with_any_thread_count") {
  // A volume with its planes scanned in parallel: the highest row wins
  // whichever plane holds it and whichever thread sees it first.
  const int before = omp_get_max_threads();
  for (int threads : {1, 2, 3}) {
    omp_set_num_threads(threads);
    CAPTURE(threads);
    LabelVolume v(GridDims{12, 20, 37}, 0);
    CHECK(ceiling_row(v) == 19);  // nothing occupied: the top row
    for (int z = 0; z < 37; ++z) v.at(5, 19, z) = 255;  // outside the room is not occupied
    CHECK(ceiling_row(v) == 19);
    v.at(3, 7, 36) = 4;  // occupied, last plane
    v.at(1, 9, 2) = 11;  // occupied, higher, an early plane
    CHECK(ceiling_row(v) == 9);
    v.at(0, 4, 30) = 1;  // a ceiling voxel: it decides, though lower
    CHECK(ceiling_row(v) == 4);
    v.at(11, 6, 0) = 1;
    v.at(2, 5, 20) = 1;
    CHECK(ceiling_row(v) == 6);
    v.at(7, 18, 36) = 1;  // the highest, in the last plane
    CHECK(ceiling_row(v) == 18);
  }
  omp_set_num_threads(before);
}

TEST_CASE("codes_mark_missing_depth_outside_room_and_above_ceiling") {
  Analytic a;
  // A hole of missing depth in the middle of the image.
  for (int v = 16; v < 32; ++v)
    for (int u = 20; u < 44; ++u) a.depth.metres[size_t(v) * 64 + size_t(u)] = 0.0f;
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 30; ++y)
      for (int x = 0; x < 3; ++x) a.labels.at(x, y, z) = 255;
  a.labels.at(20, 22, 35) = 1;  // a ceiling voxel at row 22
  CHECK(ceiling_row(a.labels) == 22);
  const FloatVolume c = compute_mask_codes(a.depth, a.in, a.pose, a.origin, a.labels, a.opt);
  int64_t holes = 0;
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 30; ++y)
      for (int x = 0; x < 40; ++x) {
        const float code = c.at(x, y, z);
        if (x < 3) {
          CHECK(code == mask_code::outside_room);
          continue;
        }
        if (y > 22) {
          CHECK(code == mask_code::above_ceiling);
          continue;
        }
        const auto p = a.cam(x, y, z);
        const float u = a.in.fx * p[0] / p[2] + a.in.cx, v = a.in.fy * p[1] / p[2] + a.in.cy;
        if (u > 21 && u < 42 && v > 17 && v < 30) {
          CHECK(code == mask_code::missing_depth);
          ++holes;
        }
      }
  CHECK(holes > 100);
}

TEST_CASE("depth_mesh_drops_triangles_across_discontinuities") {
  DepthImage d;
  d.width = 8;
  d.height = 4;
  d.metres.assign(32, 2.0f);
  Intrinsics in;
  in.width = 8;
  in.height = 4;
  in.cx = 4;
  in.cy = 2;
  const DepthMesh flat = build_depth_mesh(d, in);
  CHECK(flat.vertices.size() == 32 * 3);
  CHECK(flat.triangles.size() == 7 * 3 * 2 * 3);
  for (int v = 0; v < 4; ++v)
    for (int u = 4; u < 8; ++u) d.metres[size_t(v) * 8 + size_t(u)] = 3.0f;  // a step between columns 3 and 4
  const DepthMesh step = build_depth_mesh(d, in);
  CHECK(step.triangles.size() == 6 * 3 * 2 * 3);
  d.metres[0] = 0.0f;  // one missing corner leaves one triangle of that quad
  CHECK(build_depth_mesh(d, in).triangles.size() == (6 * 3 * 2 - 1) * 3);
}

TEST_CASE("downsampled_codes_are_block_means") {
  FloatVolume c(GridDims{8, 4, 4}, 1.0f);
  c.at(0, 0, 0) = -1.0f;
  c.at(1, 0, 0) = -5.0f;
  const FloatVolume d = downsample_codes(c, 4);
  CHECK(d.dims == GridDims{2, 1, 1});
  CHECK(d.at(0, 0, 0) == doctest::Approx((62.0 - 1.0 - 5.0) / 64.0));
  CHECK(d.at(1, 0, 0) == 1.0f);
  CHECK_THROWS_AS(downsample_codes(FloatVolume(GridDims{6, 4, 4}, 1.0f), 4), Error);
}

TEST_CASE("mask_codes_reject_a_depth_frame_of_the_wrong_size_and_bad_poses") {
  Analytic a;
  DepthImage small = a.depth;
  small.width = 32;
  small.metres.resize(32 * 48);
  CHECK_THROWS_AS(compute_mask_codes(small, a.in, a.pose, a.origin, a.labels, a.opt), Error);
  Pose bad = a.pose;
  bad[3] = std::nanf("");
  CHECK_THROWS_AS(compute_mask_codes(a.depth, a.in, bad, a.origin, a.labels, a.opt), Error);
  LabelVolume wrong(GridDims{10, 10, 10}, 0);
  CHECK_THROWS_AS(compute_mask_codes(a.depth, a.in, a.pose, a.origin, wrong, a.opt), Error);
}

namespace {
struct Sample {
  SceneBin bin;
  DepthImage depth;
};
const Sample* sample() {
  static std::optional<Sample> s;
  static bool tried = false;
  if (!tried) {
    tried = true;
    if (auto dir = test::nyu_sample_dir()) {
      s = Sample{read_scene_bin(*dir + "/NYU0001_0000.bin"), read_depth(*dir + "/NYU0001_0000.png")};
    }
  }
  return s ? &*s : nullptr;
}
}  // namespace

TEST_CASE("masks_on_the_nyu_sample_agree_with_the_tsdf_sign_rule_where_it_is_unambiguous") {
  const Sample* s = sample();
  if (!s) return;
  const Intrinsics in;
  const FloatVolume c = compute_mask_codes(s->depth, in, s->bin.pose, s->bin.origin, s->bin.labels);
  const auto n = count_codes(c);
  CHECK(n[5] == 6470381);  // every 255 voxel is outside the room
  CHECK(n[0] > 10000);
  CHECK(n[1] > 100000);
  CHECK(n[2] > 100000);
  // SSCNet's TSDF-sign rule (protocol 4.3: the voxel's min corner, the rounded
  // pixel, sign(d - z)), restricted to voxels where it is unambiguous: the
  // pixel's 5x5 neighbourhood is valid, in [0.5, 8] m and free of depth edges
  // (spread < 5%), and the voxel lies more than 0.1 m off the observed depth.
  // SSCNet samples the min corner, ssc the centre; they project up to a few
  // pixels apart, so the strict set asks the same of the centre's pixel too.
  const Pose& P = s->bin.pose;
  const auto& o = s->bin.origin;
  const auto d_at = [&](int u, int v) { return s->depth.metres[size_t(v) * 640 + size_t(u)]; };
  // Sign of (d - z) at a grid point if unambiguous there, else 0.
  const auto sign_at = [&](float gx, float gy, float gz) {
    const float wx = gz * 0.02f + o[0] - P[3], wy = gx * 0.02f + o[1] - P[7], wz = gy * 0.02f + o[2] - P[11];
    const float cx = P[0] * wx + P[4] * wy + P[8] * wz, cy = P[1] * wx + P[5] * wy + P[9] * wz,
                cz = P[2] * wx + P[6] * wy + P[10] * wz;
    if (cz <= 0) return 0;
    const int pu = int(std::lround(518.8579f * cx / cz + 320.0f)), pv = int(std::lround(518.8579f * cy / cz + 240.0f));
    if (pu < 2 || pv < 2 || pu > 637 || pv > 477) return 0;
    const float d = d_at(pu, pv);
    if (d < 0.5f || d > 8.0f) return 0;
    float lo = d, hi = d;
    for (int dv = -2; dv <= 2; ++dv)
      for (int du = -2; du <= 2; ++du) {
        const float e = d_at(pu + du, pv + dv);
        lo = std::min(lo, e);
        hi = std::max(hi, e);
      }
    if (lo < 0.5f || hi - lo > 0.05f * lo) return 0;
    if (std::fabs(d - cz) < 0.1f) return 0;
    return d > cz ? 1 : -1;
  };
  int64_t compared = 0, agree = 0, strict = 0, strict_agree = 0;
  for (int z = 0; z < 240; ++z)
    for (int y = 0; y < 144; ++y)
      for (int x = 0; x < 240; ++x) {
        const float code = c.at(x, y, z);
        if (code != 1.0f && code != -1.0f) continue;
        const int corner = sign_at(float(x), float(y), float(z));
        if (corner == 0) continue;
        ++compared;
        agree += float(corner) == code;
        if (sign_at(x + 0.5f, y + 0.5f, z + 0.5f) != corner) continue;
        ++strict;
        strict_agree += float(corner) == code;
      }
  const double share = double(agree) / double(compared), strict_share = double(strict_agree) / double(strict);
  std::printf("masks vs TSDF-sign rule on NYU0001_0000: corner-unambiguous %lld of %lld agree (%.4f%%); "
              "corner-and-centre-unambiguous %lld of %lld agree (%.4f%%)\n",
              static_cast<long long>(agree), static_cast<long long>(compared), 100.0 * share,
              static_cast<long long>(strict_agree), static_cast<long long>(strict), 100.0 * strict_share);
  CHECK(compared > 500000);
  CHECK(share > 0.999);
  CHECK(strict > 500000);
  CHECK(strict_share > 0.9999);
  CHECK(depth_room_agreement(s->depth, in, s->bin.pose, s->bin.origin, s->bin.labels) > 0.5);
}

TEST_CASE("mask_codes_are_identical_with_one_and_two_threads") {
  const Sample* s = sample();
  if (!s) return;
  const Intrinsics in;
  const int before = omp_get_max_threads();
  omp_set_num_threads(1);
  const FloatVolume c1 = compute_eval_codes(s->depth, in, s->bin, 60);
  omp_set_num_threads(2);
  const FloatVolume c2 = compute_eval_codes(s->depth, in, s->bin, 60);
  omp_set_num_threads(before);
  CHECK(c1.dims == kGrid60);
  CHECK(c1.data == c2.data);
}
