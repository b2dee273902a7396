// Whole training steps of all six architectures against PyTorch
// (tools/pytorch/ssc_models.py twins), the frozen model against the trainer's
// own forward pass, and a tiny training run whose loss falls.
//
// SSCNet and EdgeNet-D (and their CGS variants) run on a 32x16x32 input instead
// of 240x144x240: their graphs are fully convolutional, so any input whose sides
// divide by 4 (SSCNet: stride-2 conv1_1, pool2) or 16 (EdgeNet-D: four 2x2x2
// pools, two 2x2x2 deconvolutions back up) is valid. 32x16x32 gives an 8x4x8
// output grid (EdgeNet-D's innermost level is 2x1x2) and keeps the PyTorch side
// within seconds. A 48x32x48 CGS-SSCNet case (12x8x12 output) is opt-in
// (SSC_TEST_SLOW=1).
#include <doctest/doctest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>

#include "autograd.h"
#include "optim.h"
#include "ssc/engine.h"
#include "ssc/formats/npy.h"
#include "ssc/models.h"
#include "test_support.h"
#include "train_step.h"

using namespace ssc;
using namespace ssc::train;

namespace {

NpyArray f32(std::vector<int64_t> shape, const std::vector<float>& v) {
  NpyArray a;
  a.dtype = DType::f32;
  a.shape = std::move(shape);
  a.bytes.resize(v.size() * 4);
  std::memcpy(a.bytes.data(), v.data(), a.bytes.size());
  return a;
}

std::vector<float> as_floats(const NpyArray& a) {
  REQUIRE(a.dtype == DType::f32);
  std::vector<float> v(a.bytes.size() / 4);
  std::memcpy(v.data(), a.bytes.data(), a.bytes.size());
  return v;
}

std::vector<double> as_doubles(const NpyArray& a) {
  REQUIRE(a.dtype == DType::f64);
  std::vector<double> v(a.bytes.size() / 8);
  std::memcpy(v.data(), a.bytes.data(), a.bytes.size());
  return v;
}


// Synthetic batch: inputs in [-1, 1], labels from a few planes so they are
// learnable, weights 0/1/2 with some 255s.
struct Data {
  std::vector<float> input, weights;
  std::vector<uint8_t> labels;
};

Data make_data(GridDims in, GridDims out, int n, uint64_t seed) {
  Data d;
  SplitMix rng(seed);
  d.input.resize(size_t(n * in.count()));
  for (auto& v : d.input) v = float(rng.uniform(-1, 1));
  d.labels.resize(size_t(n * out.count()));
  d.weights.resize(d.labels.size());
  for (int s = 0; s < n; ++s)
    for (int z = 0; z < out.z; ++z)
      for (int y = 0; y < out.y; ++y)
        for (int x = 0; x < out.x; ++x) {
          const size_t e = size_t(s * out.count() + out.index(x, y, z));
          d.labels[e] = uint8_t((x + 2 * y + 3 * z + s) % 12);
          if (e % 17 == 5) d.labels[e] = 255;
          d.weights[e] = float(rng.below(3));
        }
  return d;
}

// Two SGD steps on a batch of 2 from the same weights, input, labels and
// sampled-voxel weights in ssc and in PyTorch: the same loss at every step and
// the same weights (and batch-norm running statistics) after the last one.
void whole_step_against_pytorch(const std::string& arch, const std::vector<int>& ranks, GridDims grid) {
  if (!ssc::test::have_torch()) {
    if (const char* ci = std::getenv("CI"); ci && std::string(ci) == "true") FAIL("torch is missing under CI");
    ssc::test::skip("/usr/bin/python3 cannot import torch");
    return;
  }
  ModelOptions mo;
  mo.cgs_ranks = ranks;
  const ModelSpec spec = build_model(arch, mo);
  const int n = 2, steps = 2;
  const double lr = 0.05, mom = 0.9, wd = 5e-4;
  const std::array<double, 4> rw = {0.5, 1.0, 0.75, 1.0};
  TrainGraph<float> g(spec.graph, grid);
  auto p = init_params(arch, spec.graph, 7);
  const GridDims out = g.grid_of("fine");
  for (const auto& role : g.output_roles()) REQUIRE(g.grid_of(role) == out);
  const Data d = make_data(grid, out, n, 3);
  const std::string dir = ssc::test::temp_dir("train_step_" + arch);
  {
    std::ofstream names(dir + "/names.txt");
    for (size_t i = 0; i < p.size(); ++i) {
      names << p.names[i] << "\n";
      std::vector<int64_t> shape = p.shapes[i];
      write_npy(dir + "/p" + std::to_string(i) + ".npy", f32(shape, p.values[i]));
    }
    write_npy(dir + "/input.npy", f32({n, 1, grid.z, grid.y, grid.x}, d.input));
    write_npy(dir + "/weights.npy", f32({n, out.z, out.y, out.x}, d.weights));
    NpyArray lab;
    lab.dtype = DType::u8;
    lab.shape = {n, out.z, out.y, out.x};
    lab.bytes = d.labels;
    write_npy(dir + "/labels.npy", lab);
    std::ofstream cfg(dir + "/config.txt");
    cfg << "arch " << arch << "\nfloat64 1\nperturbed 1\nranks ";
    for (size_t i = 0; i < ranks.size(); ++i) cfg << (i ? "," : "") << ranks[i];
    cfg << "\nlr " << lr << "\nmomentum " << mom << "\nwd " << wd << "\nsteps " << steps << "\nrank_weights " << rw[0]
        << "," << rw[1] << "," << rw[2] << "," << rw[3] << "\ncast ";
    const Taxonomy& tx = Taxonomy::default_taxonomy();
    for (int r = 0; r <= 4; ++r) {
      for (int v = 0; v < 256; ++v) cfg << (v ? "," : "") << int(r == 0 ? v : tx.cast(uint8_t(v), r));
      cfg << (r < 4 ? ";" : "\n");
    }
  }
  const auto py = ssc::test::run_shell(std::string(SSC_TEST_PYTHON) + " " + ssc::test::source_dir() +
                                      "/tests/trainer/train_step_torch.py " + dir + " 2>&1");
  const std::string py_log = py.out + py.err;
  REQUIRE_MESSAGE(py.exit_code == 0, py_log);

  const auto before = p.values;
  Sgd sgd(p, {mom, wd});
  ParamTable<float> grads;
  const auto terms = loss_terms(g.output_roles(), rw);
  for (int k = 0; k < steps; ++k) {
    const StepResult s = train_step(g, p, &sgd, d.input.data(), n, d.labels.data(), d.weights.data(), terms, lr, 2, grads);
    std::ifstream lf(dir + "/loss" + std::to_string(k) + ".txt");
    double torch_loss = 0;
    lf >> torch_loss;
    INFO("step " << k);
    CHECK(s.loss == doctest::Approx(torch_loss).epsilon(2e-5));
  }
  // "Within float tolerance": ssc's float32 result against PyTorch's, with a
  // tolerance of 0.2% of the update size plus 4 times how far PyTorch's own
  // float32 result is from what it computes (a) in float64 and (b) on the
  // input multiplied by (1 + 1e-6 noise). Where the model is well conditioned
  // both are negligible. (a) is large where batch norm runs over few values
  // (measured: about 1% of the update all over CGS-EdgeNet-D, whose innermost
  // level is 2x1x2 here); (b) where float32 rounding decides ReLU and
  // batch-norm kinks (up to 2% of the update in CGS-SSCNet's cgs.r2 branch on
  // a 12x8x12 grid). No two float32 implementations can agree more closely.
  double worst = 0;
  std::string worst_name;
  for (size_t i = 0; i < p.size(); ++i) {
    const auto t = as_floats(read_npy(dir + "/out" + std::to_string(i) + ".npy"));
    const auto t64 = as_doubles(read_npy(dir + "/out64_" + std::to_string(i) + ".npy"));
    const auto tp = as_floats(read_npy(dir + "/outp" + std::to_string(i) + ".npy"));
    REQUIRE(t.size() == p.values[i].size());
    REQUIRE(t64.size() == p.values[i].size());
    REQUIRE(tp.size() == p.values[i].size());
    double max_delta = 0, max_err = 0, rounding = 0, sensitivity = 0;
    for (size_t e = 0; e < t.size(); ++e) {
      max_delta = std::max(max_delta, std::abs(double(t[e]) - double(before[i][e])));
      max_err = std::max(max_err, std::abs(double(t[e]) - double(p.values[i][e])));
      rounding = std::max(rounding, std::abs(double(t[e]) - t64[e]));
      sensitivity = std::max(sensitivity, std::abs(double(t[e]) - double(tp[e])));
    }
    INFO(p.names[i] << ": max |update| " << max_delta << ", max |ssc - torch| " << max_err
                    << ", max |torch - torch float64| " << rounding
                    << ", max |torch - torch on the perturbed input| " << sensitivity);
    const double tolerance = 2e-3 * max_delta + 4 * std::max(rounding, sensitivity) + 1e-6;
    CHECK(max_err <= tolerance);
    if (max_err / tolerance > worst) worst = max_err / tolerance, worst_name = p.names[i];
  }
  MESSAGE(arch << ": worst tensor " << worst_name << " at " << worst << " of the tolerance");
}

}  // namespace

