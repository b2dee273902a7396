#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>
#include <algorithm>
#include <limits>
#include <optional>
#include <random>
#include <thread>

#include "edt.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

namespace {

// SSCNet's depth2Grid, transcribed.
std::vector<uint8_t> reference_surface(const ssc::DepthImage& depth, const ssc::Intrinsics& k, const ssc::Pose& P,
                                       const std::array<float, 3>& o, ssc::GridDims dims, float unit) {
  std::vector<uint8_t> bin(size_t(dims.count()), 0);
  for (int pixel_x = 0; pixel_x < depth.width; ++pixel_x)
    for (int pixel_y = 0; pixel_y < depth.height; ++pixel_y) {
      const float point_depth = depth.metres[size_t(pixel_y * depth.width + pixel_x)];
      float pc[3] = {(pixel_x - k.cx) * point_depth / k.fx, (pixel_y - k.cy) * point_depth / k.fy, point_depth};
      float pb[3];
      for (int r = 0; r < 3; ++r) pb[r] = P[size_t(r * 4)] * pc[0] + P[size_t(r * 4 + 1)] * pc[1] + P[size_t(r * 4 + 2)] * pc[2];
      for (int r = 0; r < 3; ++r) pb[r] = pb[r] + P[size_t(r * 4 + 3)];
      const float fz = std::floor((pb[0] - o[0]) / unit), fx = std::floor((pb[1] - o[1]) / unit),
                  fy = std::floor((pb[2] - o[2]) / unit);
      if (fx >= 0 && fx < dims.x && fy >= 0 && fy < dims.y && fz >= 0 && fz < dims.z)
        bin[size_t(dims.index(int(fx), int(fy), int(fz)))] = 1;
    }
  return bin;
}

// SSCNet's SquaredDistanceTransform for one voxel: search the +-12 cube.
float reference_voxel(const std::vector<uint8_t>& bin, const ssc::DepthImage& depth, const ssc::Intrinsics& k,
                      const ssc::Pose& P, const std::array<float, 3>& o, ssc::GridDims dims, float unit, int x, int y,
                      int z, int search_region = 12) {
  const int64_t vox_idx = dims.index(x, y, z);
  if (bin[size_t(vox_idx)] > 0) return 0.0f;
  float pb[3] = {float(z) * unit + o[0], float(x) * unit + o[1], float(y) * unit + o[2]};
  pb[0] = pb[0] - P[3];
  pb[1] = pb[1] - P[7];
  pb[2] = pb[2] - P[11];
  float pc[3];
  pc[0] = P[0] * pb[0] + P[4] * pb[1] + P[8] * pb[2];
  pc[1] = P[1] * pb[0] + P[5] * pb[1] + P[9] * pb[2];
  pc[2] = P[2] * pb[0] + P[6] * pb[1] + P[10] * pb[2];
  if (pc[2] <= 0) return 1.0f;
  const float rx = roundf(k.fx * (pc[0] / pc[2]) + k.cx), ry = roundf(k.fy * (pc[1] / pc[2]) + k.cy);
  if (rx < 0 || rx >= depth.width || ry < 0 || ry >= depth.height) return 1.0f;
  const int pixel_x = int(rx), pixel_y = int(ry);
  const float point_depth = depth.metres[size_t(pixel_y * depth.width + pixel_x)];
  if (point_depth < 0.5f || point_depth > 8.0f) return 1.0f;
  float sign;
  if (std::abs(point_depth - pc[2]) < 0.0001) sign = 1;
  else sign = (point_depth - pc[2]) / std::abs(point_depth - pc[2]);
  float v = sign;
  for (int iix = std::max(0, x - search_region); iix < std::min(dims.x, x + search_region + 1); iix++)
    for (int iiy = std::max(0, y - search_region); iiy < std::min(dims.y, y + search_region + 1); iiy++)
      for (int iiz = std::max(0, z - search_region); iiz < std::min(dims.z, z + search_region + 1); iiz++) {
        if (bin[size_t(dims.index(iix, iiy, iiz))] > 0) {
          const float xd = float(std::abs(x - iix)), yd = float(std::abs(y - iiy)), zd = float(std::abs(z - iiz));
          const float t = sqrtf(xd * xd + yd * yd + zd * zd) / float(search_region);
          if (t < std::abs(v)) v = t * sign;
        }
      }
  return v;
}

float reference_flip(float value) {
  float sign;
  if (std::abs(value) < 0.001) sign = 1;
  else sign = value / std::abs(value);
  return float(sign * std::max(0.001, 1.0 - std::abs(value)));
}

struct Sample {
  ssc::SceneBin bin;
  ssc::DepthImage depth;
};

std::optional<Sample> load_sample() {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return std::nullopt;
  Sample s;
  s.bin = ssc::read_scene_bin_header(*dir + "/NYU0001_0000.bin");
  s.depth = ssc::read_depth(*dir + "/NYU0001_0000.png", ssc::DepthEncoding::sscnet_png, 640, 480);
  return s;
}

// The squared distance to the nearest mask voxel, kEdtFar above cap, by
// trying every mask voxel.
std::vector<uint16_t> brute_force_edt(const std::vector<uint8_t>& mask, ssc::GridDims dims, int cap) {
  std::vector<uint16_t> out(size_t(dims.count()));
  for (int z = 0; z < dims.z; ++z)
    for (int y = 0; y < dims.y; ++y)
      for (int x = 0; x < dims.x; ++x) {
        int64_t best = INT64_MAX;
        for (int zz = 0; zz < dims.z; ++zz)
          for (int yy = 0; yy < dims.y; ++yy)
            for (int xx = 0; xx < dims.x; ++xx)
              if (mask[size_t(dims.index(xx, yy, zz))])
                best = std::min<int64_t>(best, (x - xx) * (x - xx) + (y - yy) * (y - yy) + (z - zz) * (z - zz));
        out[size_t(dims.index(x, y, z))] = best <= cap ? uint16_t(best) : ssc::detail::kEdtFar;
      }
  return out;
}

}  // namespace

