// ssc::engine: compile a model graph (ssc::GraphDef + ssc::WeightMap) once into
// an immutable Model and run it on the CPU, from as many threads as you like,
// each with its own Workspace. See docs/engine.md.
//
//   ssc::Model model = ssc::Model::compile(graph, weights, info);
//   ssc::Workspace ws;                      // one per thread; reuse it
//   model.run(tsdf.data(), {1, 240, 144, 240}, ws);
//   auto fine = ws.output("fine");          // [12, 36, 60, 60]... as shape()
//   const ssc::LabelVolume& labels = ws.labels();
#pragma once
#include <cstddef>  // before volume.h, which uses size_t without it
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "ssc/formats/volume.h"

namespace ssc {

namespace engine {
struct CompiledModel;
struct WorkspaceState;
}  // namespace engine

// dense: every voxel of every layer is computed.
// frustum: only the voxels needed for the evaluated region (RunOptions::region)
//   are computed; outputs inside the region equal dense up to float rounding.
enum class Policy { dense, frustum };
Policy parse_policy(const std::string& name);  // "dense" | "frustum", else ssc::Error
const char* policy_name(Policy p);

// fp32: every multiply in float32 (the default; outputs equal across thread
//   counts and instruction sets up to float rounding, bitwise across threads).
// bf16: convolutions between full grids whose input has 16, 32 or 64 channels
//   (the 3x3x3 bulk of every model) round their inputs and weights to
//   bfloat16 and accumulate the products in float32 (AVX512_BF16's
//   VDPBF16PS); every other op stays float32. Outputs are still bitwise the
//   same whatever the thread count, but differ from fp32 (docs/performance.md
//   measures by how much). Needs a CPU with AVX512_BF16: run() throws
//   ssc::Error elsewhere (or under SSC_ISA=avx2|portable).
enum class Precision { fp32, bf16 };
Precision parse_precision(const std::string& name);  // "fp32" | "bf16", else ssc::Error
const char* precision_name(Precision p);
bool bf16_supported();  // this CPU (and SSC_ISA) allow Precision::bf16

struct ModelInfo {
  std::string arch;                  // e.g. "sscnet"; informational
  GridDims input_grid{};             // when set, run() insists on it
  std::optional<Taxonomy> taxonomy;  // needed to refine with coarse ranks
  // How the input F-TSDF is made (from the .sscm metadata; used by `ssc infer`).
  float input_voxel_size = 0.02f;
  int truncation_voxels = 12;
  TsdfVariant tsdf_variant = TsdfVariant::sscnet;
  GridDims output_grid{};  // informational; the true grid comes from shape inference
};

// Per-layer profile of one run: set RunOptions::profile to a RunProfile and
// run() fills it (it is cleared first). Off (nullptr) costs nothing: no clock
// is read. Results are the same with profiling on and off.
struct LayerProfile {
  std::string name;  // node name; a conv that absorbed a relu/add keeps the conv's name
  std::string op;    // conv3d, deconv3d, maxpool3d, affine, relu, add, concat, softmax, input;
                     // fused parts appended: "conv3d+residual+relu"
  int cin = 0, cout = 0, kernel_volume = 0;  // kernel_volume: taps (k^3) of conv/deconv/pool, else 0
  int64_t rows_active = 0;  // output voxels computed
  int64_t rows_dense = 0;   // voxels of the output grid
  // Seconds. build + move + arith = wall_s, the layer's time in the run: it
  // is split in proportion to the thread time spent in each part.
  double build_s = 0;  // neighbour-table rows computed on the fly (maps between full grids store none)
  double move_s = 0;   // data movement: input gather, copies, concat, pooling, elementwise ops
  double arith_s = 0;  // the conv kernels (including their own panel fills)
  double wall_s = 0;
  double cpu_s = 0;    // process CPU time over the same span (all threads)
  double map_build_s = 0;  // building this layer's kernel map with the plan (0 when the plan
                           // was reused or another layer built the same map); not in wall_s
  // 2 x multiply-adds. executed: present taps only (an output row times the
  // taps that name an input row; padding and inactive inputs are not work);
  // dense: the layer on full grids, zero padding counted (ssc::model_cost's count).
  int64_t flops_executed = 0;
  int64_t flops_dense = 0;
  // The conv ran as Winograd F(2x2x2, 3x3x3) (3x3x3, stride 1, float32,
  // AVX-512): its kernel issues 64 multiply-adds per tile of 2x2x2 outputs
  // instead of 216, so flops_fma, the FLOPs the FMA units executed, is 8/27
  // of flops_executed (tiles cut by a run's end or a group without all its
  // lines cost more; not counted).
  bool winograd = false;
  int64_t flops_fma = 0;  // = flops_executed for every other layer
};

struct RunProfile {
  std::vector<LayerProfile> layers;  // every executed op in order, graph inputs first
  bool plan_built = false;           // this run built a new execution plan
  double plan_s = 0;         // building it (0 when reused), of which:
  double plan_masks_s = 0;   //   frustum: the voxels each layer must compute
  double plan_sets_s = 0;    //   coordinate sets of the active voxels
  double plan_maps_s = 0;    //   kernel maps (also in the layers' build_s)
  double plan_arena_s = 0;   //   lifetimes and arena layout
  double far_field_s = 0;    // this input's far field (RunOptions::skip_far_field): phases, constants, runs
  double outputs_s = 0;      // dense outputs and the refinement
  double total_s = 0;        // the whole run() call
  int64_t flops_executed() const;
  int64_t flops_dense() const;
};

struct RunOptions {
  Policy policy = Policy::dense;
  // frustum: a mask at the output grid (non-zero = evaluated). Required for frustum.
  const LabelVolume* region = nullptr;
  // Coarse ranks used by the refinement (paper eqs. 5-7); nullopt = every rank
  // the model predicts; empty = plain argmax of the fine logits.
  std::optional<std::vector<int>> ranks;
  bool labels = true;  // compute Workspace::labels()
  int threads = 0;     // OpenMP threads for this call; 0 = the OpenMP default
  Precision precision = Precision::fp32;
  // fp32 3x3x3 stride-1 convolutions with more than 16 output channels (or 16
  // over up to 64 inputs) run as Winograd F(2x2x2, 3x3x3) on AVX-512 (27/8
  // fewer multiply-adds; outputs
  // within float rounding of the direct sum, each output still a function of
  // its own taps only, the same bits for any thread count, policy or far
  // field). false runs them direct (for comparison; the table path's bits).
  bool winograd = true;
  // Voxels whose value the F-TSDF's exact far field (+0.001 / -0.001) fixes
  // are not computed but written as the constant that computing them gives
  // (bitwise: the same kernel on constant rows). Outputs are identical either
  // way; false computes everything (for comparison). Input grids under 2^18
  // voxels (the Real-Time models' 60x36x60) compute everything regardless:
  // the analysis costs more than it saves there.
  bool skip_far_field = true;
  // Values of 16 MiB or more that only the next op reads are not stored
  // whole but computed in chunks of planes into a small slab just before the
  // op's chunk that reads them: an affine (a batch norm that cannot fold) or
  // ReLU before a same-size 3x3x3 conv (EdgeNet-D's 240-grid pre-activation,
  // 253 MB), and a residual block (a 3x3x3 conv with a 1x1 conv as its
  // residual) that a 2x2x2 max pool reads (SSCNet's conv2_2 and
  // reduction2_1 at 120x72x120, 127 MB each). The same bits either way;
  // false stores them (for comparison).
  bool stream_slabs = true;
  RunProfile* profile = nullptr;  // non-null: per-layer timings and FLOPs of this run
};

// Dense output of one role: shape [channels, z, y, x], float32, C order.
struct OutputView {
  std::vector<int64_t> shape;
  std::span<const float> values;
};

class Workspace;

class Model {
 public:
  // Validates the graph (ops, attrs, inputs, channel counts) and the weights
  // (present, right shapes, finite), packs the weights. Errors are ssc::Error.
  static Model compile(const GraphDef& graph, const WeightMap& weights, ModelInfo info = {});
  // Reads and validates a .sscm file (see ssc/formats/sscm.h) and compiles it;
  // errors name the file.
  static Model load(const std::string& path);