// Real-Time's output grid equals its input grid.
TEST_CASE("realtime_training_step_matches_pytorch") { whole_step_against_pytorch("realtime", {}, {8, 6, 8}); }

TEST_CASE("cgs_realtime_training_step_matches_pytorch") {
  whole_step_against_pytorch("cgs-realtime", {1, 2, 3}, {8, 6, 8});
}

TEST_CASE("sscnet_training_step_matches_pytorch") { whole_step_against_pytorch("sscnet", {}, {32, 16, 32}); }

TEST_CASE("edgenet_d_training_step_matches_pytorch") { whole_step_against_pytorch("edgenet-d", {}, {32, 16, 32}); }

TEST_CASE("cgs_sscnet_training_step_matches_pytorch") {
  whole_step_against_pytorch("cgs-sscnet", {1, 2, 3}, {32, 16, 32});
}

// Ranks 1 and 3 only: a proper subset, so the CGS concat order and the missing
// branch are checked too.
TEST_CASE("cgs_edgenet_d_training_step_matches_pytorch") {
  whole_step_against_pytorch("cgs-edgenet-d", {1, 3}, {32, 16, 32});
}

// A larger grid (12x8x12 output), opt-in because it takes about a minute on a
// loaded machine. Here the updated cgs.r2 weights differ from PyTorch's by up to
// 2.7% of the update, and PyTorch's own result moves by as much (2%) when its
// input is multiplied by (1 + 1e-6 noise): float32 rounding decides ReLU and
// batch-norm kinks, so the perturbation term of the tolerance carries it.
TEST_CASE("cgs_sscnet_training_step_on_a_48x32x48_grid_matches_pytorch") {
  if (const char* slow = std::getenv("SSC_TEST_SLOW"); !slow || std::string(slow) != "1") {
    ssc::test::skip("slow; set SSC_TEST_SLOW=1 to run it");
    return;
  }
  whole_step_against_pytorch("cgs-sscnet", {1, 2, 3}, {48, 32, 48});
}

