#include <doctest/doctest.h>

#include <cmath>

#include "ssc/balancing.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

namespace {

// 1000 voxels: 100 occupied, 500 empty occluded, 300 empty visible, 100 outside.
void make_scene(ssc::LabelVolume& l, ssc::FloatVolume& t) {
  l = ssc::LabelVolume({10, 10, 10}, 0);
  t = ssc::FloatVolume({10, 10, 10}, 0.5f);
  for (int i = 0; i < 1000; ++i) {
    if (i < 100) l.data[size_t(i)] = uint8_t(1 + i % 11);
    else if (i < 600) t.data[size_t(i)] = -0.75f;
    else if (i >= 900) {
      l.data[size_t(i)] = 255;
      t.data[size_t(i)] = -0.9f;  // occluded but outside the room: never sampled
    }
  }
}

}  // namespace

TEST_CASE("loss_weights_sample_empty_occluded_at_the_ratio_and_ignore_the_rest") {
  ssc::LabelVolume l;
  ssc::FloatVolume t;
  make_scene(l, t);
  const auto w = ssc::compute_loss_weights(l, t);
  CHECK(w.occupied == 100);
  CHECK(w.empty_occluded == 500);
  CHECK(w.empty_sampled == 200);
  int64_t sampled = 0;
  for (int i = 0; i < 1000; ++i) {
    const float v = w.weight.data[size_t(i)];
    if (i < 100) CHECK(v == 1.0f);
    else if (i < 600) sampled += v == 1.0f;
    else REQUIRE(v == 0.0f);  // visible free space and outside the room
  }
  CHECK(sampled == 200);
  ssc::BalanceOptions o;
  o.empty_ratio = 1.0f;
  CHECK(ssc::compute_loss_weights(l, t, o).empty_sampled == 100);
  o.empty_ratio = 10.0f;  // capped at the number of candidates
  CHECK(ssc::compute_loss_weights(l, t, o).empty_sampled == 500);
}

TEST_CASE("loss_weights_are_deterministic_for_a_seed_and_differ_across_seeds") {
  ssc::LabelVolume l;
  ssc::FloatVolume t;
  make_scene(l, t);
  ssc::BalanceOptions a;
  a.seed = 42;
  const auto w1 = ssc::compute_loss_weights(l, t, a);
  const auto w2 = ssc::compute_loss_weights(l, t, a);
  CHECK(w1.weight.data == w2.weight.data);
  a.seed = 43;
  CHECK(ssc::compute_loss_weights(l, t, a).weight.data != w1.weight.data);
}

TEST_CASE("loss_weights_reject_mismatched_grids_and_bad_ratio") {
  ssc::LabelVolume l({4, 4, 4}, 0);
  ssc::FloatVolume t({4, 4, 5}, 0.0f);
  CHECK_THROWS_AS(ssc::compute_loss_weights(l, t), ssc::Error);
  ssc::BalanceOptions o;
  o.empty_ratio = std::nanf("");
  CHECK_THROWS_AS(ssc::compute_loss_weights(l, ssc::FloatVolume({4, 4, 4}, 0.0f), o), ssc::Error);
}

TEST_CASE("loss_weights_on_the_nyu_sample_pick_occluded_empty_voxels") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const auto scene = ssc::read_scene_bin(*dir + "/NYU0001_0000.bin");
  const auto depth = ssc::read_depth(*dir + "/NYU0001_0000.png");
  const auto tsdf = ssc::compute_tsdf(depth, ssc::Intrinsics{}, scene.pose, scene.origin);
  const auto block = ssc::block_mean_tsdf(tsdf.unflipped, 4);
  const auto labels = ssc::scene_labels(scene.labels, 4, 4);
  const auto w = ssc::compute_loss_weights(labels, block);
  CHECK(w.occupied > 1000);
  CHECK(w.empty_occluded > 0);
  CHECK(w.empty_sampled == std::min<int64_t>(w.empty_occluded, 2 * w.occupied));
  int64_t bad = 0;
  for (size_t i = 0; i < labels.data.size(); ++i) {
    if (w.weight.data[i] == 0.0f) continue;
    const uint8_t lab = labels.data[i];
    bad += lab == 255 || (lab == 0 && !(block.data[i] < -0.5f));
  }
  CHECK(bad == 0);
}
