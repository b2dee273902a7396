// SGD, learning-rate policies, initialisation (optim.h).
#include "optim.h"

#include <omp.h>

#include <algorithm>
#include <cmath>

#include "ssc/formats/error.h"

namespace ssc::train {

double SplitMix::normal() {
  // Box-Muller; u1 in (0, 1] so the log is finite.
  const double u1 = 1.0 - uniform(), u2 = uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

uint64_t derive_seed(uint64_t seed, uint64_t a, uint64_t b) {
  SplitMix m(seed ^ 0x5eed5eed5eed5eedull);
  uint64_t s = m.next() ^ (a * 0xd1b54a32d192ed03ull);
  SplitMix m2(s);
  s = m2.next() ^ (b * 0x8cb92ba72f3d8dd7ull);
  SplitMix m3(s);
  return m3.next();
}

LrPolicy parse_lr_policy(const std::string& name) {
  if (name == "onecycle") return LrPolicy::onecycle;
  if (name == "poly") return LrPolicy::poly;
  if (name == "constant") return LrPolicy::constant;
  throw Error("--lr-policy: unknown policy '" + name + "' (onecycle, poly, constant)");
}

const char* lr_policy_name(LrPolicy p) {
  switch (p) {
    case LrPolicy::onecycle: return "onecycle";
    case LrPolicy::poly: return "poly";
    case LrPolicy::constant: return "constant";
  }
  return "?";
}

double Schedule::lr_at(int64_t step) const {
  const double total = double(std::max<int64_t>(total_steps, 1));
  switch (policy) {
    case LrPolicy::constant:
      return lr;
    case LrPolicy::poly: {
      const double f = std::max(0.0, 1.0 - double(step) / total);
      return lr * std::pow(f, power);
    }
    case LrPolicy::onecycle: {
      const double initial = lr / div_factor, min_lr = initial / final_div_factor;
      const double end1 = pct_start * total - 1.0, end2 = total - 1.0;
      auto anneal = [](double start, double end, double pct) {
        return end + (start - end) / 2.0 * (std::cos(M_PI * pct) + 1.0);
      };
      const double s = double(step);
      // PyTorch: phase 1 while step <= end1, else phase 2 (the last phase).
      if (s <= end1) return anneal(initial, lr, (s - 0.0) / (end1 - 0.0));
      return anneal(lr, min_lr, (s - end1) / (end2 - end1));
    }
  }
  return lr;
}

Sgd::Sgd(const ParamTable<float>& params, SgdOptions o) : o_(o) {
  buf_.resize(params.size());
  for (size_t i = 0; i < params.size(); ++i)
    if (params.trainable(i)) buf_[i].assign(params.values[i].size(), 0.f);
}

void Sgd::step(ParamTable<float>& params, const ParamTable<float>& grads, double lr, int threads) {
  if (buf_.size() != params.size() || grads.size() != params.size())
    throw Error("trainer: optimiser state does not match the parameters");
  const float m = float(o_.momentum), wd = float(o_.weight_decay), a = float(lr);
  const bool first = !started_;
  for (size_t i = 0; i < params.size(); ++i) {
    if (!params.trainable(i)) continue;
    float* w = params.values[i].data();
    const float* g = grads.values[i].data();
    float* b = buf_[i].data();
    const int64_t n = int64_t(params.values[i].size());
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && n > 65536)
    for (int64_t e = 0; e < n; ++e) {
      const float d = g[e] + wd * w[e];
      const float nb = first ? d : m * b[e] + d;
      b[e] = nb;
      w[e] = w[e] - a * nb;
    }
  }
  started_ = true;
}

namespace {

int64_t numel(const std::vector<int64_t>& s) {
  int64_t n = 1;
  for (int64_t d : s) n *= d;
  return n;
}

}  // namespace

ParamTable<float> init_params(const std::string& arch, const GraphDef& graph, uint64_t seed) {
  ParamTable<float> p = ParamTable<float>::zeros_like(graph);
  const bool sscnet = arch == "sscnet" || arch == "cgs-sscnet";
  // op of the node owning each parameter
  std::map<std::string, std::string> op_of;
  for (const auto& n : graph.nodes)
    for (const auto& name : n.params) op_of[name] = n.op;
  for (size_t i = 0; i < p.size(); ++i) {
    const std::string& name = p.names[i];
    const auto& shape = p.shapes[i];
    auto& v = p.values[i];
    SplitMix rng(derive_seed(seed, i, 0x1417));
    const auto dot = name.rfind('.');
    const std::string node = name.substr(0, dot), suffix = name.substr(dot + 1);
    const std::string op = op_of.count(name) ? op_of[name] : "";
    if (op == "batchnorm") {
      std::fill(v.begin(), v.end(), (suffix == "weight" || suffix == "running_var") ? 1.f : 0.f);
      continue;
    }
    if (op == "affine") {
      std::fill(v.begin(), v.end(), suffix == "scale" ? 1.f : 0.f);
      continue;
    }
    // conv3d / deconv3d
    const std::string wname = node + ".weight";
    const int wi = p.find(wname);
    if (wi < 0) throw Error("trainer: cannot initialise '" + name + "'");
    const auto& ws = p.shapes[size_t(wi)];
    const int64_t K = ws.size() == 5 ? ws[2] * ws[3] * ws[4] : 1;
    const int64_t fan_in = (op == "deconv3d" ? ws[1] : ws[1]) * K;  // PyTorch: weight.size(1) * receptive field
    const bool caffe = sscnet && !node.starts_with("cgs.");
    if (caffe) {
      if (suffix == "bias") {
        std::fill(v.begin(), v.end(), 0.f);
      } else if (node == "conv4_1" || node == "conv4_2" || node == "fc12") {
        const double std = node == "conv4_1" ? 0.1 : 0.01;
        for (auto& x : v) x = float(std * rng.normal());
      } else {
        // Caffe's XavierFiller: fan_in = count / num = cin * K.
        const double scale = std::sqrt(3.0 / double(numel(shape) / shape[0]));
        for (auto& x : v) x = float(rng.uniform(-scale, scale));
      }
    } else {
      const double bound = 1.0 / std::sqrt(double(fan_in));
      for (auto& x : v) x = float(rng.uniform(-bound, bound));
    }
  }
  return p;
}

}  // namespace ssc::train