TEST_CASE("frozen_model_in_the_engine_matches_the_trainer_forward_pass") {
  const ModelSpec spec = build_model("cgs-realtime", {});
  const GridDims grid{8, 6, 10};
  TrainGraph<float> g(spec.graph, grid);
  auto p = init_params(spec.arch, spec.graph, 11);
  SplitMix rng(4);
  for (size_t i = 0; i < p.size(); ++i)
    if (p.names[i].ends_with("running_mean") || p.names[i].ends_with("running_var") ||
        (p.names[i].ends_with(".bias") && p.shapes[i].size() == 1))
      for (auto& v : p.values[i]) v = float(p.names[i].ends_with("running_var") ? rng.uniform(0.5, 2) : rng.uniform(-0.2, 0.2));
  const Data d = make_data(grid, grid, 1, 8);
  g.forward(d.input.data(), 1, p, BnMode::eval);
  GraphDef fg = spec.graph;
  WeightMap w = p.to_weights();
  freeze_graph(fg, w);
  ModelInfo info;
  info.taxonomy = Taxonomy::default_taxonomy();
  const Model m = Model::compile(fg, w, info);
  Workspace ws;
  m.run(d.input, {1, grid.z, grid.y, grid.x}, ws);
  for (const std::string role : {"fine", "rank1", "rank2", "rank3"}) {
    const auto& mine = g.output(role);
    const OutputView ov = ws.output(role);
    REQUIRE(int64_t(ov.values.size()) == mine.rows * mine.c);
    double err = 0, mag = 0;
    for (int64_t r = 0; r < mine.rows; ++r)
      for (int c = 0; c < mine.c; ++c) {
        const double a = mine.v[size_t(r * mine.c + c)], b = ov.values[size_t(c * mine.rows + r)];
        err = std::max(err, std::abs(a - b));
        mag = std::max(mag, std::abs(b));
      }
    INFO(role << " max error " << err << " of " << mag);
    CHECK(err <= 1e-4 * std::max(1.0, mag));
  }
}