TEST_CASE("squared_edt_matches_brute_force_on_random_masks") {
  std::mt19937 rng(11);
  const ssc::GridDims dims{23, 17, 19};
  // Caps 143 and 1000: lower envelopes; 8 and 24 (1-D limits 2 and 4): windows.
  for (int trial = 0; trial < 5; ++trial) {
    std::vector<uint8_t> mask(size_t(dims.count()), 0);
    for (auto& m : mask) m = (rng() % 200) < uint32_t(1 + (trial % 3) * 3);
    const int cap = trial == 2 ? 1000 : trial == 3 ? 8 : trial == 4 ? 24 : 143;
    REQUIRE(ssc::detail::squared_edt(mask, dims, cap) == brute_force_edt(mask, dims, cap));
  }
  for (int cap : {143, 8}) {
    const auto empty = ssc::detail::squared_edt(std::vector<uint8_t>(size_t(dims.count()), 0), dims, cap);
    CHECK(std::all_of(empty.begin(), empty.end(), [](uint16_t v) { return v == ssc::detail::kEdtFar; }));
  }
  // The same values with 1, 2, 3 and 8 threads (the windows' z pass splits
  // the grid into one share per thread), also on grids with fewer planes or
  // voxels than threads; 1 thread against brute force on the tiny ones.
  const int threads = omp_get_max_threads();
  for (const ssc::GridDims g : {dims, ssc::GridDims{5, 4, 2}, ssc::GridDims{4, 3, 5}, ssc::GridDims{1, 1, 7}}) {
    std::vector<uint8_t> mask(size_t(g.count()), 0);
    for (auto& m : mask) m = (rng() % (g.count() > 100 ? 50 : 4)) == 0;
    for (int cap : {8, 24, 143}) {
      omp_set_num_threads(1);
      const auto one = ssc::detail::squared_edt(mask, g, cap);
      if (g.count() < 100) REQUIRE(one == brute_force_edt(mask, g, cap));
      for (int t : {2, 3, 8}) {
        omp_set_num_threads(t);
        const auto other = ssc::detail::squared_edt(mask, g, cap);
        CHECK(other == one);
      }
      omp_set_num_threads(threads);
    }
  }
}

