// Graph compile + run: the executor against the reference ops composed by
// hand, thread-count independence, the frustum policy, bad graphs and inputs.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstring>
#include <thread>

#include "engine_test_util.h"
#include "kernels/cpu_features.h"
#include "kernels/reference.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"

using namespace ssc;
using namespace ssc::engine;

namespace {

// A U-shaped net touching every op: stride-2 conv, dilated convs, residual add,
// maxpool, deconv, concat, affine, softmax, and fine + rank outputs.
test::GraphBuilder small_net(int fine_classes = 12) {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 8, 5, 2, 1, true);               // 2x down
  b.conv("c2", "c1", 8, 8, 3, 1, 2, true);
  b.conv("c3", "c2", 8, 8, 3, 1, 1, false);
  b.op("r3", "add", {"c1", "c3"}, {{"relu", int64_t(1)}});  // residual
  b.op("p", "maxpool3d", {"r3"}, {{"kernel", int64_t(2)}, {"stride", int64_t(2)}});
  b.conv("c4", "p", 8, 16, 3, 1, 3, false);
  b.op("c4r", "relu", {"c4"});
  b.deconv("up", "c4r", 16, 8, true);
  b.op("cat", "concat", {"r3", "up"});
  b.affine("bn", "cat", 16, true);
  b.conv("head", "bn", 16, 8, 1, 1, 1, true);
  b.conv("fine", "head", 8, fine_classes, 1);
  b.conv("r1", "head", 8, 2, 1);
  b.conv("r3out", "head", 8, 6, 1);
  b.op("sm", "softmax", {"r1"});
  b.g.outputs = {{"fine", "fine"}, {"rank1", "r1"}, {"rank3", "r3out"}, {"prob1", "sm"}};
  return b;
}

const float* wp(const WeightMap& w, const std::string& n) { return w.at(n).values.data(); }

// The same network composed from reference ops, dense.
std::map<std::string, SparseTensor> reference_net(const WeightMap& w, const std::vector<float>& x, GridDims d) {
  auto full = [](GridDims g) { return CoordSet::full(g); };
  SparseTensor in(full(d), 1);
  in.features = x;
  auto conv = [&](const SparseTensor& t, const std::string& n, int cout, int k, int s, int dil, bool relu) {
    const int pad = dil * (k - 1) / 2;
    const GridDims od{(t.set->dims().x + 2 * pad - dil * (k - 1) - 1) / s + 1,
                      (t.set->dims().y + 2 * pad - dil * (k - 1) - 1) / s + 1,
                      (t.set->dims().z + 2 * pad - dil * (k - 1) - 1) / s + 1};
    return reference::conv3d(t, full(od), wp(w, n + ".weight"), wp(w, n + ".bias"), cout, k, s, dil, pad, relu);
  };
  auto c1 = conv(in, "c1", 8, 5, 2, 1, true);
  auto c2 = conv(c1, "c2", 8, 3, 1, 2, true);
  auto c3 = conv(c2, "c3", 8, 3, 1, 1, false);
  auto r3 = reference::add(c1, c3, true);
  const GridDims pd{r3.set->dims().x / 2, r3.set->dims().y / 2, r3.set->dims().z / 2};
  auto p = reference::maxpool3d(r3, full(pd), 2, 2);
  auto c4 = reference::relu(conv(p, "c4", 16, 3, 1, 3, false));
  const GridDims ud{pd.x * 2, pd.y * 2, pd.z * 2};
  auto up = reference::deconv3d(c4, full(ud), wp(w, "up.weight"), wp(w, "up.bias"), 8, 2, 2, 1, 0, true);
  REQUIRE(ud == r3.set->dims());
  up.set = r3.set;
  auto cat = reference::concat({&r3, &up});
  auto bn = reference::affine(cat, wp(w, "bn.scale"), wp(w, "bn.shift"), true);
  auto head = conv(bn, "head", 8, 1, 1, 1, true);
  std::map<std::string, SparseTensor> out;
  out["fine"] = conv(head, "fine", 12, 1, 1, 1, false);
  out["rank1"] = conv(head, "r1", 2, 1, 1, 1, false);
  out["rank3"] = conv(head, "r3out", 6, 1, 1, 1, false);
  out["prob1"] = reference::softmax(out["rank1"]);
  return out;
}

