// The graph builder, the shape checker, model_cost and build_model.
#include <algorithm>
#include <optional>
#include <set>
#include <sstream>

#include "models_common.h"
#include "ssc/formats/error.h"
#include "ssc/models.h"

namespace ssc {
namespace models {

GraphBuilder::GraphBuilder(const std::string& input, int64_t input_channels) {
  g_.inputs = {input};
  channels_[input] = input_channels;
}

int64_t GraphBuilder::channels(const std::string& tensor) const {
  auto it = channels_.find(tensor);
  if (it == channels_.end()) throw Error("model builder: unknown tensor '" + tensor + "'");
  return it->second;
}

GraphNode& GraphBuilder::add_node(const std::string& name, const std::string& op,
                                  std::vector<std::string> inputs, int64_t out_channels) {
  if (channels_.count(name)) throw Error("model builder: duplicate node name '" + name + "'");
  for (const auto& in : inputs) channels(in);  // must exist already (topological order)
  GraphNode n;
  n.name = name;
  n.op = op;
  n.inputs = std::move(inputs);
  g_.nodes.push_back(std::move(n));
  channels_[name] = out_channels;
  return g_.nodes.back();
}

void GraphBuilder::param(GraphNode& n, const std::string& suffix, std::vector<int64_t> shape) {
  const std::string full = n.name + "." + suffix;
  n.params.push_back(full);
  g_.params.push_back({full, std::move(shape)});
}

std::string GraphBuilder::conv(const std::string& name, const std::string& x, int64_t cout, ConvArgs a) {
  const int64_t cin = channels(x);
  const int64_t pad = a.padding >= 0 ? a.padding : int64_t(a.dilation) * (a.kernel - 1) / 2;
  GraphNode& n = add_node(name, "conv3d", {x}, cout);
  n.attrs = {{"cin", cin},           {"cout", cout},         {"kernel", int64_t(a.kernel)},
             {"stride", int64_t(a.stride)}, {"dilation", int64_t(a.dilation)}, {"padding", pad},
             {"bias", int64_t(a.bias)},     {"relu", int64_t(a.relu)}};
  const int64_t k = a.kernel;
  param(n, "weight", {cout, cin, k, k, k});
  if (a.bias) param(n, "bias", {cout});
  return name;
}

std::string GraphBuilder::deconv(const std::string& name, const std::string& x, int64_t cout, bool bias,
                                 bool relu_after) {
  const int64_t cin = channels(x);
  GraphNode& n = add_node(name, "deconv3d", {x}, cout);
  n.attrs = {{"cin", cin},    {"cout", cout},          {"kernel", int64_t(2)},
             {"stride", int64_t(2)}, {"bias", int64_t(bias)}, {"relu", int64_t(relu_after)}};
  param(n, "weight", {cin, cout, 2, 2, 2});
  if (bias) param(n, "bias", {cout});
  return name;
}

std::string GraphBuilder::batchnorm(const std::string& name, const std::string& x, double eps) {
  const int64_t c = channels(x);
  GraphNode& n = add_node(name, "batchnorm", {x}, c);
  n.attrs = {{"channels", c}, {"eps", eps}};
  for (const char* s : {"weight", "bias", "running_mean", "running_var"}) param(n, s, {c});
  return name;
}

std::string GraphBuilder::relu(const std::string& name, const std::string& x) {
  add_node(name, "relu", {x}, channels(x));
  return name;
}

std::string GraphBuilder::maxpool(const std::string& name, const std::string& x) {
  GraphNode& n = add_node(name, "maxpool3d", {x}, channels(x));
  n.attrs = {{"kernel", int64_t(2)}, {"stride", int64_t(2)}};
  return name;
}

std::string GraphBuilder::add(const std::string& name, const std::string& a, const std::string& b,
                              bool relu_after) {
  if (channels(a) != channels(b)) throw Error("model builder: add '" + name + "' of unequal channels");
  GraphNode& n = add_node(name, "add", {a, b}, channels(a));
  n.attrs = {{"relu", int64_t(relu_after)}};
  return name;
}

std::string GraphBuilder::concat(const std::string& name, const std::vector<std::string>& xs) {
  int64_t c = 0;
  for (const auto& x : xs) c += channels(x);
  add_node(name, "concat", xs, c);
  return name;
}

std::string GraphBuilder::softmax(const std::string& name, const std::string& x) {
  add_node(name, "softmax", {x}, channels(x));
  return name;
}

std::string GraphBuilder::preact_resblock(const std::string& name, const std::string& x, int dilation,
                                          bool first_bn) {
  const int64_t c = channels(x);
  const ConvArgs a{.kernel = 3, .dilation = dilation};
  std::string h = first_bn ? batchnorm(name + ".bn1", x) : x;
  h = relu(name + ".relu1", h);
  h = conv(name + ".conv1", h, c, a);
  h = batchnorm(name + ".bn2", h);
  h = relu(name + ".relu2", h);
  h = conv(name + ".conv2", h, c, a);
  return add(name + ".add", x, h, false);
}

}  // namespace models

// ---------------------------------------------------------------------------

namespace {

struct AttrReader {
  const std::string& what;
  const GraphNode& node;