TEST_CASE("nyu_sample_ftsdf_matches_sscnet_cube_search_voxel_for_voxel") {
  auto s = load_sample();
  if (!s) return;
  const ssc::Intrinsics k;
  const auto r = ssc::compute_tsdf(s->depth, k, s->bin.pose, s->bin.origin);
  REQUIRE(r.tsdf.dims == ssc::kGrid240);
  const auto bin = reference_surface(s->depth, k, s->bin.pose, s->bin.origin, ssc::kGrid240, 0.02f);
  int64_t surface = 0;
  for (uint8_t b : bin) surface += b;
  CHECK(surface > 10000);
  // Every voxel whose value is near a surface is a candidate, plus random ones.
  std::vector<int64_t> near, all;
  for (int64_t i = 0; i < ssc::kGrid240.count(); ++i) {
    const float v = r.unflipped.data[size_t(i)];
    if (std::abs(v) < 1.0f) near.push_back(i);
  }
  REQUIRE(near.size() > 10000);
  std::mt19937 rng(5);
  for (int n = 0; n < 2500; ++n) all.push_back(near[rng() % near.size()]);
  for (int n = 0; n < 2500; ++n) all.push_back(int64_t(rng() % uint32_t(ssc::kGrid240.count())));
  int64_t mismatches = 0, occluded = 0, visible = 0;
  for (int64_t i : all) {
    const int x = int(i % 240), y = int((i / 240) % 144), z = int(i / (240 * 144));
    const float want = reference_voxel(bin, s->depth, k, s->bin.pose, s->bin.origin, ssc::kGrid240, 0.02f, x, y, z);
    mismatches += r.unflipped.data[size_t(i)] != want;
    mismatches += r.tsdf.data[size_t(i)] != reference_flip(want);
    occluded += want < 0;
    visible += want > 0 && want < 1;
  }
  CHECK(mismatches == 0);
  CHECK(occluded > 100);
  CHECK(visible > 100);
  // Every voxel of a 16^3 sub-block through the surface band.
  const int64_t c = near[near.size() / 2];
  const int cx = std::clamp(int(c % 240) - 8, 0, 224), cy = std::clamp(int((c / 240) % 144) - 8, 0, 128),
            cz = std::clamp(int(c / (240 * 144)) - 8, 0, 224);
  int64_t block_mismatches = 0;
  for (int z = cz; z < cz + 16; ++z)
    for (int y = cy; y < cy + 16; ++y)
      for (int x = cx; x < cx + 16; ++x) {
        const float want = reference_voxel(bin, s->depth, k, s->bin.pose, s->bin.origin, ssc::kGrid240, 0.02f, x, y, z);
        block_mismatches += r.unflipped.at(x, y, z) != want;
        block_mismatches += r.tsdf.at(x, y, z) != reference_flip(want);
      }
  CHECK(block_mismatches == 0);
}

TEST_CASE("ftsdf_flip_values_follow_the_protocol") {
  auto s = load_sample();
  if (!s) return;
  const auto r = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  int64_t ones = 0, first_occluded = 0, far_visible = 0, far_occluded = 0, bad = 0;
  const float first = float(-(1.0 - double(1.0f / 12.0f)));
  for (size_t i = 0; i < r.tsdf.data.size(); ++i) {
    const float u = r.unflipped.data[i], f = r.tsdf.data[i];
    if (u == 0.0f) {
      bad += f != 1.0f;
      ++ones;
    } else if (u == -1.0f / 12.0f) {
      bad += f != first;
      ++first_occluded;
    } else if (u == 1.0f) {
      bad += f != 0.001f;
      ++far_visible;
    } else if (u == -1.0f) {
      bad += f != -0.001f;
      ++far_occluded;
    }
    bad += !(std::abs(f) <= 1.0f && std::abs(f) >= 0.001f);
  }
  CHECK(bad == 0);
  CHECK(ones > 0);
  CHECK(first_occluded > 0);
  CHECK(far_visible > 0);
  CHECK(far_occluded > 0);
}

TEST_CASE("ftsdf_is_identical_for_1_and_2_threads") {
  auto s = load_sample();
  if (!s) return;
  const int saved = omp_get_max_threads();
  omp_set_num_threads(1);
  const auto a = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  omp_set_num_threads(2);
  const auto b = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  omp_set_num_threads(saved);
  CHECK(a.tsdf.data == b.tsdf.data);
  CHECK(a.unflipped.data == b.unflipped.data);
}

TEST_CASE("ftsdf_edgenet_variant_and_coarse_grid_options") {
  auto s = load_sample();
  if (!s) return;
  ssc::TsdfOptions e;
  e.variant = ssc::TsdfVariant::edgenet;
  const auto base = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  const auto edge = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, e);
  int64_t differ = 0, bad = 0;
  for (size_t i = 0; i < base.tsdf.data.size(); ++i) {
    if (base.unflipped.data[i] == 1.0f && edge.unflipped.data[i] == 0.0f) {
      bad += edge.tsdf.data[i] != 1.0f;  // untouched voxels look like surface
      ++differ;
    } else {
      bad += base.tsdf.data[i] != edge.tsdf.data[i];
    }
  }
  CHECK(differ > 0);
  CHECK(bad == 0);
  // The Real-Time input: 60x36x60 at 0.08 m, truncation 0.24 m = 3 voxels.
  ssc::TsdfOptions c;
  c.dims = ssc::kGrid60;
  c.voxel_size = 0.08f;
  c.truncation_voxels = 3;
  const auto coarse = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, c);
  CHECK(coarse.tsdf.dims == ssc::kGrid60);
  const auto bin = reference_surface(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, ssc::kGrid60, 0.08f);
  int64_t mismatches = 0;
  for (int z = 0; z < 60; ++z)
    for (int y = 0; y < 36; y += 5)
      for (int x = 0; x < 60; ++x)
        mismatches += coarse.unflipped.at(x, y, z) != reference_voxel(bin, s->depth, ssc::Intrinsics{}, s->bin.pose,
                                                                      s->bin.origin, ssc::kGrid60, 0.08f, x, y, z, 3);
  CHECK(mismatches == 0);
}

