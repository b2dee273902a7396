// RunOptions::profile: the per-layer profile of a run. Profiling changes no
// result, executed FLOPs count exactly the taps that name an input row, and
// the dense-equivalent count is ssc::model_cost's.
#include <doctest/doctest.h>

#include <cstring>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/models.h"

using namespace ssc;

namespace {

// Every op kind: strided, dilated and 1x1 convs, a fused residual and ReLU,
// pooling, a deconv, a concat, an affine, a softmax.
test::GraphBuilder profile_net() {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 8, 5, 2, 1, true);
  b.conv("c2", "c1", 8, 8, 3, 1, 2, true);
  b.conv("c3", "c2", 8, 8, 3, 1, 1, false);
  b.op("r3", "add", {"c1", "c3"}, {{"relu", int64_t(1)}});
  b.op("p", "maxpool3d", {"r3"}, {{"kernel", int64_t(2)}, {"stride", int64_t(2)}});
  b.conv("c4", "p", 8, 16, 3, 1, 1, true);
  b.deconv("up", "c4", 16, 8, true);
  b.op("cat", "concat", {"r3", "up"});
  b.affine("bn", "cat", 16, true);
  b.conv("fine", "bn", 16, 12, 1);
  b.op("sm", "softmax", {"fine"});
  b.g.outputs = {{"fine", "fine"}, {"prob", "sm"}};
  return b;
}

std::vector<float> values(const Workspace& ws, const std::string& role) {
  auto v = ws.output(role);
  return {v.values.begin(), v.values.end()};
}

// Taps of a k-wide, stride-1, 'same'-padded kernel that fall inside an axis of n voxels.
int64_t axis_taps(int n, int k, int dil) {
  const int pad = dil * (k - 1) / 2;
  int64_t t = 0;
  for (int o = 0; o < n; ++o)
    for (int j = 0; j < k; ++j) t += (o - pad + j * dil >= 0 && o - pad + j * dil < n);
  return t;
}

// One profiled run of m on x (grid d) in a fresh workspace.
RunProfile profiled_run(const Model& m, const std::vector<float>& x, GridDims d, RunOptions o = {}) {
  RunProfile prof;
  o.profile = &prof;
  o.labels = false;
  Workspace ws;
  m.run(x, {d.z, d.y, d.x}, ws, o);
  return prof;
}

}  // namespace