std::vector<float> to_dense(const SparseTensor& t) {
  std::vector<float> d(size_t(t.set->dims().count() * t.channels));
  scatter_dense(t.view(), *t.set, d.data(), 0.f);
  return d;
}

std::vector<float> out_values(const Workspace& ws, const std::string& role) {
  auto v = ws.output(role);
  return {v.values.begin(), v.values.end()};
}

ModelInfo info_with_taxonomy() {
  ModelInfo info;
  info.arch = "test-net";
  info.taxonomy = test::hand_taxonomy();
  return info;
}

}  // namespace

TEST_CASE("executor_matches_reference_ops_composed_by_hand_on_an_odd_grid") {
  auto b = small_net();
  Model m = Model::compile(b.g, b.w, info_with_taxonomy());
  const GridDims d{28, 20, 36};  // -> 14x10x18 after the stride-2 conv, 7x5x9 after the pool
  auto x = test::random_values(size_t(d.count()), 99);
  Workspace ws;
  m.run(x, {1, d.z, d.y, d.x}, ws);
  auto ref = reference_net(b.w, x, d);
  for (const char* role : {"fine", "rank1", "rank3", "prob1"}) {
    CAPTURE(role);
    CHECK(test::rel_diff(out_values(ws, role), to_dense(ref[role])) < 1e-5f);
  }
  const auto shape = ws.output("fine").shape;
  CHECK(shape == std::vector<int64_t>{12, 18, 10, 14});
  CHECK(m.output_grid(d) == GridDims{14, 10, 18});
  CHECK(m.ranks() == std::vector<int>{1, 3});

  // Labels: eqs. 5-7 with ranks {1, 3}, voxel by voxel.
  const auto& labels = ws.labels();
  const int64_t n = labels.dims.count();
  const auto fine = out_values(ws, "fine"), r1 = out_values(ws, "rank1"), r3 = out_values(ws, "rank3");
  const Taxonomy t = test::hand_taxonomy();
  int64_t agree = 0;
  for (int64_t v = 0; v < n; ++v) {
    float f[12], a[2], c[6];
    for (int k = 0; k < 12; ++k) f[k] = fine[size_t(k * n + v)];
    for (int k = 0; k < 2; ++k) a[k] = r1[size_t(k * n + v)];
    for (int k = 0; k < 6; ++k) c[k] = r3[size_t(k * n + v)];
    agree += labels.data[size_t(v)] == reference::refine_voxel(f, 12, {{1, a}, {3, c}}, t);
  }
  CHECK(agree == n);
  // ranks chosen at run time: none = plain argmax.
  RunOptions plain;
  plain.ranks = std::vector<int>{};
  m.run(x, {1, d.z, d.y, d.x}, ws, plain);
  for (int64_t v = 0; v < n; ++v) {
    int best = 0;
    for (int k = 1; k < 12; ++k)
      if (fine[size_t(k * n + v)] > fine[size_t(best * n + v)]) best = k;
    CHECK(ws.labels().data[size_t(v)] == best);
  }
}

TEST_CASE("runs_are_bitwise_identical_with_one_and_two_threads_and_across_workspaces") {
  auto b = small_net();
  Model m = Model::compile(b.g, b.w, info_with_taxonomy());
  const GridDims d{20, 12, 16};
  auto x = test::random_values(size_t(d.count()), 5);
  Workspace w1, w2;
  RunOptions o1, o2;
  o1.threads = 1;
  o2.threads = 2;
  m.run(x, {d.z, d.y, d.x}, w1, o1);
  m.run(x, {d.z, d.y, d.x}, w2, o2);
  for (const char* role : {"fine", "rank1", "rank3", "prob1"}) CHECK(out_values(w1, role) == out_values(w2, role));
  CHECK(w1.labels().data == w2.labels().data);
  // The plan is reused: a second run builds nothing new.
  m.run(x, {d.z, d.y, d.x}, w1, o1);
  CHECK(w1.plans_built() == 1);
}

TEST_CASE("one_model_runs_from_several_threads_at_once") {
  auto b = small_net();
  const Model m = Model::compile(b.g, b.w, info_with_taxonomy());
  const GridDims d{12, 8, 12};
  auto x = test::random_values(size_t(d.count()), 6);
  Workspace base;
  m.run(x, {d.z, d.y, d.x}, base);
  const auto expect = out_values(base, "fine");
  std::vector<std::vector<float>> got(3);
  std::vector<std::thread> threads;
  for (int t = 0; t < 3; ++t)
    threads.emplace_back([&, t] {
      Workspace ws;
      RunOptions o;
      o.threads = 1;
      for (int rep = 0; rep < 2; ++rep) m.run(x, {d.z, d.y, d.x}, ws, o);
      got[size_t(t)] = out_values(ws, "fine");
    });
  for (auto& th : threads) th.join();
  for (auto& g : got) CHECK(g == expect);
}

