// SSCNet (Song et al. 2017), layer for layer as the released Caffe prototxt
// (../shared/reference/models.md): 930,508 parameters, Caffe layer names.
#include "models_common.h"

namespace ssc::models {

GraphDef build_sscnet_graph(const std::vector<int>* cgs_ranks) {
  GraphBuilder b("tsdf", 1);
  const ConvArgs k3{.kernel = 3, .relu = false};
  const ConvArgs k3r{.kernel = 3, .relu = true};
  const ConvArgs k3d2{.kernel = 3, .dilation = 2, .relu = false};
  const ConvArgs k3d2r{.kernel = 3, .dilation = 2, .relu = true};

  // 240x144x240 -> 120x72x120.
  std::string x = b.conv("conv1_1", "tsdf", 16, {.kernel = 7, .stride = 2, .padding = 3, .relu = true});
  const std::string red2 = b.conv("reduction2_1", x, 32, {.kernel = 1, .bias = false});
  x = b.conv("conv2_1", x, 32, k3r);
  x = b.conv("conv2_2", x, 32, k3);
  x = b.add("res2_2", red2, x, true);
  x = b.maxpool("pool2", x);  // -> 60x36x60

  const std::string red3 = b.conv("reduction3_1", x, 64, {.kernel = 1, .bias = false});
  x = b.conv("conv3_1", x, 64, k3r);
  x = b.conv("conv3_2", x, 64, k3);
  const std::string res3_2 = b.add("res3_2", red3, x, true);
  x = b.conv("conv3_3", res3_2, 64, k3r);
  x = b.conv("conv3_4", x, 64, k3);
  const std::string res3_4 = b.add("res3_4", res3_2, x, true);
  x = b.conv("conv3_5", res3_4, 64, k3d2r);
  x = b.conv("conv3_6", x, 64, k3d2);
  const std::string res3_6 = b.add("res3_6", res3_4, x, true);
  x = b.conv("conv3_7", res3_6, 64, k3d2r);
  x = b.conv("conv3_8", x, 64, k3d2);
  const std::string res3_8 = b.add("res3_8", res3_6, x, true);

  x = b.concat("concat3", {res3_2, res3_4, res3_6, res3_8});
  // The prototxt's ReLU after the concat; its inputs are ReLU outputs already,
  // so it changes nothing, but the graph stays the prototxt's.
  std::string features = b.relu("concat3_relu", x);

  // CGS goes between this decoder output and the final 1x1 layers.
  std::vector<std::string> head_in = {features};
  if (cgs_ranks) {
    const auto ranks = add_cgs(b, features, *cgs_ranks);
    head_in.insert(head_in.end(), ranks.begin(), ranks.end());
    features = b.concat("cgs_concat", head_in);
  }
  x = b.conv("conv4_1", features, 128, {.kernel = 1, .relu = true});
  x = b.conv("conv4_2", x, 128, {.kernel = 1, .relu = true});
  x = b.conv("fc12", x, 12, {.kernel = 1});
  b.output("fine", x);
  return b.finish();
}

}  // namespace ssc::models
