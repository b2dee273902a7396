// Gradient checks of every training op against central finite differences in
// double: each op sits in a tiny graph behind a conv (so its input gradient is
// exercised through that conv's weight gradient) and the scalar checked is
// sum(output * R) for a fixed random R (or the weighted cross-entropy).
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd.h"
#include "optim.h"
#include "ssc/formats/error.h"

using namespace ssc;
using namespace ssc::train;

namespace {

GraphNode conv_node(const std::string& name, const std::string& x, int cin, int cout, int k, int stride, int dil,
                    int pad, bool bias, bool relu, GraphDef& g, bool deconv = false) {
  GraphNode n;
  n.name = name;
  n.op = deconv ? "deconv3d" : "conv3d";
  n.inputs = {x};
  n.attrs = {{"cin", int64_t(cin)},     {"cout", int64_t(cout)},   {"kernel", int64_t(k)}, {"stride", int64_t(stride)},
             {"dilation", int64_t(dil)}, {"padding", int64_t(pad)}, {"bias", int64_t(bias)}, {"relu", int64_t(relu)}};
  n.params.push_back(name + ".weight");
  g.params.push_back({name + ".weight", deconv ? std::vector<int64_t>{cin, cout, k, k, k}
                                               : std::vector<int64_t>{cout, cin, k, k, k}});
  if (bias) {
    n.params.push_back(name + ".bias");
    g.params.push_back({name + ".bias", {int64_t(cout)}});
  }
  return n;
}

GraphNode simple(const std::string& name, const std::string& op, std::vector<std::string> in) {
  GraphNode n;
  n.name = name;
  n.op = op;
  n.inputs = std::move(in);
  return n;
}

void add_params(GraphNode& n, GraphDef& g, const std::vector<std::string>& suffixes, int64_t c) {
  for (const auto& s : suffixes) {
    n.params.push_back(n.name + "." + s);
    g.params.push_back({n.name + "." + s, {c}});
  }
}

// A stem conv 1 -> c (k3) so every op under test sees a multi-channel input
// that depends on parameters.
GraphDef stem(int c) {
  GraphDef g;
  g.inputs = {"x"};
  g.nodes.push_back(conv_node("stem", "x", 1, c, 3, 1, 1, 1, true, false, g));
  return g;
}

struct Fixture {
  GraphDef g;
  GridDims grid;
  int n = 2;
  std::vector<double> input;
  ParamTable<double> p;
  std::map<std::string, std::vector<double>> r;  // per output role
  // cross-entropy instead of the linear functional
  bool ce = false;
  std::vector<uint8_t> labels;
  std::vector<float> weights;

  void setup(uint64_t seed) {
    SplitMix rng(seed);
    input.resize(size_t(n * grid.count()));
    for (auto& v : input) v = rng.uniform(-1, 1);
    p = ParamTable<double>::zeros_like(g);
    for (size_t i = 0; i < p.size(); ++i)
      for (auto& v : p.values[i]) {
        v = rng.uniform(-0.5, 0.5);
        if (p.names[i].ends_with("running_var")) v = 0.5 + std::abs(v);
        if (p.names[i].ends_with(".scale") || (p.names[i].ends_with(".weight") && p.shapes[i].size() == 1)) v += 1.0;
      }
    TrainGraph<double> tg(g, grid);
    for (const auto& role : tg.output_roles()) {
      const GridDims d = tg.grid_of(role);
      auto& rr = r[role];
      rr.resize(size_t(n * d.count() * tg.channels_of(role)));
      for (auto& v : rr) v = rng.uniform(-1, 1);
      if (ce) {
        labels.resize(size_t(n * d.count()));
        weights.resize(labels.size());
        for (size_t e = 0; e < labels.size(); ++e) {
          labels[e] = uint8_t(rng.below(uint64_t(tg.channels_of(role))));
          if (e % 7 == 3) labels[e] = 255;
          weights[e] = float(rng.below(3));
        }
      }
    }
  }