  const ModelInfo& info() const;
  int input_channels() const;
  std::vector<std::string> output_roles() const;  // e.g. {"fine", "rank1", ...}
  std::vector<int> ranks() const;                 // coarse ranks the model predicts
  // Output grid for a given input grid (shape inference only).
  GridDims output_grid(GridDims input_grid) const;

  // One forward pass. input: float32 of shape [C, z, y, x] (or [1, C, z, y, x],
  // or [z, y, x] when C = 1), C order. Results stay in `ws` until its next run.
  void run(std::span<const float> input, const std::vector<int64_t>& shape, Workspace& ws,
           const RunOptions& options = {}) const;

 private:
  std::shared_ptr<const engine::CompiledModel> impl_;
};

class Workspace {
 public:
  Workspace();
  ~Workspace();
  Workspace(Workspace&&) noexcept;
  Workspace& operator=(Workspace&&) noexcept;
  Workspace(const Workspace&) = delete;
  Workspace& operator=(const Workspace&) = delete;

  // The last run's outputs. Unknown role: ssc::Error. In frustum runs, values
  // outside the region are 0.
  OutputView output(const std::string& role) const;
  // Refined labels at the output grid; 255 outside the region (frustum).
  const LabelVolume& labels() const;
  // Bytes held (arena + scratch + slab + outputs), for diagnostics.
  size_t bytes() const;
  // How many times a new execution plan was built (same shape/policy/region reuses it).
  int plans_built() const;

 private:
  friend class Model;
  std::unique_ptr<engine::WorkspaceState> state_;
};

}  // namespace ssc
