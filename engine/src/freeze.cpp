// freeze_graph: batch norm folded into the convolution before it where that is
// exact, else turned into a per-channel affine; then ReLU nodes fused into the
// node before them where that is exact. Arithmetic in double, stored as float.
#include <algorithm>
#include <cmath>

#include "ssc/formats/error.h"
#include "ssc/models.h"

namespace ssc {

namespace {

std::string shape_str(const std::vector<int64_t>& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) r += (i ? "," : "") + std::to_string(s[i]);
  return r + "]";
}

int64_t numel(const std::vector<int64_t>& s) {
  int64_t n = 1;
  for (int64_t d : s) n *= d;
  return n;
}

int64_t attr_int(const GraphNode& n, const std::string& key, int64_t dflt) {
  auto it = n.attrs.find(key);
  if (it == n.attrs.end()) return dflt;
  if (auto p = std::get_if<int64_t>(&it->second)) return *p;
  throw Error("freeze: node '" + n.name + "': attribute '" + key + "' is not an integer");
}

double attr_double(const GraphNode& n, const std::string& key, double dflt) {
  auto it = n.attrs.find(key);
  if (it == n.attrs.end()) return dflt;
  if (auto p = std::get_if<double>(&it->second)) return *p;
  if (auto p = std::get_if<int64_t>(&it->second)) return double(*p);
  throw Error("freeze: node '" + n.name + "': attribute '" + key + "' is not a number");
}

struct Freezer {
  GraphDef& g;
  WeightMap& w;

  const HostTensor& tensor(const std::string& name) const {
    auto it = w.find(name);
    if (it == w.end()) throw Error("freeze: weights lack tensor '" + name + "'");
    return it->second;
  }

  // Consumers of `name`: node indices, plus one entry of -1 per output role.
  std::vector<int> consumers(const std::string& name) const {
    std::vector<int> c;
    for (size_t i = 0; i < g.nodes.size(); ++i)
      for (const auto& in : g.nodes[i].inputs)
        if (in == name) c.push_back(int(i));
    for (const auto& [role, node] : g.outputs)
      if (node == name) c.push_back(-1);
    return c;
  }

  int index_of(const std::string& name) const {
    for (size_t i = 0; i < g.nodes.size(); ++i)
      if (g.nodes[i].name == name) return int(i);
    return -1;
  }

  // Removes node i, pointing everything that read it at `replacement`.
  void remove_node(size_t i, const std::string& replacement) {
    const std::string old = g.nodes[i].name;
    g.nodes.erase(g.nodes.begin() + long(i));
    for (auto& n : g.nodes)
      for (auto& in : n.inputs)
        if (in == old) in = replacement;
    for (auto& [role, node] : g.outputs)
      if (node == old) node = replacement;
  }

  void drop_param(const std::string& name) {
    w.erase(name);
    g.params.erase(std::remove_if(g.params.begin(), g.params.end(), [&](const ParamSpec& p) { return p.name == name; }),
                   g.params.end());
  }

  void set_param(GraphNode& n, const std::string& name, HostTensor t) {
    if (std::find(n.params.begin(), n.params.end(), name) == n.params.end()) n.params.push_back(name);
    auto it = std::find_if(g.params.begin(), g.params.end(), [&](const ParamSpec& p) { return p.name == name; });
    if (it == g.params.end()) g.params.push_back({name, t.shape});
    else it->shape = t.shape;
    w[name] = std::move(t);
  }

  void check_weights() const {
    for (const auto& p : g.params) {
      const HostTensor& t = tensor(p.name);
      if (t.shape != p.shape)
        throw Error("freeze: tensor '" + p.name + "' has shape " + shape_str(t.shape) + ", the graph needs " +
                    shape_str(p.shape));
      if (int64_t(t.values.size()) != numel(t.shape))
        throw Error("freeze: tensor '" + p.name + "' holds " + std::to_string(t.values.size()) + " values for shape " +
                    shape_str(t.shape));
    }
  }

