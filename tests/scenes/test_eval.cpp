// Evaluation metrics on hand-built cases with known answers, plus an
// independent, deliberately naive re-implementation of SSCNet's scripts.
#include <doctest/doctest.h>

#include <cmath>
#include <random>

#include "ssc/eval.h"
#include "ssc/formats/error.h"

using namespace ssc;

namespace {

// A 4x1x1 scene: codes pick which voxels each metric sees.
struct Tiny {
  LabelVolume pred{GridDims{4, 1, 1}, 0}, gt{GridDims{4, 1, 1}, 0};
  FloatVolume codes{GridDims{4, 1, 1}, 1.0f};
};

// Naive reference: loops per class over the region, as evaluate_prediction.m.
struct RefScene {
  double precision, recall, iou;
  std::vector<int64_t> tp, fp, fn;
};
RefScene reference_scene(const LabelVolume& pred, const LabelVolume& gt, const FloatVolume& codes, int nc) {
  RefScene r;
  int64_t tp = 0, fp = 0, fn = 0;
  for (size_t i = 0; i < gt.data.size(); ++i) {
    const float v = codes.data[i];
    if (!(v < 0 && v >= -1)) continue;
    const bool g = gt.data[i] > 0, p = pred.data[i] > 0;
    tp += g && p;
    fp += !g && p;
    fn += g && !p;
  }
  r.precision = (tp + tp) > 0 ? double(tp) / double(tp + fp) : 0;  // SSCNet's test is tp+tp > 0
  r.recall = (tp + fn) > 0 ? double(tp) / double(tp + fn) : 0;
  r.iou = double(tp) / double(tp + fp + fn);
  r.tp.assign(size_t(nc), 0);
  r.fp.assign(size_t(nc), 0);
  r.fn.assign(size_t(nc), 0);
  for (int c = 1; c < nc; ++c) {
    for (size_t i = 0; i < gt.data.size(); ++i) {
      const float v = codes.data[i];
      if (!(std::fabs(v) < 1 || v == -1)) continue;
      r.tp[size_t(c)] += gt.data[i] == c && pred.data[i] == c;
      r.fp[size_t(c)] += gt.data[i] != c && pred.data[i] == c;
      r.fn[size_t(c)] += gt.data[i] == c && pred.data[i] != c;
    }
  }
  return r;
}

}  // namespace

TEST_CASE("region_predicates_follow_sscnet_thresholds") {
  CHECK(sc_region(-1.0f));
  CHECK(sc_region(-0.25f));
  CHECK_FALSE(sc_region(0.0f));
  CHECK_FALSE(sc_region(-1.25f));
  CHECK_FALSE(sc_region(-2.0f));
  CHECK(ssc_region(0.0f));
  CHECK(ssc_region(0.5f));
  CHECK(ssc_region(-0.5f));
  CHECK(ssc_region(-1.0f));
  CHECK_FALSE(ssc_region(1.0f));
  CHECK_FALSE(ssc_region(-1.5f));
  CHECK_FALSE(ssc_region(-3.0f));
}

TEST_CASE("scene_completion_counts_only_occluded_voxels_by_hand") {
  Tiny t;
  // voxel: 0 occluded tp, 1 occluded fp, 2 occluded fn, 3 visible free (ignored by SC)
  t.codes.data = {-1.0f, -0.5f, -1.0f, 1.0f};
  t.gt.data = {3, 0, 5, 0};
  t.pred.data = {5, 2, 0, 7};
  const SceneCounts s = score_scene("tiny", t.pred, t.gt, t.codes, 12);
  CHECK(s.sc_voxels == 3);
  CHECK(s.sc_tp == 1);
  CHECK(s.sc_fp == 1);
  CHECK(s.sc_fn == 1);
  CHECK(s.precision == doctest::Approx(0.5));
  CHECK(s.recall == doctest::Approx(0.5));
  CHECK(s.iou == doctest::Approx(1.0 / 3.0));
  // Semantics on voxels 0..2 (code -1, -0.5, -1): class 3 fn, 5 fp+fn, 2 fp; 7 outside.
  CHECK(s.ssc_voxels == 3);
  CHECK(s.tp[3] == 0);
  CHECK(s.fn[3] == 1);
  CHECK(s.fp[5] == 1);
  CHECK(s.fn[5] == 1);
  CHECK(s.fp[2] == 1);
  CHECK(s.fp[7] == 0);
}