// A 3x3x3 conv over a concat that Winograd serves per input but not whole
// runs as one partial conv per concat input (compile.cpp,
// split_concat_convs): the concat is dropped, a concat of it is
// flattened, and the sums equal the reference's, dense and frustum, with one
// and two threads alike.
TEST_CASE("a_3x3x3_conv_over_a_concat_runs_as_partial_convs_equal_to_the_reference") {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("a", "tsdf", 1, 16, 3, 1, 1, true);
  b.conv("b", "a", 16, 32, 3, 1, 1, true);
  b.conv("c", "a", 16, 32, 3, 1, 2, false);
  b.op("cat", "concat", {"a", "b", "c"});                    // 80 channels
  b.conv("h", "cat", 80, 16, 3, 1, 2, false);                // no Winograd for 80 -> 16: split in three
  b.op("hr", "add", {"h", "a"}, {{"relu", int64_t(1)}});     // the first partial's residual
  b.op("cat2", "concat", {"cat", "hr"});                     // flattened: a, b, c, hr
  b.conv("fine", "cat2", 96, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  Model m = Model::compile(b.g, b.w);
  const GridDims d{20, 12, 16};
  auto x = test::random_values(size_t(d.count()), 17);

  Workspace w1, w2;
  RunOptions o1, o2;
  RunProfile prof;
  o1.threads = 1;
  o1.profile = &prof;
  o2.threads = 2;
  m.run(x, {d.z, d.y, d.x}, w1, o1);
  m.run(x, {d.z, d.y, d.x}, w2, o2);
  std::vector<std::string> names;
  for (const auto& l : prof.layers) names.push_back(l.name);
  CHECK(names == std::vector<std::string>{"tsdf", "a", "b", "c", "h<a>", "h<b>", "h", "cat2", "fine"});
  for (const auto& l : prof.layers)
    if (l.name == "h<a>" || l.name == "h<b>" || l.name == "h") CHECK(l.cout == 16);
  CHECK(out_values(w1, "fine") == out_values(w2, "fine"));

  // The reference, composed by hand.
  auto full = [](GridDims g) { return CoordSet::full(g); };
  SparseTensor in(full(d), 1);
  in.features = x;
  auto conv = [&](const SparseTensor& t, const std::string& n, int cout, int k, int dil, bool relu) {
    return reference::conv3d(t, full(d), wp(b.w, n + ".weight"), wp(b.w, n + ".bias"), cout, k, 1, dil,
                             dil * (k - 1) / 2, relu);
  };
  auto a = conv(in, "a", 16, 3, 1, true);
  auto bb = conv(a, "b", 32, 3, 1, true);
  auto c = conv(a, "c", 32, 3, 2, false);
  auto cat = reference::concat({&a, &bb, &c});
  auto hr = reference::add(conv(cat, "h", 16, 3, 2, false), a, true);
  auto cat2 = reference::concat({&cat, &hr});
  const auto ref = to_dense(conv(cat2, "fine", 12, 1, 1, false));
  CHECK(test::rel_diff(out_values(w1, "fine"), ref) < 1e-5f);

  // Frustum: equal to dense inside a wedge, bitwise (the same partial sums).
  LabelVolume region(d, 0);
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int xx = 0; xx < d.x; ++xx) region.at(xx, y, z) = xx <= z && y > 2;
  RunOptions fo;
  fo.policy = Policy::frustum;
  fo.region = &region;
  Workspace wf;
  m.run(x, {d.z, d.y, d.x}, wf, fo);
  const auto dense = out_values(w1, "fine"), fr = out_values(wf, "fine");
  int64_t inside = 0, differ = 0;
  for (size_t e = 0; e < dense.size(); ++e)
    if (region.data[size_t(int64_t(e) % d.count())]) {
      ++inside;
      differ += dense[e] != fr[e];
    }
  CHECK(inside > 0);
  CHECK(differ == 0);
}

