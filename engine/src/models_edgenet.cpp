// EdgeNet-D (Dourado et al., ICPR 2020, depth only; "USSCNet" in its code):
// the Keras residual U-Net of ../shared/reference/models.md. Convolutions keep
// Keras' default bias; batch norm uses PyTorch's eps (the CGS paper's models
// are PyTorch re-implementations).
#include "models_common.h"

namespace ssc::models {

GraphDef build_edgenet_graph(const std::vector<int>* cgs_ranks) {
  GraphBuilder b("tsdf", 1);
  const ConvArgs k3{.kernel = 3};

  // Trunk at 240x144x240 -> 120 -> 60.
  std::string x = b.conv("conv1", "tsdf", 8, k3);
  x = b.preact_resblock("res1", x, 1);
  x = b.maxpool("pool1", x);
  x = b.conv("conv2", x, 16, k3);
  x = b.preact_resblock("res2", x, 1);
  const std::string y = b.maxpool("pool2", x);  // 60x36x60, 16 ch

  // U at 60 -> 30 -> 15.
  x = b.conv("conv3", y, 32, k3);
  const std::string down3 = b.preact_resblock("res3", x, 1);
  x = b.maxpool("pool3", down3);
  x = b.conv("conv4", x, 64, k3);
  x = b.preact_resblock("res4_1", x, 2);
  const std::string down4 = b.preact_resblock("res4_2", x, 2);
  x = b.maxpool("pool4", down4);
  x = b.conv("conv5", x, 128, k3);
  x = b.preact_resblock("res5_1", x, 2);
  x = b.preact_resblock("res5_2", x, 2, /*first_bn=*/false);  // Keras: starts with a bare ReLU

  // Up 15 -> 30 -> 60.
  x = b.deconv("up4", x, 64);
  x = b.concat("cat4", {down4, x});
  x = b.conv("conv6", x, 64, k3);
  x = b.preact_resblock("res6_1", x, 1);
  x = b.preact_resblock("res6_2", x, 1);
  x = b.deconv("up3", x, 32);
  x = b.concat("cat3", {down3, x});
  x = b.conv("conv7", x, 32, k3);
  x = b.preact_resblock("res7", x, 1);

  std::string features = b.concat("cat_fin", {y, x});  // 48 ch: the decoder output
  if (cgs_ranks) {
    std::vector<std::string> head_in = {features};
    const auto ranks = add_cgs(b, features, *cgs_ranks);
    head_in.insert(head_in.end(), ranks.begin(), ranks.end());
    features = b.concat("cgs_concat", head_in);
  }
  x = b.conv("fin_1", features, 16, {.kernel = 1, .relu = true});
  x = b.conv("fin_2", x, 16, {.kernel = 1, .relu = true});
  x = b.conv("fin_3", x, 12, {.kernel = 1});
  b.output("fine", x);
  return b.finish();
}

}  // namespace ssc::models