  double value(TrainGraph<double>& tg, ParamTable<double>& params, bool want_grad, ParamTable<double>* grads) {
    tg.forward(input.data(), n, params, BnMode::train, false);
    double f = 0;
    std::map<std::string, Batch<double>> d;
    for (const auto& [role, rr] : r) {
      const auto& out = tg.output(role);
      if (ce) {
        Batch<double> dl;
        f += weighted_cross_entropy(out, labels.data(), weights.data(), 1.0, dl, 1);
        d[role] = std::move(dl);
      } else {
        Batch<double> dl(out.n, out.rows, out.c);
        for (size_t e = 0; e < out.v.size(); ++e) {
          f += out.v[e] * rr[e];
          dl.v[e] = rr[e];
        }
        d[role] = std::move(dl);
      }
    }
    if (want_grad) {
      std::map<std::string, const Batch<double>*> dp;
      for (auto& [role, b] : d) dp[role] = &b;
      tg.backward(dp, params, *grads);
    }
    return f;
  }

  // Checks up to `per_tensor` entries of every trainable tensor.
  void check(int per_tensor = 12, double tol = 1e-6) {
    TrainGraph<double> tg(g, grid);
    ParamTable<double> grads;
    value(tg, p, true, &grads);
    SplitMix pick(99);
    for (size_t i = 0; i < p.size(); ++i) {
      if (!p.trainable(i)) continue;
      const size_t count = p.values[i].size();
      for (int t = 0; t < per_tensor && t < int(count); ++t) {
        const size_t e = count <= size_t(per_tensor) ? size_t(t) : size_t(pick.below(count));
        const double h = 1e-6, keep = p.values[i][e];
        p.values[i][e] = keep + h;
        const double fp = value(tg, p, false, nullptr);
        p.values[i][e] = keep - h;
        const double fm = value(tg, p, false, nullptr);
        p.values[i][e] = keep;
        const double fd = (fp - fm) / (2 * h), an = grads.values[i][e];
        INFO(p.names[i] << "[" << e << "] analytic " << an << " finite difference " << fd);
        CHECK(std::abs(an - fd) <= tol * std::max(1.0, std::abs(fd)));
      }
    }
  }
};

}  // namespace

TEST_CASE("conv3d_gradients_match_finite_differences_for_every_kernel_stride_and_dilation") {
  struct Cfg { int k, s, d, p; bool relu; };
  const Cfg cfgs[] = {{1, 1, 1, 0, false}, {3, 1, 1, 1, true}, {3, 2, 1, 1, false}, {3, 1, 2, 2, false},
                      {3, 1, 3, 3, true},  {5, 1, 1, 2, false}, {7, 2, 1, 3, true},  {3, 2, 2, 2, false}};
  for (const auto& c : cfgs) {
    CAPTURE(c.k);
    CAPTURE(c.s);
    CAPTURE(c.d);
    Fixture f;
    f.g = stem(3);
    f.g.nodes.push_back(conv_node("c", "stem", 3, 2, c.k, c.s, c.d, c.p, true, c.relu, f.g));
    f.g.outputs["out"] = "c";
    f.grid = {7, 6, 5};
    f.setup(11 + uint64_t(c.k * 100 + c.s * 10 + c.d));
    f.check(8);
  }
}

TEST_CASE("deconv3d_gradients_match_finite_differences") {
  Fixture f;
  f.g = stem(3);
  f.g.nodes.push_back(conv_node("up", "stem", 3, 2, 2, 2, 1, 0, true, true, f.g, /*deconv=*/true));
  f.g.outputs["out"] = "up";
  f.grid = {4, 3, 5};
  f.setup(5);
  f.check();
}

