// The six model graphs: structure, shapes, parameter and FLOP counts, errors,
// and agreement of names/shapes/counts with the PyTorch reference modules.
#include <doctest/doctest.h>

#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>

#include "ssc/formats/error.h"
#include "ssc/models.h"
#include "test_support.h"

using namespace ssc;

namespace {

const std::vector<std::vector<int>> kRankSubsets = {{1}, {2}, {3}, {1, 2}, {1, 3}, {2, 3}, {1, 2, 3}};

const GraphNode& node(const GraphDef& g, const std::string& name) {
  for (const auto& n : g.nodes)
    if (n.name == name) return n;
  FAIL("no node " << name);
  throw 0;
}

int64_t attr(const GraphNode& n, const std::string& k) { return std::get<int64_t>(n.attrs.at(k)); }

bool under_ci() {
  const char* ci = std::getenv("CI");
  return ci && std::string(ci) == "true";
}

}  // namespace

TEST_CASE("sscnet_has_930508_parameters_and_327_gflop_at_240x144x240") {
  const ModelSpec s = build_model("sscnet");
  CHECK(s.input_grid == kGrid240);
  const ModelCost c = model_cost(s.graph, s.input_grid);
  CHECK(c.params == 930508);
  // models.md: 327 GFLOP (2 x MAC); ssc counts 327.098 G.
  CHECK(c.flops_dense == 327097958400);
  CHECK(s.graph.outputs.size() == 1);
  CHECK(s.graph.outputs.at("fine") == "fc12");
}

TEST_CASE("sscnet_layers_follow_the_caffe_prototxt") {
  const GraphDef g = build_model("sscnet").graph;
  const std::vector<std::string> convs = {"conv1_1", "reduction2_1", "conv2_1", "conv2_2", "reduction3_1",
                                          "conv3_1", "conv3_2",      "conv3_3", "conv3_4", "conv3_5",
                                          "conv3_6", "conv3_7",      "conv3_8", "conv4_1", "conv4_2", "fc12"};
  std::vector<std::string> got;
  for (const auto& n : g.nodes)
    if (n.op == "conv3d") got.push_back(n.name);
  CHECK(got == convs);

  const GraphNode& c1 = node(g, "conv1_1");
  CHECK(attr(c1, "kernel") == 7);
  CHECK(attr(c1, "stride") == 2);
  CHECK(attr(c1, "padding") == 3);
  CHECK(attr(c1, "relu") == 1);
  // reduction2_1 is applied on conv1_1's output, 1x1, no bias.
  const GraphNode& r2 = node(g, "reduction2_1");
  CHECK(r2.inputs == std::vector<std::string>{"conv1_1"});
  CHECK(attr(r2, "kernel") == 1);
  CHECK(attr(r2, "bias") == 0);
  CHECK(node(g, "reduction3_1").inputs == std::vector<std::string>{"pool2"});
  // First conv of each residual pair has a ReLU, the second none before the sum.
  for (const char* a : {"conv2_1", "conv3_1", "conv3_3", "conv3_5", "conv3_7"}) CHECK(attr(node(g, a), "relu") == 1);
  for (const char* b : {"conv2_2", "conv3_2", "conv3_4", "conv3_6", "conv3_8", "fc12"}) CHECK(attr(node(g, b), "relu") == 0);
  for (const char* d : {"conv3_5", "conv3_6", "conv3_7", "conv3_8"}) {
    CHECK(attr(node(g, d), "dilation") == 2);
    CHECK(attr(node(g, d), "padding") == 2);
  }
  CHECK(node(g, "res2_2").inputs == std::vector<std::string>{"reduction2_1", "conv2_2"});
  CHECK(node(g, "res3_4").inputs == std::vector<std::string>{"res3_2", "conv3_4"});
  for (const char* r : {"res2_2", "res3_2", "res3_4", "res3_6", "res3_8"}) CHECK(attr(node(g, r), "relu") == 1);
  CHECK(node(g, "concat3").inputs == std::vector<std::string>{"res3_2", "res3_4", "res3_6", "res3_8"});

  const auto shapes = infer_shapes(g, kGrid240);
  CHECK(shapes.at("conv1_1") == TensorShape{16, {120, 72, 120}});
  CHECK(shapes.at("pool2") == TensorShape{32, {60, 36, 60}});
  CHECK(shapes.at("concat3") == TensorShape{256, {60, 36, 60}});
  CHECK(shapes.at("fc12") == TensorShape{12, kGrid60});
  CHECK(expected_params(g).at("conv1_1.weight") == std::vector<int64_t>{16, 1, 7, 7, 7});
  CHECK(expected_params(g).at("conv4_1.weight") == std::vector<int64_t>{128, 256, 1, 1, 1});
}

