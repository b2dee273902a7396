#include <doctest/doctest.h>
#include <omp.h>

#include <algorithm>
#include <map>
#include <random>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

namespace {

// SSCNet's DownsampleLabel for one block, transcribed literally (mode() and
// modeLargerZero() with their "count the equal values after n" rule).
uint8_t reference_block(const ssc::LabelVolume& l, int bx, int by, int bz) {
  std::vector<float> vals;
  int zero_count = 0;
  for (int x = bx * 4; x < bx * 4 + 4; ++x)
    for (int y = by * 4; y < by * 4 + 4; ++y)
      for (int z = bz * 4; z < bz * 4 + 4; ++z) {
        const float v = l.at(x, y, z);
        vals.push_back(v);
        if (v < 0.001f || v > 254.0f) ++zero_count;
      }
  const bool empty = float(zero_count) > float(0.95 * 64);
  float old_mode = 0, old_count = 0;
  for (size_t n = 0; n < vals.size(); ++n) {
    if (!empty && !(vals[n] > 0 && vals[n] < 255)) continue;
    const float count = float(std::count(vals.begin() + long(n) + 1, vals.end(), vals[n]));
    if (count > old_count) {
      old_mode = vals[n];
      old_count = count;
    }
  }
  return uint8_t(old_mode);
}

}  // namespace

TEST_CASE("downsample_follows_sscnet_mode_and_tie_breaking") {
  ssc::LabelVolume l({8, 4, 4}, 0);
  // Block 0: 32 voxels of 5 and 32 of 7; the first in x, y, z order is (0,0,0).
  for (int x = 0; x < 4; ++x)
    for (int y = 0; y < 4; ++y)
      for (int z = 0; z < 4; ++z) l.at(x, y, z) = x < 2 ? 7 : 5;
  // Block 1: 3 occupied voxels (61 empty) -> mode of all = 0; with 4 distinct
  // occupied values (60 empty) -> occupied but no value twice -> 0.
  l.at(4, 0, 0) = 3;
  l.at(5, 0, 0) = 3;
  l.at(6, 0, 0) = 3;
  auto d = ssc::downsample_labels(l, 4);
  CHECK(d.dims == ssc::GridDims{2, 1, 1});
  CHECK(d.data[0] == 7);
  CHECK(d.data[1] == 0);
  l.at(7, 0, 0) = 3;  // 60 empty, 4 occupied -> mode of occupied = 3
  CHECK(ssc::downsample_labels(l, 4).data[1] == 3);
  l.at(4, 0, 0) = 1;
  l.at(5, 0, 0) = 2;
  l.at(6, 0, 0) = 4;  // four distinct values, none twice -> 0
  CHECK(ssc::downsample_labels(l, 4).data[1] == 0);
  // Mostly 255 with some 0: the mode of all values.
  for (int x = 4; x < 8; ++x)
    for (int y = 0; y < 4; ++y)
      for (int z = 0; z < 4; ++z) l.at(x, y, z) = (z == 0) ? 0 : 255;
  CHECK(ssc::downsample_labels(l, 4).data[1] == 255);
}

TEST_CASE("downsample_matches_a_literal_transcription_on_random_blocks") {
  std::mt19937 rng(7);
  ssc::LabelVolume l({40, 8, 40}, 0);
  for (auto& v : l.data) {
    const uint32_t r = rng() % 100;
    v = r < 45 ? 0 : r < 80 ? 255 : uint8_t(1 + rng() % 11);
  }
  // Some blocks nearly empty, so both branches run.
  for (int z = 0; z < 40; z += 8)
    for (int i = 0; i < 64; ++i) l.at(i % 4, (i / 4) % 4, z + i / 16) = (i < 62) ? 255 : 6;
  const auto d = ssc::downsample_labels(l, 4);
  for (int z = 0; z < 10; ++z)
    for (int y = 0; y < 2; ++y)
      for (int x = 0; x < 10; ++x) REQUIRE(d.at(x, y, z) == reference_block(l, x, y, z));
}

TEST_CASE("downsample_and_block_mean_are_identical_for_1_and_2_threads") {
  std::mt19937 rng(3);
  ssc::LabelVolume l({48, 16, 48}, 0);
  ssc::FloatVolume t({48, 16, 48}, 0.0f);
  for (size_t i = 0; i < l.data.size(); ++i) {
    l.data[i] = uint8_t(rng() % 12);
    t.data[i] = float(int(rng() % 25) - 12) / 12.0f;
  }
  const int saved = omp_get_max_threads();
  omp_set_num_threads(1);
  const auto a = ssc::downsample_labels(l, 4);
  const auto ma = ssc::block_mean_tsdf(t, 4);
  omp_set_num_threads(2);
  const auto b = ssc::downsample_labels(l, 4);
  const auto mb = ssc::block_mean_tsdf(t, 4);
  omp_set_num_threads(saved);
  CHECK(a.data == b.data);
  CHECK(ma.data == mb.data);
}

TEST_CASE("block_mean_tsdf_is_the_double_mean_of_each_block") {
  ssc::FloatVolume t({4, 4, 8}, -1.0f);
  for (int z = 4; z < 8; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) t.at(x, y, z) = (x == 0) ? 1.0f : 0.0f;
  const auto m = ssc::block_mean_tsdf(t, 4);
  CHECK(m.dims == ssc::GridDims{1, 1, 2});
  CHECK(m.data[0] == -1.0f);
  CHECK(m.data[1] == 0.25f);
  CHECK_THROWS_AS(ssc::block_mean_tsdf(ssc::FloatVolume({5, 4, 4}, 0.0f), 4), ssc::Error);
}

TEST_CASE("nyu_sample_labels_at_60_have_the_sscnet_rule_per_block") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const auto s = ssc::read_scene_bin(*dir + "/NYU0001_0000.bin");
  ssc::LabelVolume l12 = s.labels;
  ssc::map36to12_inplace(l12);
  const auto d = ssc::downsample_labels(l12, 4);
  CHECK(d.dims == ssc::kGrid60);
  // Voxel for voxel against the literal transcription on a third of the grid.
  int64_t mismatches = 0, occupied = 0;
  for (int z = 0; z < 60; z += 3)
    for (int y = 0; y < 36; ++y)
      for (int x = 0; x < 60; ++x) {
        mismatches += d.at(x, y, z) != reference_block(l12, x, y, z);
        occupied += d.at(x, y, z) > 0 && d.at(x, y, z) < 255;
      }
  CHECK(mismatches == 0);
  CHECK(occupied > 0);
  const auto r2 = ssc::scene_labels(s.labels, 4, 2);
  int64_t bad = 0;
  for (size_t i = 0; i < d.data.size(); ++i) bad += r2.data[i] != ssc::Taxonomy::default_taxonomy().cast(d.data[i], 2);
  CHECK(bad == 0);
}
