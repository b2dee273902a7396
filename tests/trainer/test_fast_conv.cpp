// The float fast path of the training convolutions (trainer/src/fast_conv.*,
// through the engine's conv_kernel) against the double reference path of the
// same executor, on every geometry the models use: k1/k3/k5, stride 2,
// dilation 2, deconvolution k2 s2, cin 1, channel counts that are not
// multiples of 16 and above one 64-channel block, several reduction chunks.
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd.h"
#include "optim.h"

using namespace ssc;
using namespace ssc::train;

namespace {

void conv(GraphDef& g, const std::string& name, const std::string& x, int cin, int cout, int k, int stride, int dil,
          int pad, bool bias, bool relu, bool deconv = false) {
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
  g.nodes.push_back(n);
}

GraphDef every_geometry() {
  GraphDef g;
  g.inputs = {"x"};
  conv(g, "c5", "x", 1, 17, 5, 1, 1, 2, true, true);          // cin 1, 125 offsets
  conv(g, "s2", "c5", 17, 33, 3, 2, 1, 1, false, false);      // stride 2: sparse transposed map for dX
  conv(g, "up", "s2", 33, 5, 2, 2, 1, 0, true, true, true);   // deconv k2 s2
  conv(g, "d2", "up", 5, 70, 3, 1, 2, 2, true, false);        // dilation 2, cout above one 64-block
  conv(g, "k1", "d2", 70, 6, 1, 1, 1, 0, true, false);        // 1x1: identity map
  g.outputs["out"] = "k1";
  return g;
}

struct Result {
  std::vector<double> out;
  std::vector<std::vector<double>> grads;
};

template <class T>
Result run(const GraphDef& g, GridDims grid, int threads) {
  const int n = 2;
  SplitMix rng(21);
  std::vector<T> x(size_t(n * grid.count()));
  for (auto& v : x) v = T(rng.uniform(-1, 1));
  ParamTable<T> p = ParamTable<T>::zeros_like(g);
  for (auto& vals : p.values)
    for (auto& v : vals) v = T(rng.uniform(-0.3, 0.3));
  TrainGraph<T> tg(g, grid);
  tg.set_threads(threads);
  tg.forward(x.data(), n, p, BnMode::train);
  const Batch<T>& y = tg.output("out");
  Result r;
  r.out.assign(y.v.begin(), y.v.end());
  Batch<T> d(y.n, y.rows, y.c);
  for (size_t e = 0; e < d.v.size(); ++e) d.v[e] = T(double(e % 11) * 0.1 - 0.5);
  ParamTable<T> grads;
  tg.backward({{"out", &d}}, p, grads);
  for (const auto& gv : grads.values) r.grads.emplace_back(gv.begin(), gv.end());
  return r;
}

double rel_err(const std::vector<double>& a, const std::vector<double>& b) {
  double num = 0, den = 0;
  for (size_t e = 0; e < a.size(); ++e) {
    num = std::max(num, std::abs(a[e] - b[e]));
    den = std::max(den, std::abs(b[e]));
  }
  return den > 0 ? num / den : num;
}

}  // namespace

TEST_CASE("float_fast_convolutions_match_the_double_reference_for_every_geometry") {
  const GraphDef g = every_geometry();
  const GridDims grid{24, 20, 20};  // 9600 rows per sample: more than one weight-gradient chunk
  const Result f = run<float>(g, grid, 2), d = run<double>(g, grid, 2);
  REQUIRE(f.out.size() == d.out.size());
  CHECK(rel_err(f.out, d.out) < 1e-5);
  REQUIRE(f.grads.size() == d.grads.size());
  const auto names = ParamTable<float>::zeros_like(g).names;
  for (size_t i = 0; i < f.grads.size(); ++i) {
    INFO(names[i]);
    REQUIRE(f.grads[i].size() == d.grads[i].size());
    // Float rounding only (a bias gradient sums 19200 mostly cancelling
    // terms); an indexing mistake would be O(1).
    CHECK(rel_err(f.grads[i], d.grads[i]) < 1e-3);
  }
}

TEST_CASE("float_fast_convolutions_are_bitwise_identical_with_one_and_two_threads") {
  const GraphDef g = every_geometry();
  const GridDims grid{24, 20, 20};
  const Result one = run<float>(g, grid, 1), two = run<float>(g, grid, 2);
  CHECK(one.out == two.out);
  REQUIRE(one.grads.size() == two.grads.size());
  for (size_t i = 0; i < one.grads.size(); ++i) CHECK(one.grads[i] == two.grads[i]);
}
