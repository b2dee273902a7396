// Internal: a small graph builder shared by the model builders
// (models_sscnet.cpp, models_edgenet.cpp, models_realtime.cpp, models_cgs.cpp).
// Node names are PyTorch module paths ("res4_1.bn1", "cgs.r2.top"), so that
// "<node>.weight" is exactly the state_dict key of the reference modules in
// tools/pytorch/ssc_models.py.
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"

namespace ssc::models {

// PyTorch's BatchNorm default; the Keras EdgeNet used 1e-3, but the CGS
// paper's re-implementations are PyTorch modules.
inline constexpr double kBatchNormEps = 1e-5;

struct ConvArgs {
  int kernel = 3;
  int stride = 1;
  int dilation = 1;
  int padding = -1;  // -1: "same", dilation * (kernel - 1) / 2
  bool bias = true;
  bool relu = false;
};

class GraphBuilder {
 public:
  explicit GraphBuilder(const std::string& input = "tsdf", int64_t input_channels = 1);

  // Each returns the new node's name (its output tensor).
  std::string conv(const std::string& name, const std::string& x, int64_t cout, ConvArgs a = {});
  std::string deconv(const std::string& name, const std::string& x, int64_t cout, bool bias = true,
                     bool relu = false);
  std::string batchnorm(const std::string& name, const std::string& x, double eps = kBatchNormEps);
  std::string relu(const std::string& name, const std::string& x);
  std::string maxpool(const std::string& name, const std::string& x);
  std::string add(const std::string& name, const std::string& a, const std::string& b, bool relu);
  std::string concat(const std::string& name, const std::vector<std::string>& xs);
  std::string softmax(const std::string& name, const std::string& x);

  // Pre-activation residual block (EdgeNet's "BN-ReLU-conv-BN-ReLU-conv + skip"),
  // module `name` with children bn1, conv1, bn2, conv2; `first_bn` false gives
  // EdgeNet's centre block that starts with a bare ReLU.
  std::string preact_resblock(const std::string& name, const std::string& x, int dilation,
                              bool first_bn = true);

  int64_t channels(const std::string& tensor) const;
  void output(const std::string& role, const std::string& node) { g_.outputs[role] = node; }
  GraphDef finish() { return std::move(g_); }

 private:
  GraphNode& add_node(const std::string& name, const std::string& op, std::vector<std::string> inputs,
                      int64_t out_channels);
  void param(GraphNode& n, const std::string& suffix, std::vector<int64_t> shape);

  GraphDef g_;
  std::map<std::string, int64_t> channels_;
};

// The CGS module on decoder features `x` (docs/models.md): reshape conv to
// kCgsChannels, one branch per rank; records the "rank<K>" outputs and returns
// the rank logits in ascending rank order, ready to be concatenated after x.
std::vector<std::string> add_cgs(GraphBuilder& b, const std::string& x, const std::vector<int>& ranks);

GraphDef build_sscnet_graph(const std::vector<int>* cgs_ranks);
GraphDef build_edgenet_graph(const std::vector<int>* cgs_ranks);
GraphDef build_realtime_graph(const std::vector<int>* cgs_ranks);

}  // namespace ssc::models
