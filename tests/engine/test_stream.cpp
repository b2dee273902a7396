// RunOptions::stream_slabs: values computed chunk by chunk into a
// slab (executor.cpp, build_plan) instead of stored whole: an affine or ReLU
// that only a same-size 3x3x3 conv reads, and a residual block (a 1x1 conv as
// the residual of a 3x3x3 conv) that a 2x2x2 max pool alone reads. On a real
// F-TSDF (the NYU frame at 80x40x96, so the far field is on) graphs with
// these patterns give bitwise the outputs and labels of the stored run, dense
// and frustum, Winograd and direct, far field skipped or computed, fp32 and
// bf16, on 1 and 2 threads; their workspace is smaller by about the values no longer stored,
// and the profile keeps one row per op with the same rows and FLOPs.
#include <doctest/doctest.h>

#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

using namespace ssc;

namespace {

Model compile(test::GraphBuilder& b) {
  ModelInfo info;
  info.taxonomy = Taxonomy::default_taxonomy();
  return Model::compile(b.g, b.w, info);
}

// Pre-activation blocks as EdgeNet-D's, y = x + conv(conv(act(x))) with the
// inner activation folded into the first conv: act = an affine, then a ReLU;
// then y = x + conv(act(x)), whose conv writes over x while its chunks would
// still read x, so that ReLU is stored, not streamed.
Model preactivation_graph() {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("x", "tsdf", 1, 16, 3, 1, 1, true);
  b.affine("bn", "x", 16, true);  // read by c1 alone: streamed
  b.conv("c1", "bn", 16, 16, 3, 1, 2, true);
  b.conv("c2", "c1", 16, 16, 3, 1, 1, false);
  b.op("s", "add", {"c2", "x"});  // no ReLU: the next one is not dropped
  b.op("q", "relu", {"s"});       // read by c3 alone: streamed
  b.conv("c3", "q", 16, 16, 3, 1, 1, true);
  b.conv("c4", "c3", 16, 16, 3, 1, 1, false);
  b.op("r", "add", {"c4", "s"});
  b.op("t", "relu", {"r"});
  b.conv("c5", "t", 16, 16, 3, 1, 1, false);
  b.op("u", "add", {"c5", "r"});
  b.conv("fine", "u", 16, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  return compile(b);
}

// SSCNet's 120-grid stage: conv1_1 -> reduction2_1 (1x1) and conv2_1 ->
// conv2_2 + reduction2_1 -> pool2, with conv2_2 of dilation d.
Model pooled_graph(int d) {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 16, 3, 1, 1, true);
  b.conv("red", "c1", 16, 32, 1, 1, 1, false, false);
  b.conv("a", "c1", 16, 32, 3, 1, 1, true);
  b.conv("b", "a", 32, 32, 3, 1, d, false);
  b.op("s", "add", {"red", "b"}, {{"relu", int64_t(1)}});
  b.op("p", "maxpool3d", {"s"}, {{"kernel", int64_t(2)}, {"stride", int64_t(2)}});
  b.conv("fine", "p", 32, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  return compile(b);
}

struct Config {
  Policy policy;
  bool winograd, skip_far_field;
  Precision precision = Precision::fp32;
};

// The NYU frame's F-TSDF at 80x40x96 (307,200 voxels: 19.7 MB a 16-channel
// value, over the 16 MiB threshold), read and computed once for every case.
const TsdfResult& nyu_tsdf(const std::string& dir) {
  static const TsdfResult t = [&] {
    const SceneBin scene = read_scene_bin(dir + "/NYU0001_0000.bin");
    const DepthImage depth = read_depth(dir + "/NYU0001_0000.png");
    TsdfOptions to;
    to.dims = GridDims{80, 40, 96};
    to.voxel_size = 0.06f;
    to.truncation_voxels = 4;
    return compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  }();
  return t;
}

// Stored on 2 threads, then streamed on 2 and on 1: the same bits, a
// workspace at least `saved` bytes smaller, the same profile rows.
void check_streamed(const Model& m, const std::vector<Config>& configs, int64_t saved) {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const TsdfResult& t = nyu_tsdf(*dir);
  const GridDims d = t.tsdf.dims;
  const GridDims od = m.output_grid(d);
  LabelVolume region(od, 0);  // a wedge, as a camera frustum gives
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int x = 0; x < od.x; ++x) region.at(x, y, z) = x <= z / 2 + 3;
  for (const Config& c : configs) {
    if (c.precision == Precision::bf16 && !bf16_supported()) continue;
    CAPTURE(precision_name(c.precision));
    CAPTURE(policy_name(c.policy));
    CAPTURE(c.winograd);
    CAPTURE(c.skip_far_field);
    Workspace ws[3];
    RunProfile prof[3];
    for (int k = 0; k < 3; ++k) {
      RunOptions o;
      o.policy = c.policy;
      o.region = c.policy == Policy::frustum ? &region : nullptr;
      o.winograd = c.winograd;
      o.skip_far_field = c.skip_far_field;
      o.precision = c.precision;
      o.threads = k < 2 ? 2 : 1;
      o.stream_slabs = k > 0;
      o.profile = &prof[k];
      m.run(t.tsdf.data, {d.z, d.y, d.x}, ws[k], o);
    }
    std::map<std::string, const LayerProfile*> stored;
    for (const auto& l : prof[0].layers) stored[l.name] = &l;
    for (int k = 1; k < 3; ++k) {
      CAPTURE(k);
      const auto a = ws[0].output("fine").values, b = ws[k].output("fine").values;
      REQUIRE(a.size() == b.size());
      CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
      CHECK(ws[0].labels().data == ws[k].labels().data);
      CHECK(int64_t(ws[k].bytes()) + saved < int64_t(ws[0].bytes()));
      // One row per op (a streamed value's just before the op that computes it).
      REQUIRE(prof[k].layers.size() == prof[0].layers.size());
      for (const auto& l : prof[k].layers) {
        CAPTURE(l.name);
        REQUIRE(stored.count(l.name) == 1);
        CHECK(l.rows_active == stored[l.name]->rows_active);
        CHECK(l.flops_executed == stored[l.name]->flops_executed);
        CHECK(l.op == stored[l.name]->op);
      }
    }
  }
}

}  // namespace

TEST_CASE("streamed_preactivations_change_no_output_bit_and_shrink_the_workspace") {
  // One 19.7 MB pre-activation stored less at c1 and at c3 (x, bn and c1's
  // output, and s, q and c3's, were the peak), the slab of 12 planes (2.5 MB) more.
  check_streamed(preactivation_graph(),
                 {{Policy::dense, true, true}, {Policy::dense, true, false}, {Policy::dense, false, true},
                  {Policy::frustum, true, true}, {Policy::frustum, false, true},
                  {Policy::dense, true, true, Precision::bf16}},
                 15 * 1000 * 1000);
}

TEST_CASE("residual_blocks_pooled_as_they_are_computed_change_no_output_bit_and_shrink_the_workspace") {
  // Stored, c1 (19.7 MB), red and a (39 MB each) were alive together; streamed,
  // c1, a, the pool's output (4.9 MB) and a slab of 8 planes (3.3 MB).
  for (int d : {1, 2}) {
    CAPTURE(d);
    check_streamed(pooled_graph(d),
                   {{Policy::dense, true, true}, {Policy::dense, false, false}, {Policy::frustum, true, true},
                    {Policy::frustum, false, true}, {Policy::frustum, true, true, Precision::bf16}},
                   25 * 1000 * 1000);
  }
}