TEST_CASE("frustum_policy_equals_dense_inside_the_evaluated_region") {
  auto b = small_net();
  Model m = Model::compile(b.g, b.w, info_with_taxonomy());
  const GridDims d{24, 16, 20};
  auto x = test::random_values(size_t(d.count()), 8);
  Workspace dense_ws, fr_ws;
  m.run(x, {d.z, d.y, d.x}, dense_ws);
  const GridDims od = m.output_grid(d);
  // A wedge-shaped region, as a camera frustum would give.
  LabelVolume region(od, 0);
  int64_t inside = 0;
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int xx = 0; xx < od.x; ++xx)
        if (xx <= z && y < od.y - 1) {
          region.at(xx, y, z) = 1;
          ++inside;
        }
  REQUIRE(inside > 0);
  REQUIRE(inside < od.count());
  RunOptions fo;
  fo.policy = Policy::frustum;
  fo.region = &region;
  m.run(x, {d.z, d.y, d.x}, fr_ws, fo);
  for (const char* role : {"fine", "rank1", "rank3", "prob1"}) {
    CAPTURE(role);
    const auto a = out_values(dense_ws, role), f = out_values(fr_ws, role);
    const int64_t plane = od.count();
    float worst = 0.f, outside = 0.f;
    for (size_t e = 0; e < a.size(); ++e) {
      if (region.data[size_t(int64_t(e) % plane)]) worst = std::max(worst, std::abs(a[e] - f[e]));
      else outside = std::max(outside, std::abs(f[e]));
    }
    CHECK(worst < 1e-5f);
    CHECK(outside == 0.f);
  }
  for (int64_t v = 0; v < od.count(); ++v) {
    if (region.data[size_t(v)]) CHECK(fr_ws.labels().data[size_t(v)] == dense_ws.labels().data[size_t(v)]);
    else CHECK(fr_ws.labels().data[size_t(v)] == 255);
  }
  // A region of the wrong size is an error.
  LabelVolume bad(GridDims{od.x + 1, od.y, od.z}, 1);
  fo.region = &bad;
  CHECK_THROWS_WITH_AS(m.run(x, {d.z, d.y, d.x}, fr_ws, fo), doctest::Contains("evaluated region"), ssc::Error);
  // So is one with the planned region's bytes on another grid (the plan is
  // not reused for it).
  REQUIRE(od.x != od.y);
  LabelVolume swapped(GridDims{od.y, od.x, od.z}, 0);
  swapped.data = region.data;
  fo.region = &region;
  m.run(x, {d.z, d.y, d.x}, fr_ws, fo);
  fo.region = &swapped;
  CHECK_THROWS_WITH_AS(m.run(x, {d.z, d.y, d.x}, fr_ws, fo), doctest::Contains("evaluated region"), ssc::Error);
}

// After a frustum run a workspace writes only the voxels of the old or the
// new region: region after region, with dense runs between, every output and
// the labels equal those of a fresh workspace, bitwise.
TEST_CASE("a_workspace_reused_across_regions_and_policies_gives_a_fresh_workspaces_outputs") {
  auto b = small_net();
  Model m = Model::compile(b.g, b.w, info_with_taxonomy());
  const GridDims d{24, 16, 20};
  const GridDims od = m.output_grid(d);
  std::vector<LabelVolume> regions(3, LabelVolume(od, 0));
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int xx = 0; xx < od.x; ++xx) {
        regions[0].at(xx, y, z) = xx <= z && y < od.y - 1;
        regions[1].at(xx, y, z) = xx > z + 2;
        regions[2].at(xx, y, z) = (xx + y + z) % 5 == 0 ? 7 : 0;
      }
  Workspace reused;
  int step = 0;
  for (int r : {0, 1, -1, 2, 0, 0, 1}) {  // -1: a dense run
    CAPTURE(step);
    auto x = test::random_values(size_t(d.count()), uint32_t(8 + step++));
    RunOptions o;
    if (r >= 0) {
      o.policy = Policy::frustum;
      o.region = &regions[size_t(r)];
    }
    Workspace fresh;
    m.run(x, {d.z, d.y, d.x}, fresh, o);
    m.run(x, {d.z, d.y, d.x}, reused, o);
    for (const std::string& role : m.output_roles()) {
      CAPTURE(role);
      const auto a = out_values(fresh, role), f = out_values(reused, role);
      REQUIRE(a.size() == f.size());
      CHECK(std::memcmp(a.data(), f.data(), a.size() * sizeof(float)) == 0);
    }
    CHECK(fresh.labels().data == reused.labels().data);
  }
}

