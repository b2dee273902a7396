// RunOptions::stream_preactivations: an affine or ReLU that only a same-size
// 3x3x3 conv reads is computed chunk by chunk into a slab (executor.cpp,
// build_plan) instead of stored whole. On a real F-TSDF (the NYU frame at
// 80x40x96, so the far field is on) a graph with an affine before a dilation-2
// conv, a ReLU before a dilation-1 conv, and a ReLU whose conv writes over its
// input (not streamed) gives bitwise the outputs and
// labels of the stored run, dense and frustum, Winograd and direct, far field
// skipped or computed, on 1 and 2 threads, and its workspace is smaller by
// about the pre-activations it no longer stores.
#include <doctest/doctest.h>

#include <cstring>
#include <string>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

using namespace ssc;

namespace {

Model streamed_graph() {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("x", "tsdf", 1, 16, 3, 1, 1, true);
  // Pre-activation blocks as EdgeNet-D's, y = x + conv(conv(act(x))) with
  // the inner activation folded into the first conv: act = an affine, then a ReLU.
  b.affine("bn", "x", 16, true);  // read by c1 alone: streamed
  b.conv("c1", "bn", 16, 16, 3, 1, 2, true);
  b.conv("c2", "c1", 16, 16, 3, 1, 1, false);
  b.op("s", "add", {"c2", "x"});  // no ReLU: the next one is not dropped
  b.op("q", "relu", {"s"});       // read by c3 alone: streamed
  b.conv("c3", "q", 16, 16, 3, 1, 1, true);
  b.conv("c4", "c3", 16, 16, 3, 1, 1, false);
  b.op("r", "add", {"c4", "s"});
  // y = x + conv(act(x)): the conv writes over x while its chunks would still
  // read x, so this ReLU is stored, not streamed.
  b.op("t", "relu", {"r"});
  b.conv("c5", "t", 16, 16, 3, 1, 1, false);
  b.op("u", "add", {"c5", "r"});
  b.conv("fine", "u", 16, 12, 1);
  b.g.outputs = {{"fine", "fine"}};
  ModelInfo info;
  info.taxonomy = Taxonomy::default_taxonomy();
  return Model::compile(b.g, b.w, info);
}

}  // namespace

TEST_CASE("streamed_preactivations_change_no_output_bit_and_shrink_the_workspace") {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const SceneBin scene = read_scene_bin(*dir + "/NYU0001_0000.bin");
  const DepthImage depth = read_depth(*dir + "/NYU0001_0000.png");
  TsdfOptions to;
  to.dims = GridDims{80, 40, 96};  // 307,200 voxels: 19.7 MB a 16-channel value, over the 16 MiB threshold
  to.voxel_size = 0.06f;
  to.truncation_voxels = 4;
  const TsdfResult t = compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  const GridDims d = to.dims;
  const Model m = streamed_graph();
  LabelVolume region(d, 0);  // a wedge, as a camera frustum gives
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) region.at(x, y, z) = x <= z / 2 + 3;
  struct Config {
    Policy policy;
    bool winograd, skip_far_field;
  };
  for (const Config& c : {Config{Policy::dense, true, true}, Config{Policy::dense, true, false},
                          Config{Policy::dense, false, true}, Config{Policy::frustum, true, true},
                          Config{Policy::frustum, false, true}}) {
    CAPTURE(policy_name(c.policy));
    CAPTURE(c.winograd);
    CAPTURE(c.skip_far_field);
    // Stored on 2 threads, then streamed on 2 and on 1.
    Workspace ws[3];
    RunProfile prof[3];
    for (int k = 0; k < 3; ++k) {
      RunOptions o;
      o.policy = c.policy;
      o.region = c.policy == Policy::frustum ? &region : nullptr;
      o.winograd = c.winograd;
      o.skip_far_field = c.skip_far_field;
      o.threads = k < 2 ? 2 : 1;
      o.stream_preactivations = k > 0;
      o.profile = &prof[k];
      m.run(t.tsdf.data, {d.z, d.y, d.x}, ws[k], o);
    }
    for (int k = 1; k < 3; ++k) {
      CAPTURE(k);
      const auto a = ws[0].output("fine").values, b = ws[k].output("fine").values;
      REQUIRE(a.size() == b.size());
      CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
      CHECK(ws[0].labels().data == ws[k].labels().data);
      // One 19.7 MB pre-activation stored less at c1 and at c3 (x, bn and
      // c1's output, and s, q and c3's, were the peak), the slab of 12 planes
      // (2.5 MB) more.
      CHECK(ws[k].bytes() + 15 * 1000 * 1000 < ws[0].bytes());
      // The profile keeps a row per op, the pre-activations' before their convs, with the same rows computed.
      REQUIRE(prof[k].layers.size() == prof[0].layers.size());
      for (size_t l = 0; l < prof[0].layers.size(); ++l) {
        CAPTURE(prof[0].layers[l].name);
        CHECK(prof[k].layers[l].name == prof[0].layers[l].name);
        CHECK(prof[k].layers[l].rows_active == prof[0].layers[l].rows_active);
        CHECK(prof[k].layers[l].flops_executed == prof[0].layers[l].flops_executed);
      }
    }
  }
}