TEST_CASE("profiled_runs_give_bitwise_the_same_outputs_as_unprofiled_ones_dense_and_frustum") {
  auto b = profile_net();
  Model m = Model::compile(b.g, b.w);
  const GridDims d{20, 12, 16};
  const auto x = test::random_values(size_t(d.count()), 3);
  const GridDims od = m.output_grid(d);
  LabelVolume region(od, 0);
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int xx = 0; xx < od.x; ++xx) region.at(xx, y, z) = xx <= z;
  for (Policy policy : {Policy::dense, Policy::frustum}) {
    CAPTURE(policy_name(policy));
    RunOptions off;
    off.policy = policy;
    off.labels = false;
    off.threads = 2;
    if (policy == Policy::frustum) off.region = &region;
    RunOptions on = off;
    RunProfile prof;
    on.profile = &prof;
    Workspace a, p;
    m.run(x, {d.z, d.y, d.x}, a, off);
    m.run(x, {d.z, d.y, d.x}, p, on);
    CHECK(prof.plan_built);
    for (const char* role : {"fine", "prob"}) {
      const auto va = values(a, role), vp = values(p, role);
      REQUIRE(va.size() == vp.size());
      CHECK(std::memcmp(va.data(), vp.data(), va.size() * sizeof(float)) == 0);
    }
    // A second profiled run reuses the plan and still matches.
    m.run(x, {d.z, d.y, d.x}, p, on);
    CHECK_FALSE(prof.plan_built);
    CHECK(prof.plan_s == 0.0);
    const auto va = values(a, "fine"), vp = values(p, "fine");
    CHECK(std::memcmp(va.data(), vp.data(), va.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("the_profile_lists_every_executed_layer_with_its_fused_ops_rows_and_times") {
  auto b = profile_net();
  Model m = Model::compile(b.g, b.w);
  const GridDims d{20, 12, 16};
  const auto x = test::random_values(size_t(d.count()), 4);
  const RunProfile prof = profiled_run(m, x, d);
  // add and the separate ReLU are fused away: input, c1, c2, c3, p, c4, up, cat, bn, fine, sm.
  REQUIRE(prof.layers.size() == 11);
  CHECK(prof.layers[0].op == "input");
  CHECK(prof.layers[1].op == "conv3d+relu");
  CHECK(prof.layers[3].name == "c3");
  CHECK(prof.layers[3].op == "conv3d+residual+relu");
  CHECK(prof.layers[4].op == "maxpool3d");
  CHECK(prof.layers[6].op == "deconv3d+relu");
  CHECK(prof.layers[1].kernel_volume == 125);
  CHECK(prof.layers[1].cin == 1);
  CHECK(prof.layers[1].cout == 8);
  double sum = 0;
  for (const auto& l : prof.layers) {
    CAPTURE(l.name);
    CHECK(l.rows_active == l.rows_dense);  // dense policy
    CHECK(l.build_s >= 0);
    CHECK(l.move_s >= 0);
    CHECK(l.arith_s >= 0);
    CHECK(l.build_s + l.move_s + l.arith_s == doctest::Approx(l.wall_s).epsilon(1e-9));
    sum += l.wall_s;
  }
  CHECK(sum <= prof.total_s);
  CHECK(prof.plan_s > 0);
  CHECK(prof.plan_maps_s > 0);
}

TEST_CASE("executed_flops_of_a_dense_run_count_the_taps_inside_the_grid_and_dense_flops_match_model_cost") {
  test::GraphBuilder b;
  b.g.inputs = {"x"};
  b.conv("a", "x", 1, 8, 3, 1, 1, true);     // border taps are padding: not executed
  b.conv("c", "a", 8, 16, 3, 1, 2, false);   // dilated
  b.conv("h", "c", 16, 4, 1);                // 1x1: every tap present
  b.g.outputs = {{"out", "h"}};
  Model m = Model::compile(b.g, b.w);
  const GridDims d{9, 7, 11};
  const auto x = test::random_values(size_t(d.count()), 5);
  const RunProfile prof = profiled_run(m, x, d);
  REQUIRE(prof.layers.size() == 4);
  const int64_t taps_a = axis_taps(d.x, 3, 1) * axis_taps(d.y, 3, 1) * axis_taps(d.z, 3, 1);
  const int64_t taps_c = axis_taps(d.x, 3, 2) * axis_taps(d.y, 3, 2) * axis_taps(d.z, 3, 2);
  CHECK(prof.layers[1].flops_executed == 2 * 1 * 8 * taps_a);
  CHECK(prof.layers[2].flops_executed == 2 * 8 * 16 * taps_c);
  CHECK(prof.layers[3].flops_executed == 2 * 16 * 4 * d.count());
  CHECK(prof.layers[3].flops_executed == prof.layers[3].flops_dense);
  CHECK(prof.layers[1].flops_dense == 2 * 1 * 8 * 27 * d.count());
  CHECK(prof.flops_dense() == model_cost(b.g, d).flops_dense);
  CHECK(prof.layers[0].flops_executed == 0);
}

TEST_CASE("a_graph_whose_taps_never_leave_the_grid_executes_exactly_its_dense_flops") {
  // 1x1 convs and a stride-2 deconv: every tap names an input voxel.
  test::GraphBuilder b;
  b.g.inputs = {"x"};
  b.conv("a", "x", 1, 8, 1, 1, 1, true);
  b.deconv("up", "a", 8, 4, true);
  b.conv("h", "up", 4, 3, 1);
  b.g.outputs = {{"out", "h"}};
  Model m = Model::compile(b.g, b.w);
  const GridDims d{6, 5, 4};
  const auto x = test::random_values(size_t(d.count()), 6);
  const RunProfile prof = profiled_run(m, x, d);
  CHECK(prof.flops_executed() == prof.flops_dense());
  CHECK(prof.flops_dense() == model_cost(b.g, d).flops_dense);
}

TEST_CASE("frustum_profiles_report_the_active_fraction_and_execute_fewer_flops") {
  auto b = profile_net();
  Model m = Model::compile(b.g, b.w);
  const GridDims d{20, 12, 16};
  const auto x = test::random_values(size_t(d.count()), 7);
  const GridDims od = m.output_grid(d);
  LabelVolume region(od, 0);
  region.at(0, 0, 0) = 1;
  const RunProfile dense = profiled_run(m, x, d);
  RunOptions o;
  o.policy = Policy::frustum;
  o.region = &region;
  const RunProfile fr = profiled_run(m, x, d, o);
  REQUIRE(fr.layers.size() == dense.layers.size());
  CHECK(fr.plan_built);
  CHECK(fr.plan_masks_s > 0);
  CHECK(fr.flops_executed() < dense.flops_executed());
  CHECK(fr.flops_dense() == dense.flops_dense());
  const auto& last = fr.layers.back();
  CHECK(last.rows_active < last.rows_dense);
  for (size_t i = 0; i < fr.layers.size(); ++i) CHECK(fr.layers[i].rows_active <= dense.layers[i].rows_active);
}
