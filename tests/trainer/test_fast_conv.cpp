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
#include "models_common.h"
#include "optim.h"

using namespace ssc;
using namespace ssc::train;

namespace {

// The models' own graph builder (engine/src/models_common.h) makes the nodes.
GraphDef every_geometry() {
  models::GraphBuilder b("x", 1);
  using A = models::ConvArgs;
  b.conv("c5", "x", 17, A{.kernel = 5, .padding = 2, .relu = true});                 // cin 1, 125 offsets
  b.conv("s2", "c5", 33, A{.kernel = 3, .stride = 2, .padding = 1, .bias = false});  // stride 2: sparse transposed map for dX
  b.deconv("up", "s2", 5, true, true);                                                // deconv k2 s2
  b.conv("d2", "up", 70, A{.kernel = 3, .dilation = 2, .padding = 2});                // dilation 2, cout above one 64-block
  b.conv("k1", "d2", 6, A{.kernel = 1, .padding = 0});                                // 1x1: identity map
  b.output("out", "k1");
  return b.finish();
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