TEST_CASE("every_architecture_and_rank_subset_builds_a_valid_graph_on_the_60_grid") {
  for (const auto& arch : model_architectures()) {
    const bool cgs = arch.starts_with("cgs-");
    const auto subsets = cgs ? kRankSubsets : std::vector<std::vector<int>>{{1, 2, 3}};
    for (const auto& ranks : subsets) {
      CAPTURE(arch);
      CAPTURE(ranks.size());
      const ModelSpec s = build_model(arch, {ranks});
      const auto shapes = infer_shapes(s.graph, s.input_grid, arch);  // throws on any inconsistency
      std::set<std::string> names;
      for (const auto& n : s.graph.nodes) CHECK(names.insert(n.name).second);
      std::set<std::string> roles;
      for (const auto& [role, nd] : s.graph.outputs) roles.insert(role);
      std::set<std::string> want = {"fine"};
      if (arch == "realtime") want.insert("occupancy");
      if (cgs)
        for (int r : ranks) want.insert("rank" + std::to_string(r));
      CHECK(roles == want);
      CHECK(shapes.at(s.graph.outputs.at("fine")) == TensorShape{12, kGrid60});
      if (cgs) {
        CHECK(s.cgs_ranks == ranks);
        for (int r : ranks)
          CHECK(shapes.at(s.graph.outputs.at("rank" + std::to_string(r))) == TensorShape{cgs_rank_classes(r), kGrid60});
      } else {
        CHECK(s.cgs_ranks.empty());
      }
      // Every param is named "<node>.<suffix>" after the node that uses it.
      for (const auto& n : s.graph.nodes)
        for (const auto& p : n.params) CHECK(p.rfind(n.name + ".", 0) == 0);
    }
  }
}

TEST_CASE("parameter_and_flop_counts_are_the_documented_ones") {
  // docs/models.md quotes these, measured with `ssc models`.
  struct Want {
    const char* arch;
    int64_t params, flops;
  };
  const Want want[] = {{"sscnet", 930508, 327097958400},       {"edgenet-d", 3439500, 190124236800},
                       {"realtime", 83742, 2915481600},        {"cgs-sscnet", 1147111, 383047833600},
                       {"cgs-edgenet-d", 3565015, 222464102400}, {"cgs-realtime", 195367, 31655577600}};
  for (const auto& w : want) {
    CAPTURE(w.arch);
    const ModelSpec s = build_model(w.arch);
    const ModelCost c = model_cost(s.graph, s.input_grid);
    CHECK(c.params == w.params);
    CHECK(c.flops_dense == w.flops);
  }
  // The CGS module's extra cost is fixed apart from its reshape conv (paper, Table V).
  const auto extra = [](const char* a, std::vector<int> r) {
    const ModelSpec s = build_model(std::string("cgs-") + a, {r});
    const ModelSpec b = build_model(a);
    return model_cost(s.graph, s.input_grid).params - model_cost(b.graph, b.input_grid).params;
  };
  CHECK(extra("realtime", {1, 2, 3}) > 105000);
  CHECK(extra("realtime", {1, 2, 3}) < 120000);
  CHECK(extra("sscnet", {1}) < extra("sscnet", {1, 2}));
  CHECK(extra("sscnet", {1, 2}) < extra("sscnet", {1, 2, 3}));
}

