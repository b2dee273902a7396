// ssc::train_model: the paper's training recipe on the CPU (docs/training.md).
//
//   ssc::TrainOptions o;
//   o.arch = "cgs-realtime"; o.data_dir = "synth/train"; o.epochs = 10; o.batch = 2;
//   o.out = "model.sscm"; o.checkpoint_dir = "ckpt";
//   ssc::TrainResult r = ssc::train_model(o);
//
// Dense training at the model's grid; weighted softmax cross-entropy per rank
// (paper eqs. 3-4) on SSCNet's balanced voxels; SGD with momentum and weight
// decay; OneCycle or polynomial learning rate; checkpoints written atomically
// from which --resume continues bit-identically; a frozen .sscm at the end.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace ssc {

struct TrainOptions {
  std::string arch;                       // one of ssc::model_architectures()
  std::vector<int> ranks = {1, 2, 3};     // CGS ranks (cgs-* only)
  std::string data_dir, val_dir;          // SSCNet .bin/.png pairs; val optional
  int64_t epochs = 1;
  int64_t batch = 1;
  double lr = 0.01;                       // max lr (onecycle) or base lr (poly, constant)
  std::string lr_policy = "onecycle";     // onecycle | poly | constant
  double momentum = 0.9, weight_decay = 5e-4;
  // alpha, beta, gamma, delta of eq. 4: weights of the rank-1, 2, 3 and fine
  // (rank-4) losses. Base Real-Time's occupancy head is trained with the rank-1
  // labels and weight alpha.
  std::array<double, 4> rank_weights = {1, 1, 1, 1};
  double empty_ratio = 2.0;               // empty-occluded voxels sampled per occupied voxel
  std::string out;                        // frozen .sscm
  std::string checkpoint_dir;             // checkpoint.bin and train.csv
  int64_t checkpoint_every = 0;           // steps; 0 = at the end of every epoch only
  bool resume = false;
  int threads = 0;                        // 0 = all cores; results do not depend on it
  uint64_t seed = 0;
  int64_t val_every = 1;                  // epochs between validations (0 = never)
  bool progress = true;                   // progress bar on stderr (when it is a terminal)
  // Stop (after checkpointing) once this many steps of the run are done, as if
  // interrupted; 0 = run to the end. For tests and for sliced runs.
  int64_t stop_after = 0;
};

struct TrainResult {
  int64_t steps_done = 0, total_steps = 0;
  double last_loss = 0;
  bool finished = false;                  // reached the last step (and wrote `out`)
  std::vector<std::string> skipped;       // scenes skipped, with reasons
  double last_val_miou = -1;              // -1 when never validated
  // Data-parallel runs (mpirun -np K ssc train): this process's rank and K.
  // Rank 0 alone writes the checkpoints, the log and `out`.
  int rank = 0, processes = 1;
};

// Under an MPI launcher (builds with SSC_WITH_MPI) every process calls this
// with the same options: data parallel with synchronised batch norm, the
// result equals one process with the same global batch (docs/training.md).
// An error on any process ends all of them (MPI_Abort after its message).
TrainResult train_model(const TrainOptions& options);

// Draws the learning curves of a train.csv (as written by train_model) to an
// RGB PNG: loss per rank against step, learning rate, validation mIoU.
void plot_training_log(const std::string& csv_path, const std::string& png_path, int width = 960, int height = 640);

}  // namespace ssc