TEST_CASE("inputs_of_the_wrong_shape_or_with_nan_are_errors") {
  auto b = small_net();
  ModelInfo info = info_with_taxonomy();
  info.input_grid = GridDims{14, 10, 18};
  Model m = Model::compile(b.g, b.w, info);
  Workspace ws;
  std::vector<float> x(size_t(14 * 10 * 18), 0.5f);
  CHECK_THROWS_WITH_AS(m.run(x, {18, 10, 15}, ws), doctest::Contains("expects a 14x10x18"), ssc::Error);
  CHECK_THROWS_WITH_AS(m.run(x, {2, 18, 10, 14}, ws), doctest::Contains("channel"), ssc::Error);
  CHECK_THROWS_WITH_AS(m.run(x, {18, 10}, ws), doctest::Contains("[C, z, y, x]"), ssc::Error);
  CHECK_THROWS_WITH_AS(m.run(std::span<const float>(x.data(), 10), {18, 10, 14}, ws), doctest::Contains("needs"),
                       ssc::Error);
  CHECK_THROWS_WITH_AS(m.run(x, {2, 1, 18, 10, 14}, ws), doctest::Contains("batch"), ssc::Error);
  x[7] = NAN;
  CHECK_THROWS_WITH_AS(m.run(x, {18, 10, 14}, ws), doctest::Contains("NaN"), ssc::Error);
  x[7] = 0.f;
  RunOptions o;
  o.ranks = std::vector<int>{2};
  CHECK_THROWS_WITH_AS(m.run(x, {18, 10, 14}, ws, o), doctest::Contains("no rank 2"), ssc::Error);
  o.ranks = std::vector<int>{1};
  o.policy = Policy::frustum;
  CHECK_THROWS_WITH_AS(m.run(x, {18, 10, 14}, ws, o), doctest::Contains("region"), ssc::Error);
  // A grid too small for the network.
  Model any = Model::compile(b.g, b.w, info_with_taxonomy());
  std::vector<float> tiny(8, 0.f);
  CHECK_THROWS_WITH_AS(any.run(tiny, {2, 2, 2}, ws), doctest::Contains("too small"), ssc::Error);
  CHECK_THROWS_AS(parse_policy("sparse"), ssc::Error);
}

TEST_CASE("bad_graphs_and_weights_are_refused_naming_the_node") {
  {
    auto b = small_net();
    b.w["c2.weight"].shape = {8, 8, 3, 3, 2};
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("'c2'"), ssc::Error);
  }
  {
    auto b = small_net();
    b.w.erase("bn.shift");
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("bn.shift"), ssc::Error);
  }
  {
    auto b = small_net();
    b.w["c3.bias"].values[2] = NAN;
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("NaN"), ssc::Error);
  }
  {
    auto b = small_net();
    b.g.nodes[1].attrs["dilation"] = int64_t(4);
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("dilation"), ssc::Error);
  }
  {
    auto b = small_net();
    b.g.nodes[1].op = "conv4d";
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("unknown op"), ssc::Error);
  }
  {
    auto b = small_net();
    b.g.nodes[2].inputs = {"later"};
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("earlier node"), ssc::Error);
  }
  {
    auto b = small_net(11);  // 11 fine classes vs a 12-class taxonomy
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w, info_with_taxonomy()), doctest::Contains("fine classes"), ssc::Error);
  }
  {
    auto b = small_net();
    b.g.nodes[1].attrs["cin"] = int64_t(4);  // c2 reads 8 channels
    CHECK_THROWS_WITH_AS(Model::compile(b.g, b.w), doctest::Contains("input channels"), ssc::Error);
  }
}