TEST_CASE("unknown_architectures_and_bad_ranks_are_errors") {
  CHECK_THROWS_WITH_AS(build_model("resnet"), doctest::Contains("unknown architecture 'resnet'"), ssc::Error);
  CHECK_THROWS_WITH_AS(build_model("cgs-sscnet", {{}}), doctest::Contains("at least one rank"), ssc::Error);
  CHECK_THROWS_WITH_AS(build_model("cgs-sscnet", {{0}}), doctest::Contains("rank 0"), ssc::Error);
  CHECK_THROWS_WITH_AS(build_model("cgs-realtime", {{4}}), doctest::Contains("rank 4"), ssc::Error);
  CHECK_THROWS_WITH_AS(build_model("cgs-edgenet-d", {{2, 2}}), doctest::Contains("twice"), ssc::Error);
  // Ranks are canonicalised to ascending order (the concat order of eq. 2).
  CHECK(build_model("cgs-realtime", {{3, 1}}).cgs_ranks == std::vector<int>{1, 3});
  // The base architectures ignore the ranks.
  CHECK(build_model("sscnet", {{7}}).cgs_ranks.empty());
}

TEST_CASE("shape_checker_rejects_inconsistent_graphs") {
  const GraphDef good = build_model("realtime").graph;
  REQUIRE_NOTHROW(infer_shapes(good, kGrid60));
  auto expect_error = [&](auto mutate, const char* msg) {
    GraphDef g = good;
    mutate(g);
    CAPTURE(msg);
    CHECK_THROWS_WITH_AS(infer_shapes(g, kGrid60, "m.sscm"), doctest::Contains(msg), ssc::Error);
  };
  expect_error([](GraphDef& g) { g.nodes[1].name = g.nodes[0].name; }, "name already used");
  expect_error([](GraphDef& g) { std::swap(g.nodes[0], g.nodes[1]); }, "not a graph input or an earlier node");
  expect_error([](GraphDef& g) { g.params[0].shape[1] = 3; }, "has shape [16,3,3,3,3]");
  expect_error([](GraphDef& g) { g.params.erase(g.params.begin()); }, "not in the graph's param list");
  expect_error([](GraphDef& g) { g.params.push_back({"stray.weight", {3}}); }, "'stray.weight' is used by no node");
  expect_error([](GraphDef& g) { g.nodes[0].attrs["cin"] = int64_t(2); }, "cin 2 but the input has 1");
  expect_error([](GraphDef& g) { g.nodes[0].attrs["kernel"] = int64_t(4); }, "kernel must be 1, 3, 5 or 7");
  expect_error([](GraphDef& g) { g.nodes[0].attrs["dilation"] = int64_t(5); }, "dilation must be 1..3");
  expect_error([](GraphDef& g) { g.nodes[0].attrs["relu"] = std::string("yes"); }, "not an integer");
  expect_error([](GraphDef& g) { g.nodes[0].op = "conv9d"; }, "unknown op");
  expect_error([](GraphDef& g) { g.outputs["fine"] = "nowhere"; }, "output 'fine' names 'nowhere'");
  expect_error([](GraphDef& g) { g.outputs["fine"] = "tsdf"; }, "which is not a node");
  expect_error([](GraphDef& g) {
    for (auto& n : g.nodes)
      if (n.name == "skip") n.inputs[1] = "relu_down";  // 30-grid + 60-grid
  }, "adds 16x60x36x60 and 32x30x18x30");
  expect_error([](GraphDef& g) {
    for (auto& n : g.nodes)
      if (n.name == "cond") n.inputs.push_back("relu_down");
  }, "concatenates grids");
  CHECK_THROWS_WITH_AS(infer_shapes(good, GridDims{0, 36, 60}), doctest::Contains("positive"), ssc::Error);
  CHECK_THROWS_WITH_AS(infer_shapes(good, GridDims{1, 1, 1}), doctest::Contains("adds 16x2x2x2 and 16x1x1x1"), ssc::Error);
  CHECK_THROWS_WITH_AS(infer_shapes(build_model("sscnet").graph, GridDims{1, 1, 1}), doctest::Contains("too small to pool"),
                       ssc::Error);
}

