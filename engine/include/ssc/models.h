// The six architectures as graphs, shared by the engine, the converter and the
// trainer: sscnet, edgenet-d, realtime, and cgs-sscnet, cgs-edgenet-d,
// cgs-realtime (the CGS module injected between decoder and final layers with
// any subset of coarse ranks {1,2,3}). See docs/models.md.
#pragma once
#include <cstdint>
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
// node; running statistics are consumed and removed from `weights`.
void freeze_graph(GraphDef& graph, WeightMap& weights);

struct ModelCost {
  int64_t params = 0;       // weights + biases (+ affine/batchnorm scale and shift)
  int64_t flops_dense = 0;  // 2 x MAC of conv/deconv layers over the full grid
};
ModelCost model_cost(const GraphDef& graph, GridDims input_grid);

}  // namespace ssc