  [[noreturn]] void bad(const std::string& msg) const {
    throw Error(what + ": node '" + node.name + "' (" + node.op + "): " + msg);
  }
  int64_t get(const std::string& key, std::optional<int64_t> dflt = std::nullopt) const {
    auto it = node.attrs.find(key);
    if (it == node.attrs.end()) {
      if (!dflt) bad("missing attribute '" + key + "'");
      return *dflt;
    }
    if (auto p = std::get_if<int64_t>(&it->second)) return *p;
    bad("attribute '" + key + "' is not an integer");
  }
  double get_double(const std::string& key, double dflt) const {
    auto it = node.attrs.find(key);
    if (it == node.attrs.end()) return dflt;
    if (auto p = std::get_if<double>(&it->second)) return *p;
    if (auto p = std::get_if<int64_t>(&it->second)) return double(*p);
    bad("attribute '" + key + "' is not a number");
  }
  int64_t flag(const std::string& key, int64_t dflt) const {
    const int64_t v = get(key, dflt);
    if (v != 0 && v != 1) bad("attribute '" + key + "' must be 0 or 1, got " + std::to_string(v));
    return v;
  }
};

std::string shape_str(const std::vector<int64_t>& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) r += (i ? "," : "") + std::to_string(s[i]);
  return r + "]";
}

std::string tshape_str(const TensorShape& t) {
  return std::to_string(t.channels) + "x" + std::to_string(t.grid.z) + "x" + std::to_string(t.grid.y) + "x" +
         std::to_string(t.grid.x);
}

constexpr int64_t kMaxChannels = 1 << 16;

}  // namespace

std::map<std::string, std::vector<int64_t>> expected_params(const GraphDef& graph) {
  std::map<std::string, std::vector<int64_t>> m;
  for (const auto& p : graph.params) m[p.name] = p.shape;
  return m;
}