TEST_CASE("maxpool3d_gradient_goes_to_the_first_maximum") {
  Fixture f;
  f.g = stem(2);
  GraphNode n = simple("pool", "maxpool3d", {"stem"});
  n.attrs = {{"kernel", int64_t(2)}, {"stride", int64_t(2)}};
  f.g.nodes.push_back(n);
  f.g.outputs["out"] = "pool";
  f.grid = {6, 4, 5};
  f.setup(6);
  f.check();

  // Ties: a constant input gives every window the same value; the whole
  // gradient of an output must land on its first voxel (offset 0).
  engine::CoordSetPtr in = engine::CoordSet::full({4, 2, 2}), out = engine::CoordSet::full({2, 1, 1});
  engine::MapGeometry geo{2, 2, 1, 0, false};
  KernelMap fm(in, out, geo);
  engine::MapGeometry bg = geo;
  bg.transposed = true;
  KernelMap bm(out, in, bg);
  Batch<float> x(1, 16, 1), y(1, 2, 1), dy(1, 2, 1), dx(1, 16, 1);
  std::fill(x.v.begin(), x.v.end(), 1.f);
  std::vector<uint8_t> arg;
  maxpool_forward(fm, x, y, arg, 1);
  dy.v = {1.f, 2.f};
  maxpool_backward(bm, dy, arg, dx, 1);
  CHECK(dx.v[0] == 1.f);  // voxel (0,0,0) is the first of window 0
  CHECK(dx.v[2] == 2.f);  // voxel (2,0,0) is the first of window 1
  float total = 0;
  for (float v : dx.v) total += v;
  CHECK(total == 3.f);
}

TEST_CASE("batchnorm_training_gradients_match_finite_differences_over_batch_and_voxels") {
  Fixture f;
  f.g = stem(3);
  GraphNode n = simple("bn", "batchnorm", {"stem"});
  n.attrs = {{"channels", int64_t(3)}, {"eps", 1e-5}};
  add_params(n, f.g, {"weight", "bias", "running_mean", "running_var"}, 3);
  f.g.nodes.push_back(n);
  f.g.outputs["out"] = "bn";
  f.grid = {4, 3, 3};
  f.n = 3;
  f.setup(7);
  f.check();
}

TEST_CASE("batchnorm_updates_running_statistics_like_pytorch") {
  GraphDef g;
  g.inputs = {"x"};
  GraphNode n = simple("bn", "batchnorm", {"x"});
  n.attrs = {{"channels", int64_t(1)}, {"eps", 1e-5}};
  add_params(n, g, {"weight", "bias", "running_mean", "running_var"}, 1);
  g.nodes.push_back(n);
  g.outputs["out"] = "bn";
  TrainGraph<double> tg(g, {2, 1, 1});
  auto p = ParamTable<double>::zeros_like(g);
  p.values[size_t(p.at("bn.weight"))] = {1.0};
  p.values[size_t(p.at("bn.running_var"))] = {1.0};
  const std::vector<double> x = {1, 2, 3, 6};  // n = 2 samples of 2 voxels
  tg.forward(x.data(), 2, p, BnMode::train);
  // mean 3, unbiased var (4+1+0+9)/3 = 14/3
  CHECK(p.values[size_t(p.at("bn.running_mean"))][0] == doctest::Approx(0.3));
  CHECK(p.values[size_t(p.at("bn.running_var"))][0] == doctest::Approx(0.9 + 0.1 * 14.0 / 3.0));
  // normalised with the biased variance 14/4
  CHECK(tg.output("out").v[0] == doctest::Approx((1 - 3) / std::sqrt(3.5 + 1e-5)));
}

