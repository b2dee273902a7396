// The CGS module (paper section II.B, Fig. 2; docs/models.md), shared by the
// three cgs-* architectures.
#include "models_common.h"
#include "ssc/models.h"

namespace ssc::models {

// reshape: conv k3 (decoder channels -> 16) + ReLU, shared by the branches.
// Per rank K, module cgs.r<K>:
//   top    conv k3 16 -> 16
//   res1   pre-activation residual block, dilation 2
//   res2   pre-activation residual block, dilation 2
//   bn     batch norm + ReLU (pre-activation of the bottom conv)
//   out    conv k1 16 -> classes(K)            => graph output "rank<K>"
// The rank logits are what the module hands on (paper eq. 2): concatenated
// after the main features, in ascending rank order (c1 < c2 < c3).
std::vector<std::string> add_cgs(GraphBuilder& b, const std::string& x, const std::vector<int>& ranks) {
  const std::string shared = b.conv("cgs.reshape", x, kCgsChannels, {.kernel = 3, .relu = true});
  std::vector<std::string> outs;
  for (int rank : ranks) {
    const std::string m = "cgs.r" + std::to_string(rank);
    std::string h = b.conv(m + ".top", shared, kCgsChannels, {.kernel = 3});
    h = b.preact_resblock(m + ".res1", h, 2);
    h = b.preact_resblock(m + ".res2", h, 2);
    h = b.batchnorm(m + ".bn", h);
    h = b.relu(m + ".relu", h);
    h = b.conv(m + ".out", h, cgs_rank_classes(rank), {.kernel = 1});
    b.output("rank" + std::to_string(rank), h);
    outs.push_back(h);
  }
  return outs;
}

}  // namespace ssc::models