TEST_CASE("scene_completion_zero_division_follows_sscnet") {
  Tiny t;
  t.codes.data = {-1.0f, -1.0f, 1.0f, 1.0f};
  // Nothing occupied in the region: precision 0, recall 0, IoU undefined.
  const SceneCounts s = score_scene("empty", t.pred, t.gt, t.codes, 12);
  CHECK(s.precision == 0.0);
  CHECK(s.recall == 0.0);
  CHECK(std::isnan(s.iou));
  const EvalSummary sum = summarize({s}, {});
  CHECK(sum.sc_iou_undefined_scenes == 1);
  CHECK(std::isnan(sum.sc_iou));
}

TEST_CASE("scene_completion_is_averaged_per_scene_but_semantics_sum_counts") {
  // Scene A: 1 voxel, tp for class 1.  Scene B: 3 voxels, one tp, two fp of class 1.
  LabelVolume pa{GridDims{1, 1, 1}, 1}, ga{GridDims{1, 1, 1}, 1};
  FloatVolume ca{GridDims{1, 1, 1}, -1.0f};
  LabelVolume pb{GridDims{3, 1, 1}, 1}, gb{GridDims{3, 1, 1}, 0};
  gb.data = {1, 0, 0};
  FloatVolume cb{GridDims{3, 1, 1}, -1.0f};
  const SceneCounts a = score_scene("a", pa, ga, ca, 2);
  const SceneCounts b = score_scene("b", pb, gb, cb, 2);
  const EvalSummary s = summarize({a, b}, {"empty", "thing"});
  // SC precision: mean(1, 1/3) = 2/3, not pooled 2/4.
  CHECK(s.sc_precision == doctest::Approx(2.0 / 3.0));
  CHECK(s.sc_recall == doctest::Approx(1.0));
  CHECK(s.sc_iou == doctest::Approx(2.0 / 3.0));
  // Class IoU from summed counts: tp 2, fp 2, fn 0 -> 0.5, not mean(1, 1/3).
  CHECK(s.tp[1] == 2);
  CHECK(s.fp[1] == 2);
  CHECK(s.class_iou[1] == doctest::Approx(0.5));
  CHECK(s.miou == doctest::Approx(0.5));
}

TEST_CASE("miou_is_the_plain_mean_over_classes_and_skips_absent_ones") {
  LabelVolume p{GridDims{4, 1, 1}, 0}, g{GridDims{4, 1, 1}, 0};
  FloatVolume c{GridDims{4, 1, 1}, 0.0f};  // all surface
  g.data = {1, 1, 2, 0};
  p.data = {1, 2, 2, 0};
  const EvalSummary s = summarize({score_scene("x", p, g, c, 4)}, {"e", "a", "b", "c"});
  CHECK(s.class_iou[1] == doctest::Approx(0.5));        // tp1 fn1
  CHECK(s.class_iou[2] == doctest::Approx(0.5));        // tp1 fp1
  CHECK(std::isnan(s.class_iou[3]));                    // never present
  CHECK(s.undefined_classes == 1);
  CHECK(s.miou == doctest::Approx(0.5));
}

