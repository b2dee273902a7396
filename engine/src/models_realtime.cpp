// Real-Time (Chen, Xing, Zeng, ICIP 2020) as ssc designs it from the published
// description (no code is public; docs/models.md): a light 3D CNN on the
// 60x36x60 0.08 m F-TSDF, feature aggregation by parallel dilated branches at
// 30x18x30, and a conditioned prediction: a 2-class occupancy head whose
// softmax is concatenated with the features before the 12-class head. In
// cgs-realtime the CGS rank streams take the conditioned prediction's place.
#include "models_common.h"

namespace ssc::models {

namespace {

// Feature aggregation: three parallel k3 branches with dilations 1, 2, 3 (three
// receptive fields), concatenated, BN + ReLU, fused back to the input width by
// a 1x1 conv, added to the input (residual) and ReLU.
std::string aggregation(GraphBuilder& b, const std::string& name, const std::string& x, int64_t branch) {
  std::vector<std::string> branches;
  for (int d = 1; d <= 3; ++d)
    branches.push_back(b.conv(name + ".b" + std::to_string(d), x, branch, {.kernel = 3, .dilation = d, .bias = false}));
  std::string h = b.concat(name + ".cat", branches);
  h = b.batchnorm(name + ".bn", h);
  h = b.relu(name + ".relu", h);
  h = b.conv(name + ".fuse", h, b.channels(x), {.kernel = 1});
  return b.add(name + ".add", x, h, true);
}

}  // namespace

GraphDef build_realtime_graph(const std::vector<int>* cgs_ranks) {
  GraphBuilder b("tsdf", 1);
  // 60x36x60 stem.
  std::string x = b.conv("conv1", "tsdf", 16, {.kernel = 3, .bias = false});
  x = b.batchnorm("bn1", x);
  const std::string s1 = b.relu("relu1", x);
  // -> 30x18x30.
  x = b.conv("down", s1, 32, {.kernel = 3, .stride = 2, .padding = 1, .bias = false});
  x = b.batchnorm("bn_down", x);
  x = b.relu("relu_down", x);
  x = aggregation(b, "agg1", x, 16);
  x = aggregation(b, "agg2", x, 8);
  // -> 60x36x60, added to the stem (skip connection).
  x = b.deconv("up", x, 16, /*bias=*/false);
  x = b.batchnorm("bn_up", x);
  const std::string features = b.add("skip", x, s1, true);  // 16 ch: the decoder output

  std::vector<std::string> head_in = {features};
  if (cgs_ranks) {
    const auto ranks = add_cgs(b, features, *cgs_ranks);
    head_in.insert(head_in.end(), ranks.begin(), ranks.end());
  } else {
    // Conditioned prediction: occupancy first, its probabilities condition the
    // semantic head.
    const std::string occ = b.conv("occ", features, 2, {.kernel = 1});
    b.output("occupancy", occ);
    head_in.push_back(b.softmax("occ_prob", occ));
  }
  x = b.concat("cond", head_in);
  x = b.conv("final1", x, 16, {.kernel = 1, .relu = true});
  x = b.conv("final2", x, 12, {.kernel = 1});
  b.output("fine", x);
  return b.finish();
}

}  // namespace ssc::models
