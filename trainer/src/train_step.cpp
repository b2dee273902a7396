// One training step (train_step.h).
#include "train_step.h"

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

StepResult train_step(TrainGraph<float>& graph, ParamTable<float>& params, Sgd* sgd, const float* input, int n,
                      const uint8_t* labels12, const float* weights, const std::vector<LossTerm>& terms, double lr,
                      int threads, ParamTable<float>& grads, const Taxonomy& taxonomy) {
  graph.set_threads(threads);
  graph.forward(input, n, params, BnMode::train, true);
  StepResult res;
  std::vector<Batch<float>> d(terms.size());
  std::map<std::string, const Batch<float>*> dp;
  std::vector<uint8_t> cast;
  for (size_t i = 0; i < terms.size(); ++i) {
    const auto& out = graph.output(terms[i].role);
    const size_t count = size_t(out.n) * size_t(out.rows);
    cast.resize(count);
    for (size_t e = 0; e < count; ++e) cast[e] = taxonomy.cast(labels12[e], terms[i].rank);
    const double l = weighted_cross_entropy(out, cast.data(), weights, terms[i].weight, d[i], threads);
    res.per_term.push_back(l);
    res.loss += terms[i].weight * l;
    dp[terms[i].role] = &d[i];
  }
  graph.backward(dp, params, grads);
  if (sgd) sgd->step(params, grads, lr, threads);
  return res;
}

}  // namespace ssc::train