std::map<std::string, TensorShape> infer_shapes(const GraphDef& graph, GridDims input_grid,
                                                const std::string& what) {
  std::map<std::string, TensorShape> shapes;
  if (graph.inputs.empty()) throw Error(what + ": graph has no input");
  if (input_grid.x <= 0 || input_grid.y <= 0 || input_grid.z <= 0)
    throw Error(what + ": input grid must be positive in every axis");
  for (const auto& in : graph.inputs) {
    if (in.empty()) throw Error(what + ": graph input with an empty name");
    if (!shapes.emplace(in, TensorShape{1, input_grid}).second)
      throw Error(what + ": graph input '" + in + "' listed twice");
  }
  std::map<std::string, const ParamSpec*> declared;
  for (const auto& p : graph.params) {
    if (!declared.emplace(p.name, &p).second) throw Error(what + ": param '" + p.name + "' listed twice");
    for (int64_t d : p.shape)
      if (d <= 0 || d > (int64_t(1) << 31))
        throw Error(what + ": param '" + p.name + "' has an invalid shape " + shape_str(p.shape));
  }
  std::set<std::string> used;

  for (const auto& n : graph.nodes) {
    const AttrReader r{what, n};
    if (n.name.empty()) r.bad("empty node name");
    if (shapes.count(n.name)) r.bad("name already used by an earlier node or input");
    std::vector<TensorShape> in;
    for (const auto& i : n.inputs) {
      auto it = shapes.find(i);
      if (it == shapes.end()) r.bad("input '" + i + "' is not a graph input or an earlier node");
      in.push_back(it->second);
    }
    auto arity = [&](size_t lo, size_t hi) {
      if (in.size() < lo || in.size() > hi)
        r.bad("expects " + (lo == hi ? std::to_string(lo) : std::to_string(lo) + "+") + " inputs, got " +
              std::to_string(in.size()));
    };
    // The params this op needs, in order, with their shapes.
    std::vector<std::pair<std::string, std::vector<int64_t>>> need;
    TensorShape out;

    if (n.op == "conv3d" || n.op == "deconv3d") {
      arity(1, 1);
      const bool de = n.op == "deconv3d";
      const int64_t cin = r.get("cin"), cout = r.get("cout");
      const int64_t k = r.get("kernel", de ? 2 : std::optional<int64_t>{});
      const int64_t s = r.get("stride", de ? 2 : 1);
      const int64_t d = de ? 1 : r.get("dilation", 1);
      const int64_t pad = de ? 0 : r.get("padding", d * (k - 1) / 2);
      const int64_t bias = r.flag("bias", 1);
      r.flag("relu", 0);
      if (cin <= 0 || cin > kMaxChannels || cout <= 0 || cout > kMaxChannels) r.bad("channel count out of range");
      if (cin != in[0].channels)
        r.bad("cin " + std::to_string(cin) + " but the input has " + std::to_string(in[0].channels) + " channels");
      if (de) {
        if (k != 2 || s != 2) r.bad("only kernel 2 stride 2 transposed convolutions are supported");
        out = {cout, {in[0].grid.x * 2, in[0].grid.y * 2, in[0].grid.z * 2}};
        need.push_back({n.name + ".weight", {cin, cout, 2, 2, 2}});
      } else {
        if (k != 1 && k != 3 && k != 5 && k != 7) r.bad("kernel must be 1, 3, 5 or 7, got " + std::to_string(k));
        if (s != 1 && s != 2) r.bad("stride must be 1 or 2, got " + std::to_string(s));
        if (d < 1 || d > 3) r.bad("dilation must be 1..3, got " + std::to_string(d));
        if (pad < 0 || pad > d * (k - 1)) r.bad("padding " + std::to_string(pad) + " out of range");
        auto dim = [&](int n_in) -> int {
          const int64_t o = (n_in + 2 * pad - d * (k - 1) - 1) / s + 1;
          if (n_in + 2 * pad - d * (k - 1) - 1 < 0) r.bad("input grid too small for the kernel");
          return int(o);
        };
        out = {cout, {dim(in[0].grid.x), dim(in[0].grid.y), dim(in[0].grid.z)}};
        need.push_back({n.name + ".weight", {cout, cin, k, k, k}});
      }
      if (bias) need.push_back({n.name + ".bias", {cout}});
    } else if (n.op == "maxpool3d") {
      arity(1, 1);
      if (r.get("kernel", 2) != 2 || r.get("stride", 2) != 2) r.bad("only 2/2 max pooling is supported");
      const GridDims g = in[0].grid;
      if (g.x < 2 || g.y < 2 || g.z < 2) r.bad("input grid too small to pool");
      out = {in[0].channels, {g.x / 2, g.y / 2, g.z / 2}};
    } else if (n.op == "batchnorm" || n.op == "affine") {
      arity(1, 1);
      const int64_t c = r.get("channels");
      if (c != in[0].channels)
        r.bad("channels " + std::to_string(c) + " but the input has " + std::to_string(in[0].channels));
      if (n.op == "batchnorm") {
        const double eps = r.get_double("eps", 1e-5);
        if (!(eps > 0.0 && eps < 1.0)) r.bad("eps must be in (0, 1)");
        for (const char* s : {"weight", "bias", "running_mean", "running_var"}) need.push_back({n.name + "." + s, {c}});
      } else {
        r.flag("relu", 0);
        for (const char* s : {"scale", "shift"}) need.push_back({n.name + "." + s, {c}});
      }
      out = in[0];
    } else if (n.op == "relu" || n.op == "softmax") {
      arity(1, 1);
      out = in[0];
    } else if (n.op == "add") {
      arity(2, 2);
      r.flag("relu", 0);
      if (!(in[0] == in[1])) r.bad("adds " + tshape_str(in[0]) + " and " + tshape_str(in[1]));
      out = in[0];
    } else if (n.op == "concat") {
      arity(1, 1 << 10);
      out = {0, in[0].grid};
      for (const auto& t : in) {
        if (!(t.grid == in[0].grid)) r.bad("concatenates grids " + tshape_str(in[0]) + " and " + tshape_str(t));
        out.channels += t.channels;
      }
    } else {
      r.bad("unknown op");
    }

    if (n.params.size() != need.size()) {
      std::string names;
      for (const auto& [nm, s] : need) names += " " + nm;
      r.bad("lists " + std::to_string(n.params.size()) + " params, the op needs " + std::to_string(need.size()) +
            ":" + names);
    }
    for (size_t i = 0; i < need.size(); ++i) {
      if (n.params[i] != need[i].first) r.bad("param " + std::to_string(i) + " is '" + n.params[i] + "', expected '" + need[i].first + "'");
      auto it = declared.find(need[i].first);
      if (it == declared.end()) r.bad("param '" + need[i].first + "' is not in the graph's param list");
      if (it->second->shape != need[i].second)
        r.bad("param '" + need[i].first + "' has shape " + shape_str(it->second->shape) + ", the op needs " +
              shape_str(need[i].second));
      if (!used.insert(need[i].first).second) r.bad("param '" + need[i].first + "' is used by two nodes");
    }
    shapes[n.name] = out;
  }
  for (const auto& p : graph.params)
    if (!used.count(p.name)) throw Error(what + ": param '" + p.name + "' is used by no node");
  if (graph.outputs.empty()) throw Error(what + ": graph has no outputs");
  for (const auto& [role, node] : graph.outputs) {
    auto it = shapes.find(node);
    if (it == shapes.end() || std::find(graph.inputs.begin(), graph.inputs.end(), node) != graph.inputs.end())
      throw Error(what + ": output '" + role + "' names '" + node + "', which is not a node");
  }
  return shapes;
}

