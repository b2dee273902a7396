// The compiled form of a GraphDef: validated nodes with packed weights, relu
// and residual adds fused into their producers, and per-run execution plans.
#pragma once
#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "ssc/engine.h"
#include "tensor/coord_set.h"
#include "tensor/kernel_map.h"
#include "tensor/line_bits.h"

namespace ssc::engine {

enum class OpKind { input, conv, deconv, maxpool, affine, relu, add, concat, softmax };
const char* op_kind_name(OpKind k);

// One value of the graph: a graph input or a node's output.
struct CNode {
  std::string name;
  OpKind op = OpKind::input;
  std::vector<int> inputs;  // value indices
  int channels = 0;         // output channels
  MapGeometry geom;         // conv, deconv, maxpool
  bool relu = false;        // fused output ReLU
  int residual = -1;        // conv: value added before the ReLU (fused add)
  std::vector<float> weights;  // conv/deconv: packed [K][cin][cout]
  std::vector<uint32_t> weights_bf16;  // conv with 16/32/64 input channels: bf16 pairs (Precision::bf16)
  std::vector<float> weights_wino;     // 3x3x3 stride-1 conv_wino_serves layers on AVX-512: F(2x2x2, 3x3x3) weights (fp32)
  std::vector<float> bias;     // conv/deconv (empty = none)
  std::vector<float> scale, shift;  // affine
};

// The optional weights a conv call passes to the kernel (ConvKernelArgs): bf16
// pairs in bf16 mode where the layer has them, else the F(2x2x2, 3x3x3) weights where
// Winograd is on and the layer has them. The executor and the far field's
// constant rows both ask here, so they take the same kernel path.
inline const uint32_t* call_weights_bf16(const CNode& n, bool bf16) {
  return bf16 && !n.weights_bf16.empty() ? n.weights_bf16.data() : nullptr;
}
inline const float* call_weights_wino(const CNode& n, bool bf16, bool winograd) {
  return winograd && !call_weights_bf16(n, bf16) && !n.weights_wino.empty() ? n.weights_wino.data() : nullptr;
}

struct CompiledModel {
  uint64_t id = 0;
  ModelInfo info;
  std::vector<CNode> values;            // topological; graph inputs first
  int num_inputs = 0;
  std::map<std::string, int> outputs;   // role -> value
  std::array<int, 4> rank_value{-1, -1, -1, -1};  // rank r -> value of "rank<r>" output
};

std::shared_ptr<CompiledModel> compile_graph(const GraphDef& graph, const WeightMap& weights, ModelInfo info);

// Grid of every value for the given input grid; ssc::Error if a layer would be empty.
std::vector<GridDims> infer_dims(const CompiledModel& m, GridDims input);

// Graph input x is read only by conv/deconv/maxpool (through kernel maps) and
// is no output: the frustum policy then keeps it whole (every voxel).
bool input_read_through_maps_only(const CompiledModel& m, int x);

// Frustum: the voxels each value must have so that the outputs are exact on
// `region` (at the outputs' grid). One bit mask per value in `req`, whose
// storage is reused from call to call; full[i] = every voxel. A value needed
// at full_fraction of its grid or more is made whole (1.0: only when every
// voxel is needed). Microseconds per value: one thread.
void required_masks(const CompiledModel& m, const std::vector<GridDims>& dims, const LabelVolume& region,
                    std::vector<LineBits>& req, std::vector<char>& full, double full_fraction = 1.0);
// The same masks computed on one byte per voxel, pass by pass, split over
// `threads` (the masks do not depend on it): the oracle of required_masks in
// the tests.
void required_masks_reference(const CompiledModel& m, const std::vector<GridDims>& dims, const LabelVolume& region,
                              std::vector<std::vector<uint8_t>>& req, std::vector<char>& full,
                              double full_fraction = 1.0, int threads = 1);

// Marks, in `in_mask` (input grid), every input voxel that some voxel of
// `out_mask` reads through geometry g (forward or transposed); separable per axis.
struct WorkspaceState;
// Runs the model; the results land in `ws` (see ssc::Workspace).
void execute(const CompiledModel& m, std::span<const float> input, const std::vector<int64_t>& shape,
             WorkspaceState& ws, const RunOptions& options);

void dilate_through(const std::vector<uint8_t>& out_mask, GridDims out_dims, const MapGeometry& g, GridDims in_dims,
                    std::vector<uint8_t>& in_mask, int threads = 1);

}  // namespace ssc::engine
