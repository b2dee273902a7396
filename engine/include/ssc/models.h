// The six architectures as graphs, shared by the engine, the converter and the
// trainer: sscnet, edgenet-d, realtime, and cgs-sscnet, cgs-edgenet-d,
// cgs-realtime (the CGS module injected between decoder and final layers with
// any subset of coarse ranks {1,2,3}). See docs/models.md.
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/tsdf.h"
#include "ssc/formats/volume.h"

namespace ssc {

struct ModelOptions {
  std::vector<int> cgs_ranks = {1, 2, 3};  // used by the cgs-* architectures only
};

struct ModelSpec {
  std::string arch;
  GraphDef graph;  // trainable form: contains batchnorm nodes where the model has them
  GridDims input_grid;
  float input_voxel_size = 0.02f;
  int truncation_voxels = 12;
  TsdfVariant tsdf_variant = TsdfVariant::sscnet;
  GridDims output_grid = kGrid60;
  std::vector<int> cgs_ranks;  // empty for the base models
};

// "sscnet", "edgenet-d", "realtime", "cgs-sscnet", "cgs-edgenet-d", "cgs-realtime".
const std::vector<std::string>& model_architectures();

// Unknown architecture or invalid ranks: ssc::Error.
ModelSpec build_model(const std::string& arch, const ModelOptions& options = {});

// Folds every batchnorm into the convolution before it where that is exact
// (the conv's output feeds only that batchnorm), else turns it into an affine
// node; running statistics are consumed and removed from `weights`. Then a
// relu node is fused into the conv/deconv/affine/add before it when nothing
// else reads that node's output. Missing or mis-shaped tensors and
// non-positive or non-finite variances: ssc::Error naming the tensor.
void freeze_graph(GraphDef& graph, WeightMap& weights);

// Shape of one tensor of a graph: channels x grid (batch 1).
struct TensorShape {
  int64_t channels = 0;
  GridDims grid;
  friend bool operator==(const TensorShape&, const TensorShape&) = default;
};

// Checks a graph and infers every tensor's shape for an input of `input_grid`
// (graph input channels: 1): node names unique and distinct from the inputs;
// nodes in topological order; known ops with valid attrs; every param a node
// needs listed once in GraphDef::params with the shape its op implies, and no
// param unused; channel and grid sizes consistent (add: equal shapes, concat:
// equal grids); outputs naming nodes. Anything else is an ssc::Error whose
// message starts with `what` (e.g. the file the graph came from).
std::map<std::string, TensorShape> infer_shapes(const GraphDef& graph, GridDims input_grid,
                                                const std::string& what = "graph");

// The parameter tensors `graph` expects from a checkpoint, with their shapes:
// GraphDef::params. Exposed as a map for look-ups by name.
std::map<std::string, std::vector<int64_t>> expected_params(const GraphDef& graph);

struct ModelCost {
  int64_t params = 0;       // weights + biases (+ affine/batchnorm scale and shift)
  int64_t flops_dense = 0;  // 2 x MAC of conv/deconv layers over the full grid
};
ModelCost model_cost(const GraphDef& graph, GridDims input_grid);

// The CGS module's fixed sizes (docs/models.md): the reshape conv maps the
// decoder features to kCgsChannels; every branch works at that width.
inline constexpr int kCgsChannels = 16;
// Classes predicted by each coarse rank's branch: rank 1 -> 2, 2 -> 3, 3 -> 6.
int cgs_rank_classes(int rank);

}  // namespace ssc