ModelCost model_cost(const GraphDef& graph, GridDims input_grid) {
  const auto shapes = infer_shapes(graph, input_grid);
  ModelCost c;
  for (const auto& p : graph.params) {
    // Running statistics are buffers, not parameters (as in PyTorch's parameters()).
    if (p.name.ends_with(".running_mean") || p.name.ends_with(".running_var")) continue;
    int64_t n = 1;
    for (int64_t d : p.shape) n *= d;
    c.params += n;
  }
  for (const auto& n : graph.nodes) {
    if (n.op != "conv3d" && n.op != "deconv3d") continue;
    const int64_t cin = std::get<int64_t>(n.attrs.at("cin")), cout = std::get<int64_t>(n.attrs.at("cout"));
    if (n.op == "conv3d") {
      auto it = n.attrs.find("kernel");
      const int64_t k = std::get<int64_t>(it->second);
      c.flops_dense += 2 * cin * cout * k * k * k * shapes.at(n.name).grid.count();
    } else {
      // Each input voxel scatters into its 2x2x2 output block.
      c.flops_dense += 2 * cin * cout * 8 * shapes.at(n.inputs[0]).grid.count();
    }
  }
  return c;
}

int cgs_rank_classes(int rank) {
  switch (rank) {
    case 1: return 2;
    case 2: return 3;
    case 3: return 6;
    default: throw Error("CGS rank " + std::to_string(rank) + " does not exist (ranks are 1, 2, 3)");
  }
}

const std::vector<std::string>& model_architectures() {
  static const std::vector<std::string> archs = {"sscnet",     "edgenet-d",     "realtime",
                                                 "cgs-sscnet", "cgs-edgenet-d", "cgs-realtime"};
  return archs;
}

ModelSpec build_model(const std::string& arch, const ModelOptions& options) {
  const auto& archs = model_architectures();
  if (std::find(archs.begin(), archs.end(), arch) == archs.end()) {
    std::string list;
    for (const auto& a : archs) list += (list.empty() ? "" : ", ") + a;
    throw Error("unknown architecture '" + arch + "' (known: " + list + ")");
  }
  const bool cgs = arch.starts_with("cgs-");
  const std::string base = cgs ? arch.substr(4) : arch;
  ModelSpec spec;
  spec.arch = arch;
  if (cgs) {
    std::vector<int> ranks = options.cgs_ranks;
    if (ranks.empty()) throw Error(arch + ": the CGS module needs at least one rank (any subset of 1, 2, 3)");
    for (int r : ranks) cgs_rank_classes(r);  // throws for anything but 1..3
    std::sort(ranks.begin(), ranks.end());
    if (std::adjacent_find(ranks.begin(), ranks.end()) != ranks.end())
      throw Error(arch + ": CGS rank listed twice");
    spec.cgs_ranks = ranks;
  }
  const std::vector<int>* ranks = cgs ? &spec.cgs_ranks : nullptr;
  if (base == "sscnet") {
    spec.graph = models::build_sscnet_graph(ranks);
    spec.input_grid = kGrid240;
    spec.input_voxel_size = 0.02f;
    spec.truncation_voxels = 12;
    spec.tsdf_variant = TsdfVariant::sscnet;
  } else if (base == "edgenet-d") {
    spec.graph = models::build_edgenet_graph(ranks);
    spec.input_grid = kGrid240;
    spec.input_voxel_size = 0.02f;
    spec.truncation_voxels = 12;
    // EdgeNet's own preprocessing starts the TSDF at 0 (protocol section 4).
    spec.tsdf_variant = TsdfVariant::edgenet;
  } else {
    spec.graph = models::build_realtime_graph(ranks);
    spec.input_grid = kGrid60;
    spec.input_voxel_size = 0.08f;
    // Table III's 0.06 m is under one 0.08 m voxel; ssc keeps SSCNet's metric
    // margin, 0.24 m = 3 voxels (docs/models.md).
    spec.truncation_voxels = 3;
    spec.tsdf_variant = TsdfVariant::sscnet;
  }
  spec.output_grid = kGrid60;
  // Every builder is checked against its own declared shapes: a builder bug is
  // an error here rather than a wrong checkpoint later.
  const auto shapes = infer_shapes(spec.graph, spec.input_grid, arch);
  for (const auto& [role, node] : spec.graph.outputs)
    if (!(shapes.at(node).grid == spec.output_grid)) throw Error(arch + ": output '" + role + "' is not on the output grid");
  return spec;
}

}  // namespace ssc