TEST_CASE("random_scenes_match_an_independent_reimplementation") {
  std::mt19937 rng(1234);
  const GridDims d{6, 5, 7};
  const float code_values[] = {0.0f, 1.0f, -1.0f, -2.0f, -3.0f, -4.0f, -5.0f, 0.5f, -0.25f, -0.75f, -1.5f, 0.999f};
  std::vector<SceneCounts> scenes;
  std::vector<RefScene> refs;
  for (int k = 0; k < 20; ++k) {
    LabelVolume p{d, 0}, g{d, 0};
    FloatVolume c{d, 0.0f};
    for (size_t i = 0; i < g.data.size(); ++i) {
      g.data[i] = uint8_t(rng() % 3 == 0 ? 0 : rng() % 12);
      p.data[i] = uint8_t(rng() % 2 == 0 ? g.data[i] : rng() % 12);
      c.data[i] = code_values[rng() % 12];
    }
    scenes.push_back(score_scene(std::string("s").append(std::to_string(k)), p, g, c, 12));
    refs.push_back(reference_scene(p, g, c, 12));
    CHECK(scenes.back().precision == doctest::Approx(refs.back().precision));
    CHECK(scenes.back().recall == doctest::Approx(refs.back().recall));
    CHECK(scenes.back().iou == doctest::Approx(refs.back().iou));
    CHECK(scenes.back().tp == refs.back().tp);
    CHECK(scenes.back().fp == refs.back().fp);
    CHECK(scenes.back().fn == refs.back().fn);
  }
  const EvalSummary s = summarize(scenes, {});
  double mp = 0, mi = 0;
  for (auto& r : refs) {
    mp += r.precision;
    mi += r.iou;
  }
  CHECK(s.sc_precision == doctest::Approx(mp / 20));
  CHECK(s.sc_iou == doctest::Approx(mi / 20));
  double miou = 0;
  for (int cl = 1; cl < 12; ++cl) {
    int64_t tp = 0, fp = 0, fn = 0;
    for (auto& r : refs) {
      tp += r.tp[size_t(cl)];
      fp += r.fp[size_t(cl)];
      fn += r.fn[size_t(cl)];
    }
    const double iou = double(tp) / double(tp + fp + fn);
    CHECK(s.class_iou[size_t(cl)] == doctest::Approx(iou));
    miou += iou / 11;
  }
  CHECK(s.miou == doctest::Approx(miou));
}

TEST_CASE("scoring_rejects_mismatched_shapes_and_out_of_range_ids") {
  LabelVolume p{GridDims{2, 1, 1}, 0}, g{GridDims{2, 1, 1}, 0}, small{GridDims{1, 1, 1}, 0};
  FloatVolume c{GridDims{2, 1, 1}, -1.0f};
  CHECK_THROWS_AS(score_scene("x", small, g, c, 12), Error);
  p.data[1] = 12;
  CHECK_THROWS_WITH_AS(score_scene("NYU0001_0000", p, g, c, 12), doctest::Contains("NYU0001_0000"), Error);
  p.data[1] = 0;
  c.data[0] = std::nanf("");
  CHECK_THROWS_AS(score_scene("x", p, g, c, 12), Error);
  CHECK_THROWS_AS(summarize({}, {}), Error);
}

TEST_CASE("reports_carry_the_table_json_and_csv_values") {
  LabelVolume p{GridDims{2, 1, 1}, 1}, g{GridDims{2, 1, 1}, 1};
  FloatVolume c{GridDims{2, 1, 1}, -1.0f};
  const EvalSummary s = summarize({score_scene("scene", p, g, c, 12)}, paper_class_heads());
  const std::string md = format_markdown(s, "m");
  CHECK(md.find("| prec. | recall | IoU | ceil. | floor |") != std::string::npos);
  CHECK(md.find("| m | 100.0 | 100.0 | 100.0 | 100.0 |") != std::string::npos);
  const std::string js = format_json(s, "m");
  CHECK(js.find("\"miou\": 1") != std::string::npos);
  CHECK(js.find("\"name\": \"floor\", \"iou\": null") != std::string::npos);
  const std::string csv = format_csv(s, "m");
  CHECK(csv.rfind("name,precision,recall,iou,iou_ceil.", 0) == 0);
}
