// freeze_graph: folding batch norm (and fusing ReLUs) keeps every output of
// every architecture, checked numerically with the dense reference evaluator.
#include <doctest/doctest.h>

#include <cmath>
#include <random>

#include "ssc/formats/error.h"
#include "ssc/models.h"
#include "engine_test_util.h"
#include "test_models_eval.h"

using namespace ssc;

namespace {

using test::random_weights;

test::DenseTensor random_input(GridDims g, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  test::DenseTensor t(1, g);
  for (float& v : t.v) v = u(rng) > 0.0f ? u(rng) : 0.001f;
  return t;
}

float max_abs(const std::vector<float>& v) {
  float m = 0;
  for (float x : v) m = std::max(m, std::fabs(x));
  return m;
}

}  // namespace

TEST_CASE("frozen_graphs_compute_the_same_outputs_as_trainable_graphs") {
  struct Case {
    std::string arch;
    std::vector<int> ranks;
    GridDims grid;  // x, y, z (small: the reference evaluator is plain loops)
  };
  const std::vector<Case> cases = {{"sscnet", {}, {12, 8, 16}},          {"edgenet-d", {}, {16, 16, 16}},
                                   {"realtime", {}, {10, 6, 8}},         {"cgs-sscnet", {2}, {12, 8, 16}},
                                   {"cgs-edgenet-d", {1, 3}, {16, 16, 16}}, {"cgs-realtime", {1, 2, 3}, {10, 6, 8}}};
  for (const auto& c : cases) {
    CAPTURE(c.arch);
    const ModelSpec spec = build_model(c.arch, {c.ranks.empty() ? std::vector<int>{1, 2, 3} : c.ranks});
    const WeightMap w = random_weights(spec.graph, 11);
    const auto x = random_input(c.grid, 5);
    const auto ref = test::ref_run(spec.graph, w, x);

    GraphDef g = spec.graph;
    WeightMap fw = w;
    freeze_graph(g, fw);
    for (const auto& n : g.nodes) CHECK(n.op != "batchnorm");
    // Exactly the graph's params remain: no running statistics.
    CHECK(fw.size() == g.params.size());
    for (const auto& p : g.params) {
      REQUIRE(fw.count(p.name));
      CHECK(fw.at(p.name).shape == p.shape);
    }
    REQUIRE_NOTHROW(infer_shapes(g, c.grid));
    const auto got = test::ref_run(g, fw, x);
    REQUIRE(got.size() == ref.size());
    for (const auto& [role, t] : ref) {
      CAPTURE(role);
      const auto& f = got.at(role);
      REQUIRE(f.v.size() == t.v.size());
      const float scale = std::max(max_abs(t.v), 1e-3f);
      float err = 0;
      for (size_t i = 0; i < t.v.size(); ++i) err = std::max(err, std::fabs(f.v[i] - t.v[i]));
      CHECK(err <= 1e-5f * scale);
      CHECK(scale > 1e-2f);  // the outputs are not degenerate
    }
  }
}

TEST_CASE("freeze_folds_into_convs_where_exact_and_uses_affine_elsewhere") {
  const ModelSpec spec = build_model("realtime");
  GraphDef g = spec.graph;
  WeightMap w = random_weights(g, 3);
  freeze_graph(g, w);
  std::map<std::string, const GraphNode*> by;
  for (const auto& n : g.nodes) by[n.name] = &n;
  // bn1, bn_down and bn_up follow a conv/deconv read only by them: folded.
  CHECK(!by.count("bn1"));
  CHECK(!by.count("bn_down"));
  CHECK(!by.count("bn_up"));
  CHECK(std::get<int64_t>(by.at("conv1")->attrs.at("bias")) == 1);
  CHECK(w.count("conv1.bias"));
  CHECK(w.count("up.bias"));
  // ... and their ReLUs fused into the conv.
  CHECK(!by.count("relu1"));
  CHECK(std::get<int64_t>(by.at("conv1")->attrs.at("relu")) == 1);
  CHECK(by.at("down")->inputs == std::vector<std::string>{"conv1"});
  // agg1.bn follows a concat: an affine (with its ReLU fused).
  REQUIRE(by.count("agg1.bn"));
  CHECK(by.at("agg1.bn")->op == "affine");
  CHECK(std::get<int64_t>(by.at("agg1.bn")->attrs.at("relu")) == 1);
  CHECK(w.count("agg1.bn.scale"));
  CHECK(!w.count("agg1.bn.running_mean"));

  // A conv whose output is also read elsewhere cannot take the fold: the
  // pre-activation residual block's first batch norm becomes an affine.
  GraphDef e = build_model("edgenet-d").graph;
  WeightMap ew = random_weights(e, 4);
  freeze_graph(e, ew);
  bool affine_res = false, folded_bn2 = true;
  for (const auto& n : e.nodes) {
    if (n.name == "res1.bn1") affine_res = n.op == "affine";
    if (n.name == "res1.bn2") folded_bn2 = false;
  }
  CHECK(affine_res);
  CHECK(folded_bn2);
}

TEST_CASE("freeze_rejects_missing_or_misshaped_tensors_and_bad_statistics") {
  const GraphDef g0 = build_model("realtime").graph;
  const WeightMap w0 = random_weights(g0, 1);
  {
    GraphDef g = g0;
    WeightMap w = w0;
    w.erase("bn1.running_var");
    CHECK_THROWS_WITH_AS(freeze_graph(g, w), doctest::Contains("lack tensor 'bn1.running_var'"), ssc::Error);
  }
  {
    GraphDef g = g0;
    WeightMap w = w0;
    w["conv1.weight"].shape = {16, 1, 3, 3};
    CHECK_THROWS_WITH_AS(freeze_graph(g, w), doctest::Contains("'conv1.weight' has shape [16,1,3,3]"), ssc::Error);
  }
  {
    GraphDef g = g0;
    WeightMap w = w0;
    w["bn_down.running_var"].values[3] = -1.0f;
    CHECK_THROWS_WITH_AS(freeze_graph(g, w), doctest::Contains("bn_down"), ssc::Error);
  }
  {
    GraphDef g = g0;
    WeightMap w = w0;
    w["bn_up.weight"].values[0] = NAN;
    CHECK_THROWS_WITH_AS(freeze_graph(g, w), doctest::Contains("non-finite"), ssc::Error);
  }
}

TEST_CASE("freezing_a_graph_without_batchnorm_changes_no_weights") {
  const GraphDef g0 = build_model("sscnet").graph;
  GraphDef g = g0;
  WeightMap w = random_weights(g, 9);
  const WeightMap w0 = w;
  freeze_graph(g, w);
  CHECK(g.params.size() == g0.params.size());
  for (const auto& [k, t] : w0) CHECK(w.at(k).values == t.values);
  // The prototxt's ReLU after the concat stays (concat has no fused ReLU).
  bool kept = false;
  for (const auto& n : g.nodes) kept |= n.name == "concat3_relu";
  CHECK(kept);
}