TEST_CASE("batchnorm_nodes_run_as_their_inference_affine") {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c", "tsdf", 1, 4, 3);
  b.param("bn.weight", {4});
  b.param("bn.bias", {4});
  b.param("bn.running_mean", {4});
  b.param("bn.running_var", {4});
  for (auto& v : b.w["bn.running_var"].values) v = std::abs(v) + 0.1f;
  b.g.nodes.push_back(GraphNode{"bn", "batchnorm", {"c"}, {{"channels", int64_t(4)}, {"eps", 1e-3}}, {}});
  b.g.outputs = {{"fine", "bn"}};
  Model m = Model::compile(b.g, b.w);
  const GridDims d{5, 4, 3};
  auto x = test::random_values(size_t(d.count()), 3);
  Workspace ws;
  RunOptions o;
  o.labels = false;
  m.run(x, {d.z, d.y, d.x}, ws, o);
  SparseTensor in(CoordSet::full(d), 1);
  in.features = x;
  auto c = reference::conv3d(in, CoordSet::full(d), wp(b.w, "c.weight"), wp(b.w, "c.bias"), 4, 3, 1, 1, 1, false);
  std::vector<float> expect = to_dense(c);
  for (int ch = 0; ch < 4; ++ch)
    for (int64_t v = 0; v < d.count(); ++v) {
      float& e = expect[size_t(ch * d.count() + v)];
      e = (e - b.w["bn.running_mean"].values[size_t(ch)]) /
              std::sqrt(b.w["bn.running_var"].values[size_t(ch)] + 1e-3f) * b.w["bn.weight"].values[size_t(ch)] +
          b.w["bn.bias"].values[size_t(ch)];
    }
  CHECK(test::rel_diff(out_values(ws, "fine"), expect) < 1e-5f);
}

