// One training step (train_step.h).
#include "train_step.h"

#include "dist.h"
#include "ssc/formats/error.h"

namespace ssc::train {

std::vector<LossTerm> loss_terms(const std::vector<std::string>& roles, const std::array<double, 4>& w) {
  std::vector<LossTerm> t;
  for (const auto& r : roles) {
    if (r == "fine") t.push_back({r, 4, w[3]});
    else if (r == "rank1" || r == "rank2" || r == "rank3") t.push_back({r, r[4] - '0', w[size_t(r[4] - '1')]});
    else if (r == "occupancy") t.push_back({r, 1, w[0]});
  }
  return t;
}

namespace {

// The sum of the loss weights weighted_cross_entropy normalises by: labels
// 255 or beyond the classes count nothing.
double weight_sum(const uint8_t* labels, const float* weights, size_t count, int classes) {
  double s = 0;
  for (size_t e = 0; e < count; ++e)
    if (labels[e] != 255 && labels[e] < classes) s += double(weights[e]);
  return s;
}

}  // namespace

StepResult train_step(TrainGraph<float>& graph, ParamTable<float>& params, Sgd* sgd, const float* input, int n,
                      const uint8_t* labels12, const float* weights, const std::vector<LossTerm>& terms, double lr,
                      int threads, ParamTable<float>& grads, const Taxonomy& taxonomy, const dist::Comm* comm) {
  const bool distributed = comm && comm->distributed();
  graph.set_threads(threads);
  graph.set_comm(distributed ? comm : nullptr);
  graph.forward(input, n, params, BnMode::train, true);
  StepResult res;
  std::vector<Batch<float>> d(terms.size());
  std::map<std::string, const Batch<float>*> dp;
  std::vector<std::vector<uint8_t>> cast(terms.size());
  for (size_t i = 0; i < terms.size(); ++i) {
    const auto& out = graph.output(terms[i].role);
    const size_t count = size_t(out.n) * size_t(out.rows);
    cast[i].resize(count);
    for (size_t e = 0; e < count; ++e) cast[i][e] = taxonomy.cast(labels12[e], terms[i].rank);
  }
  // Data parallel: every loss is normalised by its global sum of weights, so
  // this process's part is scaled by local / global sum.
  std::vector<double> local_w(terms.size(), 1.0), global_w(terms.size(), 1.0);
  if (distributed) {
    for (size_t i = 0; i < terms.size(); ++i)
      local_w[i] = weight_sum(cast[i].data(), weights, cast[i].size(), graph.channels_of(terms[i].role));
    global_w = local_w;
    comm->allreduce_sum(global_w.data(), global_w.size());
  }
  std::vector<double> part(terms.size(), 0.0);
  for (size_t i = 0; i < terms.size(); ++i) {
    const auto& out = graph.output(terms[i].role);
    const double share = distributed ? (global_w[i] > 0 ? local_w[i] / global_w[i] : 0.0) : 1.0;
    part[i] = weighted_cross_entropy(out, cast[i].data(), weights, terms[i].weight * share, d[i], threads);
    dp[terms[i].role] = &d[i];
  }
  if (distributed) {
    // weighted_cross_entropy returned the local mean; the global mean is the
    // sum of local_sum / global weight.
    for (size_t i = 0; i < terms.size(); ++i) part[i] = global_w[i] > 0 ? part[i] * local_w[i] / global_w[i] : 0.0;
    comm->allreduce_sum(part.data(), part.size());
  }
  for (size_t i = 0; i < terms.size(); ++i) {
    res.per_term.push_back(part[i]);
    res.loss += terms[i].weight * part[i];
  }
  graph.backward(dp, params, grads);
  if (distributed) {
    // One all-reduce of every trainable gradient (running statistics have none).
    size_t total = 0;
    for (size_t i = 0; i < grads.size(); ++i)
      if (grads.trainable(i)) total += grads.values[i].size();
    std::vector<float> flat(total);
    size_t off = 0;
    for (size_t i = 0; i < grads.size(); ++i)
      if (grads.trainable(i)) {
        std::copy(grads.values[i].begin(), grads.values[i].end(), flat.begin() + ptrdiff_t(off));
        off += grads.values[i].size();
      }
    comm->allreduce_sum(flat.data(), flat.size());
    off = 0;
    for (size_t i = 0; i < grads.size(); ++i)
      if (grads.trainable(i)) {
        std::copy(flat.begin() + ptrdiff_t(off), flat.begin() + ptrdiff_t(off + grads.values[i].size()),
                  grads.values[i].begin());
        off += grads.values[i].size();
      }
  }
  if (sgd) sgd->step(params, grads, lr, threads);
  return res;
}

}  // namespace ssc::train