TEST_CASE("relu_add_concat_affine_softmax_gradients_match_finite_differences") {
  Fixture f;
  f.g = stem(3);
  f.g.nodes.push_back(conv_node("b", "stem", 3, 3, 1, 1, 1, 0, true, false, f.g));
  f.g.nodes.push_back(simple("r", "relu", {"stem"}));
  GraphNode add = simple("sum", "add", {"r", "b"});
  add.attrs = {{"relu", int64_t(1)}};
  f.g.nodes.push_back(add);
  GraphNode aff = simple("aff", "affine", {"b"});
  aff.attrs = {{"channels", int64_t(3)}, {"relu", int64_t(0)}};
  add_params(aff, f.g, {"scale", "shift"}, 3);
  f.g.nodes.push_back(aff);
  f.g.nodes.push_back(simple("sm", "softmax", {"aff"}));
  f.g.nodes.push_back(simple("cat", "concat", {"sum", "sm", "r"}));
  f.g.outputs["out"] = "cat";
  f.grid = {3, 4, 3};
  f.setup(8);
  f.check();
}

TEST_CASE("weighted_cross_entropy_gradient_matches_finite_differences_and_ignores_255") {
  Fixture f;
  f.g = stem(4);
  f.g.outputs["out"] = "stem";
  f.grid = {3, 3, 4};
  f.ce = true;
  f.setup(9);
  f.check();
  // Direct value: one voxel, weight 2, uniform logits over 4 classes -> log 4.
  Batch<double> logits(1, 2, 4), d;
  const uint8_t labels[2] = {1, 255};
  const float w[2] = {2.f, 5.f};
  const double loss = weighted_cross_entropy(logits, labels, w, 1.0, d, 1);
  CHECK(loss == doctest::Approx(std::log(4.0)));
  CHECK(d.v[4] == 0.0);  // ignored voxel: no gradient
  CHECK(d.v[1] == doctest::Approx(0.25 - 1.0));
}

TEST_CASE("training_ops_give_bitwise_identical_gradients_with_one_and_two_threads") {
  GraphDef g = stem(4);
  g.nodes.push_back(conv_node("c", "stem", 4, 4, 3, 1, 2, 2, true, true, g));
  GraphNode n = simple("bn", "batchnorm", {"c"});
  n.attrs = {{"channels", int64_t(4)}, {"eps", 1e-5}};
  add_params(n, g, {"weight", "bias", "running_mean", "running_var"}, 4);
  g.nodes.push_back(n);
  GraphNode pool = simple("pool", "maxpool3d", {"bn"});
  pool.attrs = {{"kernel", int64_t(2)}, {"stride", int64_t(2)}};
  g.nodes.push_back(pool);
  g.outputs["out"] = "pool";
  const GridDims grid{40, 20, 30};  // 24000 rows: several reduction chunks
  SplitMix rng(3);
  std::vector<float> x(size_t(2 * grid.count()));
  for (auto& v : x) v = float(rng.uniform(-1, 1));
  auto run = [&](int threads) {
    TrainGraph<float> tg(g, grid);
    tg.set_threads(threads);
    auto p = init_params("test", g, 5);
    tg.forward(x.data(), 2, p, BnMode::train);
    const auto& out = tg.output("out");
    Batch<float> d(out.n, out.rows, out.c);
    for (size_t e = 0; e < d.v.size(); ++e) d.v[e] = float(e % 13) * 0.1f - 0.6f;
    ParamTable<float> grads;
    tg.backward({{"out", &d}}, p, grads);
    return grads.values;
  };
  const auto one = run(1), two = run(2);
  REQUIRE(one.size() == two.size());
  for (size_t i = 0; i < one.size(); ++i) CHECK(one[i] == two[i]);
}

TEST_CASE("training_graph_rejects_unknown_ops_and_mismatched_channels") {
  GraphDef g = stem(2);
  g.nodes.push_back(simple("weird", "gelu", {"stem"}));
  CHECK_THROWS_AS(TrainGraph<float>(g, {4, 4, 4}), ssc::Error);
  GraphDef h = stem(2);
  h.nodes.push_back(conv_node("c", "stem", 3, 2, 3, 1, 1, 1, true, false, h));
  CHECK_THROWS_AS(TrainGraph<float>(h, {4, 4, 4}), ssc::Error);
}
