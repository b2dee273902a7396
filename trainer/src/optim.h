// SGD with momentum and weight decay (PyTorch semantics), the learning-rate
// policies (OneCycle as PyTorch's OneCycleLR, Caffe's polynomial), parameter
// initialisation, and the trainer's own random generator.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "autograd.h"

namespace ssc::train {

// splitmix64: one 64-bit word of state (trivially checkpointed), fixed output
// on every platform and standard library.
class SplitMix {
 public:
  explicit SplitMix(uint64_t seed = 0) : s_(seed) {}
  uint64_t next() {
    uint64_t z = (s_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  double uniform() { return double(next() >> 11) * 0x1.0p-53; }  // [0, 1)
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  uint64_t below(uint64_t n) { return n ? next() % n : 0; }     // [0, n), bias < n / 2^64
  double normal();                                               // Box-Muller, one value per call
  uint64_t state() const { return s_; }
  void set_state(uint64_t s) { s_ = s; }

 private:
  uint64_t s_;
};

// A stream derived from (seed, a, b): independent of how many numbers others drew.
uint64_t derive_seed(uint64_t seed, uint64_t a, uint64_t b = 0);

enum class LrPolicy { onecycle, poly, constant };
LrPolicy parse_lr_policy(const std::string& name);  // "onecycle" | "poly" | "constant", else ssc::Error
const char* lr_policy_name(LrPolicy p);

struct Schedule {
  LrPolicy policy = LrPolicy::onecycle;
  double lr = 0.01;           // base lr (poly, constant) or max_lr (onecycle)
  int64_t total_steps = 1;
  // OneCycleLR defaults.
  double pct_start = 0.3, div_factor = 25.0, final_div_factor = 1e4;
  double power = 0.9;         // poly
  // Learning rate used by optimiser step `step` (0-based), exactly as
  // torch.optim.lr_scheduler.OneCycleLR(anneal_strategy="cos",
  // three_phase=False, cycle_momentum=False) gives for its step-th step, and
  // Caffe's "poly": lr * (1 - step / total)^power.
  double lr_at(int64_t step) const;
};

struct SgdOptions {
  double momentum = 0.9, weight_decay = 5e-4;
};

// PyTorch torch.optim.SGD (dampening 0, no Nesterov):
//   d = g + wd * w;  buf = m * buf + d (buf = d on the first step);  w -= lr * buf
// on every trainable tensor (running statistics are left alone).
class Sgd {
 public:
  Sgd() = default;
  Sgd(const ParamTable<float>& params, SgdOptions o);
  void step(ParamTable<float>& params, const ParamTable<float>& grads, double lr, int threads);
  std::vector<std::vector<float>>& buffers() { return buf_; }
  const std::vector<std::vector<float>>& buffers() const { return buf_; }
  bool& started() { return started_; }
  const SgdOptions& options() const { return o_; }

 private:
  SgdOptions o_;
  std::vector<std::vector<float>> buf_;
  bool started_ = false;
};

// Initial parameters of an architecture:
//  * sscnet / cgs-sscnet: SSCNet's prototxt: Xavier (Caffe's, uniform
//    +-sqrt(3 / fan_in)) for every conv, Gaussian std 0.1 for conv4_1, 0.01 for
//    conv4_2 and fc12, biases 0 (the CGS module and its inputs: Kaiming as below);
//  * everything else: PyTorch's module defaults (Conv3d/ConvTranspose3d weights
//    and biases uniform +-1/sqrt(fan_in), i.e. kaiming_uniform(a = sqrt(5)));
//  * batch norm: weight 1, bias 0, running mean 0, running var 1.
// Deterministic in `seed`: tensor i draws from derive_seed(seed, i).
ParamTable<float> init_params(const std::string& arch, const GraphDef& graph, uint64_t seed);

}  // namespace ssc::train