TEST_CASE("pytorch_reference_modules_have_exactly_the_graph_params") {
  if (!test::have_torch()) {
    if (under_ci()) FAIL("/usr/bin/python3 cannot import torch under CI");
    test::skip("/usr/bin/python3 cannot import torch");
    return;
  }
  // One interpreter for every arch and both rank sets (torch's import is the slow part).
  const auto r = test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + test::source_dir() +
                                 "/tools/pytorch/ssc_models.py' describe --ranks 1,2,3 --ranks 1,3");
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  // (arch, ranks) -> count / tensors
  std::map<std::pair<std::string, std::string>, int64_t> counts;
  std::map<std::pair<std::string, std::string>, std::map<std::string, std::vector<int64_t>>> tensors;
  std::istringstream in(r.out);
  std::string line;
  std::pair<std::string, std::string> key;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::string kind;
    ls >> kind;
    if (kind == "arch") {
      std::string rk, p;
      int64_t n = -1;
      ls >> key.first >> rk >> key.second >> p >> n;
      counts[key] = n;
      tensors[key];
    } else if (kind == "tensor") {
      std::string name, dtype, dims;
      ls >> name >> dtype >> dims;
      if (name.ends_with(".num_batches_tracked")) continue;  // ignored by the converter
      CHECK(dtype == "float32");
      std::vector<int64_t> shape;
      std::istringstream ds(dims);
      for (std::string t; std::getline(ds, t, ',');) shape.push_back(std::stoll(t));
      tensors[key][name] = shape;
    }
  }
  REQUIRE(counts.size() == 2 * model_architectures().size());
  for (const std::string ranks : {"1,2,3", "1,3"}) {
    std::vector<int> rv;
    for (char c : ranks)
      if (c != ',') rv.push_back(c - '0');
    for (const auto& a : model_architectures()) {
      CAPTURE(a);
      CAPTURE(ranks);
      const ModelSpec s = build_model(a, {rv});
      CHECK(model_cost(s.graph, s.input_grid).params == counts.at({a, ranks}));
      CHECK(tensors.at({a, ranks}) == expected_params(s.graph));
    }
  }
}

TEST_CASE("ssc_models_prints_the_table_and_writes_json_and_csv") {
  const std::string dir = test::temp_dir("models-cli");
  const auto r = test::run_ssc({"models", "--json", dir + "/m.json", "--csv", dir + "/m.csv"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(r.out.find("| sscnet | - | 240x144x240 @ 0.02 m | 24 | 930508 | 930.5 | 327.10 |") != std::string::npos);
  CHECK(r.out.find("| cgs-realtime | 1,2,3 |") != std::string::npos);
  std::ifstream j(dir + "/m.json"), c(dir + "/m.csv");
  std::stringstream js, cs;
  js << j.rdbuf();
  cs << c.rdbuf();
  CHECK(js.str().find("\"arch\": \"edgenet-d\"") != std::string::npos);
  CHECK(js.str().find("\"params\": 3439500") != std::string::npos);
  CHECK(cs.str().find("sscnet,,240,144,240,0.02,24,930508,327097958400") != std::string::npos);

  const auto one = test::run_ssc({"models", "--arch", "cgs-sscnet", "--ranks", "2"});
  REQUIRE(one.exit_code == 0);
  CHECK(one.out.find("| cgs-sscnet | 2 |") != std::string::npos);
  CHECK(one.out.find("| sscnet |") == std::string::npos);

  const auto bad = test::run_ssc({"models", "--arch", "unet"});
  CHECK(bad.exit_code != 0);
  CHECK(bad.err.find("unknown architecture 'unet'") != std::string::npos);
  const auto bad_ranks = test::run_ssc({"models", "--ranks", "1,x"});
  CHECK(bad_ranks.exit_code != 0);
  CHECK(bad_ranks.err.find("--ranks") != std::string::npos);
}
