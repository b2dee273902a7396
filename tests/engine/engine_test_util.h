// Helpers for the engine tests: random tensors, sets and a tiny graph builder.
#pragma once
#include <cmath>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/taxonomy.h"
#include "tensor/features.h"

namespace ssc::test {

inline std::vector<float> random_values(size_t n, uint32_t seed, float lo = -1.f, float hi = 1.f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (auto& x : v) x = u(rng);
  return v;
}

// Random weights with non-trivial batch-norm statistics, scaled by fan-in so
// activations stay O(1) through deep graphs.
inline WeightMap random_weights(const GraphDef& g, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  WeightMap w;
  for (const auto& p : g.params) {
    HostTensor t;
    t.shape = p.shape;
    int64_t n = 1;
    for (int64_t d : p.shape) n *= d;
    t.values.resize(size_t(n));
    const std::string& name = p.name;
    float lo = -0.1f, hi = 0.1f;
    if (p.shape.size() == 5) {
      // conv [Cout, Cin, k^3]: fan-in Cin*k^3; deconv [Cin, Cout, 8]: fan-in Cin.
      const bool deconv = p.shape[2] == 2;  // only transposed convs have kernel 2
      const double fan = deconv ? double(p.shape[0]) : double(n / p.shape[0]);
      hi = float(std::sqrt(3.0 / fan) * 1.2);
      lo = -hi;
    } else if (name.ends_with(".running_var")) {
      lo = 0.3f, hi = 2.0f;
    } else if (name.ends_with(".weight")) {  // batch-norm gamma
      lo = 0.5f, hi = 1.5f;
    } else if (name.ends_with(".running_mean")) {
      lo = -0.3f, hi = 0.3f;
    }
    for (float& v : t.values) v = lo + (hi - lo) * (u(rng) * 0.5f + 0.5f);
    w[name] = std::move(t);
  }
  return w;
}


inline engine::CoordSetPtr random_set(GridDims d, double density, uint32_t seed) {
  std::mt19937 rng(seed);
  std::bernoulli_distribution keep(density);
  std::vector<uint8_t> mask(size_t(d.count()));
  for (auto& m : mask) m = keep(rng);
  mask[0] = 1;  // never empty
  return engine::CoordSet::from_mask(d, mask.data());
}

inline engine::SparseTensor random_tensor(const engine::CoordSetPtr& set, int channels, uint32_t seed) {
  engine::SparseTensor t(set, channels);
  t.features = random_values(t.features.size(), seed);
  return t;
}

inline float max_abs_diff(const std::vector<float>& a, const std::vector<float>& b) {
  float m = 0.f;
  for (size_t i = 0; i < a.size() && i < b.size(); ++i) m = std::max(m, std::abs(a[i] - b[i]));
  return a.size() == b.size() ? m : INFINITY;
}

// Max abs difference relative to the reference's scale (max(1, max |ref|)).
inline float rel_diff(const std::vector<float>& got, const std::vector<float>& ref) {
  float scale = 1.f;
  for (float v : ref) scale = std::max(scale, std::abs(v));
  return max_abs_diff(got, ref) / scale;
}

// The default 12 -> 6 -> 3 -> 2 hierarchy of shared/reference/models.md, by hand.
inline Taxonomy hand_taxonomy() {
  Taxonomy t;
  t.num_classes = {0, 2, 3, 6, 12};
  //                     empty ceil floor wall win chair bed sofa table tvs furn obj
  const uint8_t r3[12] = {0, 1, 1, 2, 2, 3, 4, 3, 4, 5, 4, 5};
  const uint8_t r2[12] = {0, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2};
  const uint8_t r1[12] = {0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1};
  for (int r = 1; r <= 4; ++r) t.from_fine[size_t(r)].fill(255);
  for (int c = 0; c < 12; ++c) {
    t.from_fine[4][size_t(c)] = uint8_t(c);
    t.from_fine[3][size_t(c)] = r3[c];
    t.from_fine[2][size_t(c)] = r2[c];
    t.from_fine[1][size_t(c)] = r1[c];
  }
  return t;
}

struct GraphBuilder {
  GraphDef g;
  WeightMap w;
  uint32_t seed = 1;
  void param(const std::string& name, std::vector<int64_t> shape, float scale = 0.3f) {
    int64_t n = 1;
    for (auto d : shape) n *= d;
    HostTensor t;
    t.shape = shape;
    t.values = random_values(size_t(n), seed++, -scale, scale);
    g.params.push_back({name, shape});
    w[name] = t;
  }
  std::string conv(const std::string& name, const std::string& in, int cin, int cout, int k, int s = 1, int d = 1,
                   bool relu = false, bool bias = true) {
    GraphNode n{name, "conv3d", {in}, {{"cin", int64_t(cin)}, {"cout", int64_t(cout)}, {"kernel", int64_t(k)},
                                       {"stride", int64_t(s)}, {"dilation", int64_t(d)}, {"relu", int64_t(relu)},
                                       {"bias", int64_t(bias)}}, {}};
    param(name + ".weight", {cout, cin, k, k, k}, 1.f / std::sqrt(float(cin * k * k * k)));
    n.params.push_back(name + ".weight");
    if (bias) {
      param(name + ".bias", {cout});
      n.params.push_back(name + ".bias");
    }
    g.nodes.push_back(n);
    return name;
  }
  std::string deconv(const std::string& name, const std::string& in, int cin, int cout, bool relu = false) {
    GraphNode n{name, "deconv3d", {in}, {{"cin", int64_t(cin)}, {"cout", int64_t(cout)}, {"kernel", int64_t(2)},
                                         {"stride", int64_t(2)}, {"relu", int64_t(relu)}, {"bias", int64_t(1)}}, {}};
    param(name + ".weight", {cin, cout, 2, 2, 2}, 0.5f);
    param(name + ".bias", {cout});
    n.params = {name + ".weight", name + ".bias"};
    g.nodes.push_back(n);
    return name;
  }
  std::string op(const std::string& name, const std::string& kind, std::vector<std::string> ins,
                 std::map<std::string, AttrValue> attrs = {}) {
    g.nodes.push_back(GraphNode{name, kind, std::move(ins), std::move(attrs), {}});
    return name;
  }
  std::string affine(const std::string& name, const std::string& in, int channels, bool relu) {
    param(name + ".scale", {channels});
    param(name + ".shift", {channels});
    g.nodes.push_back(GraphNode{name, "affine", {in}, {{"channels", int64_t(channels)}, {"relu", int64_t(relu)}},
                                {name + ".scale", name + ".shift"}});
    return name;
  }
};

}  // namespace ssc::test
