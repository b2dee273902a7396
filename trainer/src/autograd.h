// The training graph executor: runs a trainable ssc::GraphDef densely (every
// voxel of every layer active) on a batch, keeps what backward needs, and
// back-propagates output gradients to parameter gradients. Batch norm runs in
// training mode (batch statistics, running statistics updated as PyTorch with
// momentum 0.1 and the unbiased variance) or in evaluation mode.
#pragma once
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "backward_ops.h"
#include "ssc/formats/graph.h"
#include "ssc/formats/volume.h"

namespace ssc::train {

namespace dist {
class Comm;
}

// Every tensor of GraphDef::params, in that order, with its values.
template <class T>
struct ParamTable {
  std::vector<std::string> names;
  std::vector<std::vector<int64_t>> shapes;
  std::vector<std::vector<T>> values;
  std::map<std::string, int> index;

  static ParamTable zeros_like(const GraphDef& graph);
  int find(const std::string& name) const;  // -1 if absent
  int at(const std::string& name) const;    // ssc::Error if absent
  // Running statistics are buffers, not parameters: no gradient, no decay.
  bool trainable(size_t i) const;
  size_t size() const { return names.size(); }
  WeightMap to_weights() const;
  static ParamTable from_weights(const GraphDef& graph, const WeightMap& w);  // ssc::Error on missing/shape
};

enum class BnMode { train, eval };

template <class T>
class TrainGraph {
 public:
  // Validates the graph's ops and attrs; shapes for input_grid.
  TrainGraph(const GraphDef& graph, GridDims input_grid);
  ~TrainGraph();
  TrainGraph(const TrainGraph&) = delete;
  TrainGraph& operator=(const TrainGraph&) = delete;

  void set_threads(int threads) { threads_ = threads < 1 ? 1 : threads; }
  // Data-parallel training: the batch given to forward is this process's part
  // of a global batch split over `comm`; batch norm in training mode then uses
  // the statistics of the whole global batch (synchronised batch norm), and its
  // weight/bias gradients are this process's share (sum them over the
  // processes with the other gradients). Null or one process: plain batch norm.
  void set_comm(const dist::Comm* comm) { comm_ = comm; }
  GridDims input_grid() const;
  GridDims grid_of(const std::string& role) const;  // grid of an output role
  int channels_of(const std::string& role) const;
  std::vector<std::string> output_roles() const;

  // input: n samples of the 1-channel input grid, [n][z][y][x].
  // BnMode::train with update_running = true updates the running statistics in p.
  void forward(const T* input, int n, ParamTable<T>& p, BnMode mode, bool update_running = true);
  // Output of a role after forward: [n][rows][channels].
  const Batch<T>& output(const std::string& role) const;
  // Back-propagates d loss / d output for the given roles (others: zero) and
  // writes every parameter gradient into `grads` (zeros where a parameter gets
  // none). Frees the activations as it goes: forward again before the next call.
  void backward(const std::map<std::string, const Batch<T>*>& doutputs, const ParamTable<T>& p,
                ParamTable<T>& grads);

 private:
  struct Impl;
  std::function<void(double*, size_t)> reducer() const;
  std::unique_ptr<Impl> impl_;
  int threads_ = 1;
  const dist::Comm* comm_ = nullptr;
};

// Trainer version string written into checkpoints and .sscm provenance.
inline constexpr const char* kTrainerVersion = "ssc train 0.1.0";

}  // namespace ssc::train