TEST_CASE("tiny_realtime_trained_a_few_steps_lowers_its_loss") {
  const ModelSpec spec = build_model("realtime", {});
  const GridDims grid{8, 6, 8};
  TrainGraph<float> g(spec.graph, grid);
  auto p = init_params(spec.arch, spec.graph, 1);
  Sgd sgd(p, {0.9, 5e-4});
  const Data d = make_data(grid, grid, 2, 5);
  ParamTable<float> grads;
  const auto terms = loss_terms(g.output_roles(), {1, 1, 1, 1});
  std::vector<double> losses;
  for (int k = 0; k < 25; ++k)
    losses.push_back(
        train_step(g, p, &sgd, d.input.data(), 2, d.labels.data(), d.weights.data(), terms, 0.05, 2, grads).loss);
  INFO("first " << losses.front() << " last " << losses.back());
  CHECK(losses.back() < 0.8 * losses.front());
}

TEST_CASE("onecycle_and_poly_schedules_follow_pytorch_and_caffe") {
  Schedule s;
  s.policy = LrPolicy::onecycle;
  s.lr = 0.1;
  s.total_steps = 100;
  CHECK(s.lr_at(0) == doctest::Approx(0.1 / 25));
  CHECK(s.lr_at(29) == doctest::Approx(0.1));  // end of phase 1: pct_start * total - 1
  CHECK(s.lr_at(99) == doctest::Approx(0.1 / 25 / 1e4));
  // PyTorch OneCycleLR(max_lr=0.1, total_steps=100) at step 10 and 60 (cos):
  CHECK(s.lr_at(10) == doctest::Approx(0.004 + (0.1 - 0.004) / 2 * (1 - std::cos(M_PI * 10 / 29.0))));
  CHECK(s.lr_at(60) == doctest::Approx(4e-7 + (0.1 - 4e-7) / 2 * (1 + std::cos(M_PI * 31 / 70.0))));
  s.policy = LrPolicy::poly;
  CHECK(s.lr_at(0) == doctest::Approx(0.1));
  CHECK(s.lr_at(50) == doctest::Approx(0.1 * std::pow(0.5, 0.9)));
}

TEST_CASE("sgd_step_follows_pytorch_semantics") {
  GraphDef gd;
  gd.params.push_back({"a.weight", {2}});
  auto p = ParamTable<float>::zeros_like(gd);
  p.values[0] = {1.f, -2.f};
  auto g = p;
  g.values[0] = {0.5f, 0.25f};
  Sgd sgd(p, {0.9, 0.1});
  sgd.step(p, g, 0.1, 1);  // d = g + 0.1 w = {0.6, 0.05}; buf = d; w -= 0.1 d
  CHECK(p.values[0][0] == doctest::Approx(1 - 0.06));
  CHECK(p.values[0][1] == doctest::Approx(-2 - 0.005));
  sgd.step(p, g, 0.1, 1);  // buf = 0.9 buf + d'
  const double d0 = 0.5 + 0.1 * 0.94, b0 = 0.9 * 0.6 + d0;
  CHECK(p.values[0][0] == doctest::Approx(0.94 - 0.1 * b0));
}