// A ReLU of values that are nonnegative already (fused ReLU outputs, a max
// pool and a concat of them) is dropped at compile time, as SSCNet's ReLU
// after its concat; a ReLU of a conv without one stays (fused into it).
TEST_CASE("relu_of_relu_outputs_is_dropped_and_changes_no_bits") {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("a", "tsdf", 1, 8, 3, 1, 1, true);
  b.conv("c", "a", 8, 8, 3, 1, 1, false);
  b.op("r", "add", {"a", "c"}, {{"relu", int64_t(1)}});
  b.op("cat", "concat", {"a", "r"});
  b.op("cat_relu", "relu", {"cat"});
  b.op("p", "maxpool3d", {"cat_relu"}, {{"kernel", int64_t(2)}, {"stride", int64_t(2)}});
  b.op("p_relu", "relu", {"p"});
  b.conv("h", "p_relu", 16, 4, 1);
  b.op("h_relu", "relu", {"h"});
  b.conv("fine", "h_relu", 4, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  Model m = Model::compile(b.g, b.w, ModelInfo{});
  const GridDims d{18, 10, 14};
  auto x = test::random_values(size_t(d.count()), 5);
  Workspace ws;
  RunProfile prof;
  RunOptions o;
  o.profile = &prof;
  m.run(x, {1, d.z, d.y, d.x}, ws, o);
  std::vector<std::string> names;
  for (const auto& l : prof.layers) names.push_back(l.name);
  CHECK(std::find(names.begin(), names.end(), "cat_relu") == names.end());
  CHECK(std::find(names.begin(), names.end(), "p_relu") == names.end());
  bool h_relu = false;
  for (const auto& l : prof.layers) h_relu |= l.name == "h" && l.op == "conv3d+relu";
  CHECK(h_relu);

  // The reference composition, every ReLU applied.
  auto full = [](GridDims g) { return CoordSet::full(g); };
  SparseTensor in(full(d), 1);
  in.features = x;
  auto a = reference::conv3d(in, full(d), wp(b.w, "a.weight"), wp(b.w, "a.bias"), 8, 3, 1, 1, 1, true);
  auto c = reference::conv3d(a, full(d), wp(b.w, "c.weight"), wp(b.w, "c.bias"), 8, 3, 1, 1, 1, false);
  auto r = reference::add(a, c, true);
  auto cat = reference::relu(reference::concat({&a, &r}));
  const GridDims pd{d.x / 2, d.y / 2, d.z / 2};
  auto p = reference::relu(reference::maxpool3d(cat, full(pd), 2, 2));
  auto h = reference::relu(reference::conv3d(p, full(pd), wp(b.w, "h.weight"), wp(b.w, "h.bias"), 4, 1, 1, 1, 0, false));
  auto fine = reference::conv3d(h, full(pd), wp(b.w, "fine.weight"), wp(b.w, "fine.bias"), 12, 1, 1, 1, 0, false);
  CHECK(test::rel_diff(out_values(ws, "fine"), to_dense(fine)) < 1e-5f);
}

// RunOptions::winograd: the 3x3x3 stride-1 convs the Winograd rule serves
// (more than 16 output channels, or 16 over up to 64 inputs) run as F(2x2x2,
// 3x3x3) on AVX-512 (flagged in the profile, 8/27 of the direct FMAs) and give
// the direct sums' outputs within float rounding; winograd = false runs them
// direct.
TEST_CASE("winograd_convs_match_the_direct_ones_and_the_profile_says_which_ran") {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("a", "tsdf", 1, 16, 3, 1, 1, true);
  b.conv("c", "a", 16, 32, 3, 1, 1, true);
  b.conv("e", "c", 32, 32, 3, 1, 2, true);
  b.conv("f", "e", 32, 16, 3, 1, 1, true);
  b.conv("fine", "f", 16, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  Model m = Model::compile(b.g, b.w, ModelInfo{});
  const GridDims d{23, 9, 11};
  auto x = test::random_values(size_t(d.count()), 9);
  std::vector<float> out[2];
  for (int direct = 0; direct < 2; ++direct) {
    Workspace ws;
    RunProfile prof;
    RunOptions o;
    o.winograd = direct == 0;
    o.profile = &prof;
    m.run(x, {1, d.z, d.y, d.x}, ws, o);
    const auto v = ws.output("fine").values;
    out[direct].assign(v.begin(), v.end());
    const bool avx512 = engine::selected_isa() == engine::Isa::avx512;
    for (const auto& l : prof.layers) {
      INFO(l.name);
      const bool wino = direct == 0 && avx512 && (l.name == "c" || l.name == "e" || l.name == "f");
      CHECK(l.winograd == wino);
      CHECK(l.flops_fma == (wino ? l.flops_executed / 27 * 8 : l.flops_executed));
    }
  }
  float scale = 1e-3f, worst = 0.f;
  for (size_t i = 0; i < out[0].size(); ++i) {
    scale = std::max(scale, std::fabs(out[1][i]));
    worst = std::max(worst, std::fabs(out[0][i] - out[1][i]));
  }
  CHECK(worst <= 1e-5f * scale);
}

// A conv that reads a residual last writes over the residual's rows (the
// planner's overwrites_residual): the same bits as when the residual is kept
// (made an output too, so it lives to the end), on 1 and 2 threads, dense and
// frustum.
TEST_CASE("a_conv_overwriting_the_residual_it_reads_last_changes_no_bits") {
  auto build = [](bool keep) {
    test::GraphBuilder b;
    b.g.inputs = {"tsdf"};
    b.conv("a", "tsdf", 1, 16, 3, 1, 1, true);
    b.conv("red", "a", 16, 32, 1);
    b.conv("c1", "a", 16, 32, 3, 1, 1, true);
    b.conv("c2", "c1", 32, 32, 3, 1, 2, false);
    b.op("s", "add", {"c2", "red"}, {{"relu", int64_t(1)}});
    b.conv("fine", "s", 32, 12, 1);
    b.g.outputs = {{"fine", "fine"}};
    if (keep) b.g.outputs["red"] = "red";
    return Model::compile(b.g, b.w, ModelInfo{});
  };
  Model fused = build(false), kept = build(true);
  const GridDims d{21, 9, 13};
  auto x = test::random_values(size_t(d.count()), 17);
  LabelVolume region;
  region.dims = d;
  region.data.assign(size_t(d.count()), 0);
  for (size_t e = 0; e < region.data.size(); e += 7) region.data[e] = 1;
  for (int threads : {1, 2})
    for (Policy policy : {Policy::dense, Policy::frustum}) {
      INFO("threads " << threads << " policy " << policy_name(policy));
      RunOptions o;
      o.threads = threads;
      o.policy = policy;
      o.region = policy == Policy::frustum ? &region : nullptr;
      Workspace wf, wk;
      RunProfile prof;
      o.profile = &prof;
      fused.run(x, {1, d.z, d.y, d.x}, wf, o);
      o.profile = nullptr;
      kept.run(x, {1, d.z, d.y, d.x}, wk, o);
      bool c2_fused = false;
      for (const auto& l : prof.layers) c2_fused |= l.name == "c2" && l.op.rfind("conv3d+residual+relu", 0) == 0;
      CHECK(c2_fused);
      const auto a = wf.output("fine").values, b = wk.output("fine").values;
      REQUIRE(a.size() == b.size());
      CHECK(std::memcmp(a.data(), b.data(), a.size_bytes()) == 0);
    }
}