  void fold_batchnorms() {
    for (size_t i = 0; i < g.nodes.size();) {
      GraphNode& bn = g.nodes[i];
      if (bn.op != "batchnorm") {
        ++i;
        continue;
      }
      const std::string name = bn.name;
      if (bn.inputs.size() != 1) throw Error("freeze: batchnorm '" + name + "' needs one input");
      const int64_t c = attr_int(bn, "channels", -1);
      const double eps = attr_double(bn, "eps", 1e-5);
      const HostTensor& gamma = tensor(name + ".weight");
      const HostTensor& beta = tensor(name + ".bias");
      const HostTensor& mean = tensor(name + ".running_mean");
      const HostTensor& var = tensor(name + ".running_var");
      for (const HostTensor* t : {&gamma, &beta, &mean, &var})
        if (int64_t(t->values.size()) != c) throw Error("freeze: batchnorm '" + name + "' tensors do not match its channels");
      std::vector<double> scale(static_cast<size_t>(c)), shift(static_cast<size_t>(c));
      for (int64_t k = 0; k < c; ++k) {
        const double v = double(var.values[size_t(k)]) + eps;
        if (!(v > 0.0) || !std::isfinite(v))
          throw Error("freeze: batchnorm '" + name + "' has running_var[" + std::to_string(k) + "] + eps <= 0 or not finite");
        scale[size_t(k)] = double(gamma.values[size_t(k)]) / std::sqrt(v);
        shift[size_t(k)] = double(beta.values[size_t(k)]) - double(mean.values[size_t(k)]) * scale[size_t(k)];
        if (!std::isfinite(scale[size_t(k)]) || !std::isfinite(shift[size_t(k)]))
          throw Error("freeze: batchnorm '" + name + "' has non-finite statistics at channel " + std::to_string(k));
      }
      for (const char* s : {".weight", ".bias", ".running_mean", ".running_var"}) drop_param(name + s);
      w.erase(name + ".num_batches_tracked");

      const std::string src = bn.inputs[0];
      const int p = index_of(src);
      const std::vector<int> users = consumers(src);
      const bool foldable = p >= 0 && (g.nodes[size_t(p)].op == "conv3d" || g.nodes[size_t(p)].op == "deconv3d") &&
                            attr_int(g.nodes[size_t(p)], "relu", 0) == 0 && users.size() == 1 &&
                            users[0] == int(i);
      if (foldable) {
        GraphNode& conv = g.nodes[size_t(p)];
        const bool de = conv.op == "deconv3d";
        HostTensor wt = tensor(conv.name + ".weight");
        // conv [Cout, Cin, k, k, k]: output channel is dim 0; deconv [Cin, Cout, 2, 2, 2]: dim 1.
        const int64_t outer = de ? wt.shape[0] : 1;
        const int64_t cout = de ? wt.shape[1] : wt.shape[0];
        if (cout != c) throw Error("freeze: batchnorm '" + name + "' channels differ from '" + conv.name + "'");
        const int64_t inner = numel(wt.shape) / (outer * cout);
        for (int64_t o = 0; o < outer; ++o)
          for (int64_t k = 0; k < cout; ++k) {
            float* q = wt.values.data() + (o * cout + k) * inner;
            for (int64_t j = 0; j < inner; ++j) q[j] = float(double(q[j]) * scale[size_t(k)]);
          }
        HostTensor bias{{cout}, std::vector<float>(size_t(cout), 0.0f)};
        const bool had_bias = attr_int(conv, "bias", 1) != 0;
        if (had_bias) bias = tensor(conv.name + ".bias");
        for (int64_t k = 0; k < cout; ++k)
          bias.values[size_t(k)] = float((had_bias ? double(bias.values[size_t(k)]) : 0.0) * scale[size_t(k)] + shift[size_t(k)]);
        conv.attrs["bias"] = int64_t(1);
        const std::string conv_name = conv.name;
        set_param(conv, conv_name + ".weight", std::move(wt));
        set_param(conv, conv_name + ".bias", std::move(bias));
        remove_node(i, conv_name);
        continue;  // node i is now the one after the batchnorm
      }
      // Not exact to fold (the input feeds something else too, or is no conv):
      // a per-channel affine in the batchnorm's place.
      bn.op = "affine";
      bn.attrs = {{"channels", c}, {"relu", int64_t(0)}};
      bn.params.clear();
      HostTensor sc{{c}, {}}, sh{{c}, {}};
      for (int64_t k = 0; k < c; ++k) {
        sc.values.push_back(float(scale[size_t(k)]));
        sh.values.push_back(float(shift[size_t(k)]));
      }
      set_param(bn, name + ".scale", std::move(sc));
      set_param(bn, name + ".shift", std::move(sh));
      ++i;
    }
  }

  // relu(x) fused into x's node when that node has a relu attribute, is not
  // ReLU'd already, and nothing else reads its pre-activation output.
  void fuse_relus() {
    for (size_t i = 0; i < g.nodes.size();) {
      const GraphNode& r = g.nodes[i];
      if (r.op != "relu" || r.inputs.size() != 1) {
        ++i;
        continue;
      }
      const int p = index_of(r.inputs[0]);
      if (p < 0) {
        ++i;
        continue;
      }
      GraphNode& prev = g.nodes[size_t(p)];
      const bool has_relu_attr = prev.op == "conv3d" || prev.op == "deconv3d" || prev.op == "affine" || prev.op == "add";
      const std::vector<int> users = consumers(prev.name);
      if (has_relu_attr && attr_int(prev, "relu", 0) == 0 && users.size() == 1 && users[0] == int(i)) {
        prev.attrs["relu"] = int64_t(1);
        remove_node(i, prev.name);
        continue;
      }
      ++i;
    }
  }
};

}  // namespace

void freeze_graph(GraphDef& graph, WeightMap& weights) {
  Freezer f{graph, weights};
  f.check_weights();
  f.fold_batchnorms();
  f.fuse_relus();
}

}  // namespace ssc
