// GraphDef -> CompiledModel: validation, weight packing, fusion; shape
// inference and the frustum policy's backward pass over receptive fields.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <set>
#include <sstream>

#include "graph/compiled.h"
#include "kernels/conv_kernel.h"
#include "kernels/cpu_features.h"
#include "ssc/formats/error.h"

namespace ssc::engine {

const char* op_kind_name(OpKind k) {
  switch (k) {
    case OpKind::input: return "input";
    case OpKind::conv: return "conv3d";
    case OpKind::deconv: return "deconv3d";
    case OpKind::maxpool: return "maxpool3d";
    case OpKind::affine: return "affine";
    case OpKind::relu: return "relu";
    case OpKind::add: return "add";
    case OpKind::concat: return "concat";
    case OpKind::softmax: return "softmax";
  }
  return "?";
}

namespace {

std::string shape_str(const std::vector<int64_t>& s) {
  std::string out = "[";
  for (size_t i = 0; i < s.size(); ++i) out += (i ? "," : "") + std::to_string(s[i]);
  return out + "]";
}

struct NodeCtx {
  const GraphNode& node;
  [[noreturn]] void fail(const std::string& what) const {
    throw Error("graph node '" + node.name + "' (" + node.op + "): " + what);
  }
  int64_t attr(const std::string& name, std::optional<int64_t> fallback) const {
    auto it = node.attrs.find(name);
    if (it == node.attrs.end()) {
      if (!fallback) fail("missing attribute '" + name + "'");
      return *fallback;
    }
    if (auto* v = std::get_if<int64_t>(&it->second)) return *v;
    fail("attribute '" + name + "' must be an integer");
  }
  double attr_double(const std::string& name, double fallback) const {
    auto it = node.attrs.find(name);
    if (it == node.attrs.end()) return fallback;
    if (auto* v = std::get_if<double>(&it->second)) return *v;
    if (auto* v = std::get_if<int64_t>(&it->second)) return double(*v);
    fail("attribute '" + name + "' must be a number");
  }
  bool flag(const std::string& name, bool fallback) const {
    const int64_t v = attr(name, fallback ? 1 : 0);
    if (v != 0 && v != 1) fail("attribute '" + name + "' must be 0 or 1, not " + std::to_string(v));
    return v == 1;
  }
  const HostTensor& param(const WeightMap& w, const std::string& suffix, const std::vector<int64_t>& shape) const {
    const std::string name = node.name + "." + suffix;
    auto it = w.find(name);
    if (it == w.end()) fail("weight '" + name + "' is missing");
    const HostTensor& t = it->second;
    if (t.shape != shape) fail("weight '" + name + "' has shape " + shape_str(t.shape) + ", expected " + shape_str(shape));
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    if (int64_t(t.values.size()) != n)
      fail("weight '" + name + "' holds " + std::to_string(t.values.size()) + " values for shape " + shape_str(shape));
    for (float v : t.values)
      if (!std::isfinite(v)) fail("weight '" + name + "' contains NaN or infinity");
    return t;
  }
};

int64_t checked_range(const NodeCtx& c, const std::string& name, std::optional<int64_t> fallback, int64_t lo,
                      int64_t hi) {
  const int64_t v = c.attr(name, fallback);
  if (v < lo || v > hi)
    c.fail("attribute '" + name + "' = " + std::to_string(v) + " is outside " + std::to_string(lo) + ".." +
           std::to_string(hi));
  return v;
}

// A forward conv's optional weights from its packed fp32 weights: bf16 pairs
// where the staged kernels serve its input channels, and the F(2x2x2, 3x3x3)
// weights (conv_avx512_wino.cpp) only where the kernel that reads them runs:
// the rule alone decides, so every call of the layer (frustum runs, far-field
// constants) takes the same path.
void pack_optional_weights(CNode& n, int cin) {
  const MapGeometry& g = n.geom;
  const int K = g.kernel * g.kernel * g.kernel;
  n.weights_bf16.clear();
  n.weights_wino.clear();
  if (g.kernel > 1 && conv_dense_staged_cin(cin)) n.weights_bf16 = pack_conv_weights_bf16(n.weights.data(), K, cin, n.channels);
  if (conv_wino_serves(cin, n.channels, g.kernel, g.stride, g.dilation) && selected_isa() == Isa::avx512)
    n.weights_wino = pack_conv_weights_wino(n.weights.data(), cin, n.channels);
}

// Concat split. A conv over a concat of node outputs that F(2x2x2, 3x3x3) does not
// serve as a whole (conv_wino_serves) but would serve over each input alone
// runs as one partial conv per concat input, in the concat's order, each
// adding the previous partial as its residual (the conv's bias and residual
// on the first, its ReLU on the last; the partials write in place over each
// other, executor.cpp): CGS's reshape, 256 -> 16 over SSCNet's concat (four
// 64 -> 16 layers) and 48 -> 16 over EdgeNet-D's (16 and 32 -> 16). It then
// never reads the concat's rows, so their copy goes too, and the concat's
// inputs keep rows of their own width (docs/performance.md, session 10). The
// same sums in another order: float rounding only. The rule reads the shapes
// alone, not the CPU, so the graph is the same on every instruction set. It
// runs after flatten_concats (a concat of a concat holds the inner one's
// inputs) and before drop_unread_concats (the concats it left unread).
void split_concat_convs(CompiledModel& m) {
  std::vector<CNode>& vals = m.values;
  const size_t nv = vals.size();
  std::vector<CNode> out;
  std::vector<int> remap(nv, -1);
  for (size_t i = 0; i < nv; ++i) {
    CNode n = std::move(vals[i]);
    for (int& x : n.inputs) x = remap[size_t(x)];
    if (n.residual >= 0) n.residual = remap[size_t(n.residual)];
    // The concat is read through the new indices: out holds it.
    std::vector<int> sources;
    int cin = 0;
    if (n.op == OpKind::conv && out[size_t(n.inputs[0])].op == OpKind::concat) sources = out[size_t(n.inputs[0])].inputs;
    for (int x : sources) cin += out[size_t(x)].channels;
    const MapGeometry& g = n.geom;
    auto serves = [&](int ch) { return conv_wino_serves(ch, n.channels, g.kernel, g.stride, g.dilation); };
    bool split = sources.size() >= 2 && !serves(cin);
    for (int x : sources) split = split && out[size_t(x)].op != OpKind::input && serves(out[size_t(x)].channels);
    if (!split) {
      remap[i] = int(out.size());
      out.push_back(std::move(n));
      continue;
    }
    const int K = g.kernel * g.kernel * g.kernel;
    const int cout = n.channels;
    int c0 = 0, prev = n.residual;
    for (size_t k = 0; k < sources.size(); ++k) {
      const int x = sources[k], cs = out[size_t(x)].channels;
      CNode p;
      p.name = k + 1 == sources.size() ? n.name : n.name + "<" + out[size_t(x)].name + ">";
      p.op = OpKind::conv;
      p.inputs = {x};
      p.channels = cout;
      p.geom = n.geom;
      p.relu = k + 1 == sources.size() && n.relu;
      p.residual = prev;
      p.weights.resize(size_t(K) * size_t(cs) * size_t(cout));
      for (int t = 0; t < K; ++t)
        std::copy_n(n.weights.begin() + (int64_t(t) * cin + c0) * cout, int64_t(cs) * cout,
                    p.weights.begin() + int64_t(t) * cs * cout);
      pack_optional_weights(p, cs);
      if (k == 0) p.bias = n.bias;
      prev = int(out.size());
      out.push_back(std::move(p));
      c0 += cs;
    }
    remap[i] = prev;
  }
  for (auto& [role, o] : m.outputs) o = remap[size_t(o)];
  vals = std::move(out);
}

// A concat that reads a concat takes the inner one's inputs in its place (the
// same columns in the same order); the inner one stays for its other readers.
void flatten_concats(CompiledModel& m) {
  for (CNode& n : m.values) {
    if (n.op != OpKind::concat) continue;
    std::vector<int> flat;
    for (int x : n.inputs) {
      const CNode& src = m.values[size_t(x)];
      if (src.op == OpKind::concat) flat.insert(flat.end(), src.inputs.begin(), src.inputs.end());
      else flat.push_back(x);
    }
    n.inputs = std::move(flat);
  }
}

// Drops the concats that nothing reads (graph outputs stay); values are in
// topological order, so every use of a value comes after it.
void drop_unread_concats(CompiledModel& m) {
  std::vector<CNode>& vals = m.values;
  std::vector<CNode> out = std::move(vals);
  auto is_output = [&](int x) {
    for (auto& [role, o] : m.outputs)
      if (o == x) return true;
    return false;
  };
  std::vector<int> uses(out.size(), 0);
  for (const CNode& n : out) {
    for (int x : n.inputs) ++uses[size_t(x)];
    if (n.residual >= 0) ++uses[size_t(n.residual)];
  }
  std::vector<int> keep(out.size(), -1);
  vals.clear();
  for (size_t i = 0; i < out.size(); ++i) {
    if (out[i].op == OpKind::concat && uses[i] == 0 && !is_output(int(i))) continue;
    keep[i] = int(vals.size());
    vals.push_back(std::move(out[i]));
  }
  for (CNode& n : vals) {
    for (int& x : n.inputs) x = keep[size_t(x)];
    if (n.residual >= 0) n.residual = keep[size_t(n.residual)];
  }
  for (auto& [role, o] : m.outputs) o = keep[size_t(o)];
}

}  // namespace

std::shared_ptr<CompiledModel> compile_graph(const GraphDef& graph, const WeightMap& weights, ModelInfo info) {
  static std::atomic<uint64_t> next_id{1};
  auto m = std::make_shared<CompiledModel>();
  m->id = next_id.fetch_add(1);
  m->info = std::move(info);
  std::map<std::string, int> index;
  std::vector<CNode> v;
  if (graph.inputs.empty()) throw Error("graph: no inputs");
  for (const auto& in : graph.inputs) {
    if (!index.emplace(in, int(v.size())).second) throw Error("graph: input '" + in + "' is listed twice");
    CNode n;
    n.name = in;
    n.op = OpKind::input;
    v.push_back(std::move(n));
  }
  m->num_inputs = int(v.size());

  for (const GraphNode& gn : graph.nodes) {
    NodeCtx c{gn};
    if (index.count(gn.name)) c.fail("the name is used twice");
    CNode n;
    n.name = gn.name;
    if (gn.inputs.empty()) c.fail("no inputs");
    for (const auto& in : gn.inputs) {
      auto it = index.find(in);
      if (it == index.end()) c.fail("input '" + in + "' is not a graph input or an earlier node");
      n.inputs.push_back(it->second);
    }
    auto in_channels = [&](size_t i) -> int {
      CNode& src = v[size_t(n.inputs[i])];
      return src.channels;
    };
    auto one_input = [&] {
      if (n.inputs.size() != 1) c.fail("takes one input, got " + std::to_string(n.inputs.size()));
    };
    // Graph inputs take their channel count from their first consumer.
    auto bind_input_channels = [&](int channels) {
      CNode& src = v[size_t(n.inputs[0])];
      if (src.op == OpKind::input && src.channels == 0) src.channels = channels;
      if (src.channels != channels)
        c.fail("expects " + std::to_string(channels) + " input channels, '" + src.name + "' has " +
               std::to_string(src.channels));
    };
    auto require_known_channels = [&] {
      for (size_t i = 0; i < n.inputs.size(); ++i)
        if (in_channels(i) == 0) c.fail("input '" + v[size_t(n.inputs[i])].name + "' has no known channel count (feed graph inputs to a conv first)");
    };

    const std::string& op = gn.op;
    if (op == "conv3d" || op == "deconv3d") {
      one_input();
      const bool de = op == "deconv3d";
      const int cin = int(checked_range(c, "cin", std::nullopt, 1, 1 << 16));
      const int cout = int(checked_range(c, "cout", std::nullopt, 1, 1 << 16));
      const int k = int(checked_range(c, "kernel", de ? std::optional<int64_t>(2) : std::nullopt, 1, 7));
      const int s = int(checked_range(c, "stride", de ? 2 : 1, 1, 2));
      const int d = int(checked_range(c, "dilation", 1, 1, 3));
      const int p = int(checked_range(c, "padding", de ? 0 : d * (k - 1) / 2, 0, 3 * 6));
      if (!de && k != 1 && k != 3 && k != 5 && k != 7) c.fail("kernel must be 1, 3, 5 or 7, not " + std::to_string(k));
      bind_input_channels(cin);
      n.op = de ? OpKind::deconv : OpKind::conv;
      n.channels = cout;
      n.geom = MapGeometry{k, s, d, p, de};
      n.relu = c.flag("relu", false);
      const bool has_bias = c.flag("bias", true);
      const HostTensor& w = de ? c.param(weights, "weight", {cin, cout, k, k, k})
                               : c.param(weights, "weight", {cout, cin, k, k, k});
      n.weights = de ? pack_deconv_weights(w.values.data(), cin, cout, k) : pack_conv_weights(w.values.data(), cout, cin, k);
      if (!de) pack_optional_weights(n, cin);
      if (has_bias) n.bias = c.param(weights, "bias", {cout}).values;
    } else if (op == "maxpool3d") {
      one_input();
      require_known_channels();
      const int k = int(checked_range(c, "kernel", 2, 1, 4));
      const int s = int(checked_range(c, "stride", 2, 1, 4));
      n.op = OpKind::maxpool;
      n.channels = in_channels(0);
      n.geom = MapGeometry{k, s, 1, 0, false};
    } else if (op == "affine" || op == "batchnorm") {
      one_input();
      require_known_channels();
      const int ch = int(checked_range(c, "channels", std::nullopt, 1, 1 << 16));
      if (ch != in_channels(0)) c.fail("channels = " + std::to_string(ch) + " but the input has " + std::to_string(in_channels(0)));
      n.op = OpKind::affine;
      n.channels = ch;
      if (op == "affine") {
        n.relu = c.flag("relu", false);
        n.scale = c.param(weights, "scale", {ch}).values;
        n.shift = c.param(weights, "shift", {ch}).values;
      } else {  // inference-mode batch norm is exactly an affine map
        const double eps = c.attr_double("eps", 1e-5);
        if (!(eps >= 0.0) || !std::isfinite(eps)) c.fail("eps must be a finite non-negative number");
        const auto& g = c.param(weights, "weight", {ch}).values;
        const auto& b = c.param(weights, "bias", {ch}).values;
        const auto& mean = c.param(weights, "running_mean", {ch}).values;
        const auto& var = c.param(weights, "running_var", {ch}).values;
        n.scale.resize(size_t(ch));
        n.shift.resize(size_t(ch));
        for (int i = 0; i < ch; ++i) {
          if (var[size_t(i)] < 0.f) c.fail("running_var is negative");
          const double sc = double(g[size_t(i)]) / std::sqrt(double(var[size_t(i)]) + eps);
          n.scale[size_t(i)] = float(sc);
          n.shift[size_t(i)] = float(double(b[size_t(i)]) - double(mean[size_t(i)]) * sc);
        }
      }
    } else if (op == "relu" || op == "softmax") {
      one_input();
      require_known_channels();
      n.op = op == "relu" ? OpKind::relu : OpKind::softmax;
      n.channels = in_channels(0);
    } else if (op == "add") {
      if (n.inputs.size() != 2) c.fail("takes two inputs, got " + std::to_string(n.inputs.size()));
      require_known_channels();
      if (in_channels(0) != in_channels(1))
        c.fail("inputs have " + std::to_string(in_channels(0)) + " and " + std::to_string(in_channels(1)) + " channels");
      n.op = OpKind::add;
      n.channels = in_channels(0);
      n.relu = c.flag("relu", false);
    } else if (op == "concat") {
      require_known_channels();
      n.op = OpKind::concat;
      for (size_t i = 0; i < n.inputs.size(); ++i) n.channels += in_channels(i);
    } else {
      c.fail("unknown op (known: conv3d, deconv3d, maxpool3d, affine, batchnorm, relu, add, concat, softmax)");
    }
    index.emplace(gn.name, int(v.size()));
    v.push_back(std::move(n));
  }
  for (int i = 0; i < m->num_inputs; ++i)
    if (v[size_t(i)].channels == 0) throw Error("graph: input '" + v[size_t(i)].name + "' is not read by any conv3d");

  // Declared parameter shapes must agree with what the nodes read.
  for (const ParamSpec& p : graph.params) {
    auto it = weights.find(p.name);
    if (it == weights.end()) throw Error("graph: parameter '" + p.name + "' is missing from the weights");
    if (it->second.shape != p.shape)
      throw Error("graph: parameter '" + p.name + "' has shape " + shape_str(it->second.shape) + ", the graph declares " +
                  shape_str(p.shape));
  }

  if (graph.outputs.empty()) throw Error("graph: no outputs");
  std::map<std::string, int> outputs;
  for (const auto& [role, node] : graph.outputs) {
    auto it = index.find(node);
    if (it == index.end()) throw Error("graph: output '" + role + "' names unknown node '" + node + "'");
    outputs[role] = it->second;
  }

  // Fusion. alias[x] = the value that now stands for x.
  const int nv = int(v.size());
  std::vector<int> alias(static_cast<size_t>(nv));
  for (int i = 0; i < nv; ++i) alias[size_t(i)] = i;
  std::vector<bool> removed(static_cast<size_t>(nv), false);
  auto resolve = [&](int x) {
    while (alias[size_t(x)] != x) x = alias[size_t(x)];
    return x;
  };
  auto is_output = [&](int x) {
    for (auto& [role, o] : outputs)
      if (resolve(o) == x) return true;
    return false;
  };
  auto consumers = [&](int x) {
    int count = 0;
    for (int i = 0; i < nv; ++i) {
      if (removed[size_t(i)]) continue;
      for (int in : v[size_t(i)].inputs) count += resolve(in) == x;
      if (v[size_t(i)].residual >= 0) count += resolve(v[size_t(i)].residual) == x;
    }
    return count;
  };
  // add(conv, earlier) -> conv with a residual.
  for (int i = m->num_inputs; i < nv; ++i) {
    CNode& a = v[size_t(i)];
    if (a.op != OpKind::add) continue;
    for (int side = 0; side < 2; ++side) {
      const int cv = resolve(a.inputs[size_t(side)]), other = resolve(a.inputs[size_t(1 - side)]);
      CNode& conv = v[size_t(cv)];
      if ((conv.op != OpKind::conv && conv.op != OpKind::deconv) || conv.relu || conv.residual >= 0) continue;
      if (other >= cv || consumers(cv) != 1 || is_output(cv)) continue;
      conv.residual = other;
      conv.relu = a.relu;
      removed[size_t(i)] = true;
      alias[size_t(i)] = cv;
      break;
    }
  }
  // relu(x) -> x with a fused ReLU.
  for (int i = m->num_inputs; i < nv; ++i) {
    CNode& r = v[size_t(i)];
    if (r.op != OpKind::relu) continue;
    const int src = resolve(r.inputs[0]);
    CNode& p = v[size_t(src)];
    const bool fusable = p.op == OpKind::conv || p.op == OpKind::deconv || p.op == OpKind::affine || p.op == OpKind::add;
    if (!fusable || consumers(src) != 1 || is_output(src)) continue;
    p.relu = true;
    removed[size_t(i)] = true;
    alias[size_t(i)] = src;
  }
  // relu(x) -> x when x is a ReLU's output already: a fused or standalone
  // ReLU, or a max pool or concat of such (SSCNet's ReLU after its concat of
  // ReLU outputs, a 256-channel copy). Those hold v > 0, +0, or (standalone
  // relu: max(v, 0)) -0 and NaN, all of which relu returns unchanged: the same
  // bits.
  std::vector<char> nonneg(static_cast<size_t>(nv), 0);
  for (int i = m->num_inputs; i < nv; ++i) {
    if (removed[size_t(i)]) continue;
    CNode& n = v[size_t(i)];
    if (n.op == OpKind::relu && nonneg[size_t(resolve(n.inputs[0]))]) {
      removed[size_t(i)] = true;
      alias[size_t(i)] = resolve(n.inputs[0]);
      continue;
    }
    bool all = !n.inputs.empty();
    for (int in : n.inputs) all = all && nonneg[size_t(resolve(in))];
    nonneg[size_t(i)] = n.op == OpKind::relu || n.relu ||
                        ((n.op == OpKind::maxpool || n.op == OpKind::concat) && all);
  }
  // Compact.
  std::vector<int> remap(static_cast<size_t>(nv), -1);
  for (int i = 0; i < nv; ++i)
    if (!removed[size_t(i)]) {
      remap[size_t(i)] = int(m->values.size());
      m->values.push_back(std::move(v[size_t(i)]));
    }
  for (CNode& n : m->values) {
    for (int& in : n.inputs) in = remap[size_t(resolve(in))];
    if (n.residual >= 0) n.residual = remap[size_t(resolve(n.residual))];
  }
  for (auto& [role, o] : outputs) m->outputs[role] = remap[size_t(resolve(o))];
  flatten_concats(*m);
  split_concat_convs(*m);
  drop_unread_concats(*m);

  for (int r = 1; r <= 3; ++r) {
    auto it = m->outputs.find("rank" + std::to_string(r));
    if (it == m->outputs.end()) continue;
    m->rank_value[size_t(r)] = it->second;
    if (m->info.taxonomy && m->values[size_t(it->second)].channels != m->info.taxonomy->num_classes[size_t(r)])
      throw Error("graph: output 'rank" + std::to_string(r) + "' has " +
                  std::to_string(m->values[size_t(it->second)].channels) + " channels, the taxonomy's rank " +
                  std::to_string(r) + " has " + std::to_string(m->info.taxonomy->num_classes[size_t(r)]) + " classes");
  }
  if (m->info.taxonomy) {
    auto it = m->outputs.find("fine");
    if (it != m->outputs.end() && m->values[size_t(it->second)].channels != m->info.taxonomy->num_classes[4])
      throw Error("graph: output 'fine' has " + std::to_string(m->values[size_t(it->second)].channels) +
                  " channels, the taxonomy has " + std::to_string(m->info.taxonomy->num_classes[4]) + " fine classes");
  }
  return m;
}

std::vector<GridDims> infer_dims(const CompiledModel& m, GridDims input) {
  std::vector<GridDims> dims(m.values.size());
  for (size_t i = 0; i < m.values.size(); ++i) {
    const CNode& n = m.values[i];
    if (n.op == OpKind::input) {
      dims[i] = input;
      continue;
    }
    const GridDims in = dims[size_t(n.inputs[0])];
    switch (n.op) {
      case OpKind::conv:
      case OpKind::deconv:
      case OpKind::maxpool: dims[i] = map_output_dims(in, n.geom); break;
      default: dims[i] = in;
    }
    for (int x : n.inputs)
      if (n.op == OpKind::add || n.op == OpKind::concat)
        if (!(dims[size_t(x)] == in))
          throw Error("graph node '" + n.name + "' (" + op_kind_name(n.op) + "): inputs have grids " + dims_text(in) +
                      " and " + dims_text(dims[size_t(x)]) + " (input grid " + dims_text(input) + ")");
    if (n.residual >= 0 && !(dims[size_t(n.residual)] == dims[i]))
      throw Error("graph node '" + n.name + "': residual grid " + dims_text(dims[size_t(n.residual)]) +
                  " differs from the output grid " + dims_text(dims[i]));
    if (dims[i].x <= 0 || dims[i].y <= 0 || dims[i].z <= 0)
      throw Error("graph node '" + n.name + "' (" + op_kind_name(n.op) + "): the input grid " + dims_text(input) +
                  " is too small (this layer's output would be empty)");
  }
  return dims;
}

}  // namespace ssc::engine