TEST_CASE("ftsdf_rejects_bad_options_and_inputs") {
  ssc::DepthImage d;
  d.width = 64;
  d.height = 48;
  d.metres.assign(64 * 48, 1.0f);
  ssc::Pose p{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  const std::array<float, 3> o{0, 0, 0};
  CHECK_THROWS_WITH_AS(ssc::compute_tsdf(d, ssc::Intrinsics{}, p, o), doctest::Contains("intrinsics are for 640x480"),
                       ssc::Error);
  ssc::Intrinsics k;
  k.width = 64;
  k.height = 48;
  ssc::TsdfOptions bad;
  bad.truncation_voxels = 0;
  CHECK_THROWS_AS(ssc::compute_tsdf(d, k, p, o, bad), ssc::Error);
  bad = {};
  bad.voxel_size = std::nanf("");
  CHECK_THROWS_AS(ssc::compute_tsdf(d, k, p, o, bad), ssc::Error);
  bad = {};
  bad.dims = {100000, 100000, 100000};
  CHECK_THROWS_AS(ssc::compute_tsdf(d, k, p, o, bad), ssc::Error);
  p[5] = std::nanf("");
  CHECK_THROWS_WITH_AS(ssc::compute_tsdf(d, k, p, o), doctest::Contains("NaN"), ssc::Error);
  CHECK_THROWS_AS(ssc::parse_tsdf_variant("sgc"), ssc::Error);
}

TEST_CASE("block_mean_of_the_sample_tsdf_marks_occluded_60_voxels") {
  auto s = load_sample();
  if (!s) return;
  const auto r = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  const auto m = ssc::block_mean_tsdf(r.unflipped, 4);
  CHECK(m.dims == ssc::kGrid60);
  int64_t occluded = 0;
  for (float v : m.data) occluded += v < -0.5f;
  CHECK(occluded > 1000);
}

TEST_CASE("ftsdf_reused_scratch_gives_the_same_result_as_a_fresh_thread") {
  auto s = load_sample();
  if (!s) return;
  ssc::DepthImage half = s->depth;
  for (size_t i = 0; i < half.metres.size(); i += 2) half.metres[i] = 0.0f;
  const auto a = ssc::compute_tsdf(s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  ssc::TsdfResult b;  // after a, on the same thread's scratch
  ssc::compute_tsdf_into(b, half, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);
  ssc::TsdfResult fresh;
  std::thread([&] { ssc::compute_tsdf_into(fresh, half, ssc::Intrinsics{}, s->bin.pose, s->bin.origin); }).join();
  CHECK(b.tsdf.data == fresh.tsdf.data);
  CHECK(b.tsdf.data != a.tsdf.data);
  ssc::compute_tsdf_into(b, s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin);  // reuses b's volumes too
  CHECK(b.tsdf.data == a.tsdf.data);
  CHECK(b.unflipped.data == a.unflipped.data);
}

// A NaN, infinite or negative depth anywhere is refused (the check runs row by
// row inside the back-projection pass), and the surface marks the refused
// frame left are cleared: the next frame on the same thread's scratch, on
// either grid (cleared whole or by its list), is the fresh result.
TEST_CASE("ftsdf_refuses_nan_inf_and_negative_depths_in_any_row_and_leaves_no_marks") {
  auto s = load_sample();
  if (!s) return;
  for (const ssc::GridDims grid : {ssc::GridDims{60, 36, 60}, ssc::kGrid240}) {
    CAPTURE(grid.x);
    ssc::TsdfOptions opt;
    opt.dims = grid;
    opt.voxel_size = grid.x == 60 ? 0.08f : 0.02f;
    opt.truncation_voxels = grid.x == 60 ? 3 : 12;
    ssc::TsdfResult fresh;
    std::thread([&] { ssc::compute_tsdf_into(fresh, s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, opt); })
        .join();
    const size_t n = s->depth.metres.size(), w = size_t(s->depth.width);
    for (const float v : {std::nanf(""), std::numeric_limits<float>::infinity(), -0.5f})
      for (const size_t at : {size_t(0), n / 2 + 7, n - 1, n - w}) {
        ssc::DepthImage d = s->depth;
        d.metres[at] = v;
        ssc::TsdfResult r;
        CHECK_THROWS_WITH_AS(ssc::compute_tsdf_into(r, d, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, opt),
                             doctest::Contains("depth holds NaN, inf or a negative value"), ssc::Error);
      }
    ssc::TsdfResult after;
    ssc::compute_tsdf_into(after, s->depth, ssc::Intrinsics{}, s->bin.pose, s->bin.origin, opt);
    CHECK(after.tsdf.data == fresh.tsdf.data);
    CHECK(after.unflipped.data == fresh.unflipped.data);
  }
}
