// The model graph as stored in a .sscm file: what the engine executes and the
// trainer builds. Plain data; the engine gives it meaning (see docs/engine.md).
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <variant>
#include <vector>

namespace ssc {

using AttrValue = std::variant<int64_t, double, std::string, std::vector<int64_t>, std::vector<double>>;

struct GraphNode {
  std::string name;                        // unique, e.g. "conv3_1"
  std::string op;                          // e.g. "conv3d", "deconv3d", "maxpool3d", "affine", "relu", "add", "concat"
  std::vector<std::string> inputs;         // graph inputs or earlier nodes, in order
  std::map<std::string, AttrValue> attrs;  // e.g. {"kernel", 3}, {"stride", 1}, {"dilation", 2}, {"relu", 1}
  std::vector<std::string> params;         // tensor names, e.g. "conv3_1.weight", "conv3_1.bias"
};

struct ParamSpec {
  std::string name;            // "conv3_1.weight"
  std::vector<int64_t> shape;  // PyTorch layout: Conv3d [Cout, Cin, kD, kH, kW], ConvTranspose3d [Cin, Cout, k...]
};

struct GraphDef {
  std::vector<std::string> inputs;              // e.g. {"tsdf"}
  std::vector<GraphNode> nodes;                 // topological order
  std::map<std::string, std::string> outputs;   // role -> node: "fine" -> "fc12", "rank1" -> "cgs_r1_out", ...
  std::vector<ParamSpec> params;                // every tensor the graph needs, with its shape
};

// fp32 host tensor used to hand weights between converter, trainer and engine.
struct HostTensor {
  std::vector<int64_t> shape;
  std::vector<float> values;
};
using WeightMap = std::map<std::string, HostTensor>;

}  // namespace ssc
