// One training step: forward (batch norm in training mode), the weighted
// cross-entropy of every predicted rank (paper eqs. 3-4) on the same voxels,
// backward, SGD update. Shared by ssc train and the tests.
#pragma once
#include <array>
#include <string>
#include <vector>

#include "autograd.h"
#include "optim.h"
#include "ssc/formats/taxonomy.h"

namespace ssc::train {

struct LossTerm {
  std::string role;  // graph output: "fine", "rank1".., "occupancy"
  int rank = 4;      // labels are cast to this rank
  double weight = 1;
};

// fine -> rank 4 (delta), rank<K> -> K (alpha, beta, gamma), and base
// Real-Time's "occupancy" -> rank 1 (alpha).
std::vector<LossTerm> loss_terms(const std::vector<std::string>& roles, const std::array<double, 4>& rank_weights);

struct StepResult {
  double loss = 0;                // sum of weight * term loss
  std::vector<double> per_term;   // unweighted, in loss_terms order
};

// labels12: [n][output rows] fine ids (255 ignored); weights: [n][output rows].
// Computes the loss and gradients only (no update) when sgd is null.
//
// Data parallel (comm with more than one process): the n samples are this
// process's part of the global batch. Batch norm is synchronised, each loss is
// normalised by the global sum of weights, the returned losses are those of
// the global batch and `grads` holds the gradient summed over the processes
// (identical on every process), so the step equals the single-process step on
// the concatenated batch up to floating-point summation order.
StepResult train_step(TrainGraph<float>& graph, ParamTable<float>& params, Sgd* sgd, const float* input, int n,
                      const uint8_t* labels12, const float* weights, const std::vector<LossTerm>& terms, double lr,
                      int threads, ParamTable<float>& grads, const Taxonomy& taxonomy = Taxonomy::default_taxonomy(),
                      const dist::Comm* comm = nullptr);

}  // namespace ssc::train
