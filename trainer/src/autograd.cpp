// The training graph executor (autograd.h).
#include "autograd.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <optional>
#include <type_traits>

#include "dist.h"
#include "fast_conv.h"
#include "ssc/formats/error.h"
#include "tensor/coord_set.h"

namespace ssc::train {

using engine::CoordSet;
using engine::CoordSetPtr;
using engine::MapGeometry;

// ---- ParamTable --------------------------------------------------------------

template <class T>
ParamTable<T> ParamTable<T>::zeros_like(const GraphDef& graph) {
  ParamTable t;
  for (const auto& p : graph.params) {
    int64_t n = 1;
    for (int64_t d : p.shape) n *= d;
    t.index[p.name] = int(t.names.size());
    t.names.push_back(p.name);
    t.shapes.push_back(p.shape);
    t.values.emplace_back(size_t(n), T(0));
  }
  return t;
}

template <class T>
int ParamTable<T>::find(const std::string& name) const {
  auto it = index.find(name);
  return it == index.end() ? -1 : it->second;
}

template <class T>
int ParamTable<T>::at(const std::string& name) const {
  const int i = find(name);
  if (i < 0) throw Error("trainer: graph lacks parameter '" + name + "'");
  return i;
}

template <class T>
bool ParamTable<T>::trainable(size_t i) const {
  const std::string& n = names[i];
  return !(n.ends_with(".running_mean") || n.ends_with(".running_var"));
}

template <class T>
WeightMap ParamTable<T>::to_weights() const {
  WeightMap w;
  for (size_t i = 0; i < names.size(); ++i) {
    HostTensor h;
    h.shape = shapes[i];
    h.values.assign(values[i].begin(), values[i].end());
    w[names[i]] = std::move(h);
  }
  return w;
}

template <class T>
ParamTable<T> ParamTable<T>::from_weights(const GraphDef& graph, const WeightMap& w) {
  ParamTable t = zeros_like(graph);
  for (size_t i = 0; i < t.names.size(); ++i) {
    auto it = w.find(t.names[i]);
    if (it == w.end()) throw Error("trainer: weights lack '" + t.names[i] + "'");
    if (it->second.values.size() != t.values[i].size())
      throw Error("trainer: weight '" + t.names[i] + "' has " + std::to_string(it->second.values.size()) +
                  " values, the graph needs " + std::to_string(t.values[i].size()));
    for (size_t e = 0; e < t.values[i].size(); ++e) t.values[i][e] = T(it->second.values[e]);
  }
  return t;
}

// ---- graph ------------------------------------------------------------------------

namespace {

enum class Op { input, conv, deconv, maxpool, batchnorm, affine, relu, add, concat, softmax };

int64_t attr(const GraphNode& n, const std::string& key, std::optional<int64_t> dflt = std::nullopt) {
  auto it = n.attrs.find(key);
  if (it == n.attrs.end()) {
    if (!dflt) throw Error("trainer: node '" + n.name + "' lacks attribute '" + key + "'");
    return *dflt;
  }
  if (auto p = std::get_if<int64_t>(&it->second)) return *p;
  throw Error("trainer: node '" + n.name + "': attribute '" + key + "' is not an integer");
}

double attr_double(const GraphNode& n, const std::string& key, double dflt) {
  auto it = n.attrs.find(key);
  if (it == n.attrs.end()) return dflt;
  if (auto p = std::get_if<double>(&it->second)) return *p;
  if (auto p = std::get_if<int64_t>(&it->second)) return double(*p);
  throw Error("trainer: node '" + n.name + "': attribute '" + key + "' is not a number");
}

// Elementwise loops over a batch, in fixed 16 Ki-element blocks (each element
// is independent, so the split cannot change any result).
template <class F>
void parallel_elements(size_t count, int threads, F&& body) {
  const int64_t blocks = int64_t((count + 16383) / 16384);
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && blocks > 1)
  for (int64_t b = 0; b < blocks; ++b) {
    const size_t e0 = size_t(b) * 16384, e1 = std::min(count, e0 + 16384);
    body(e0, e1);
  }
}

}  // namespace

template <class T>
struct TrainGraph<T>::Impl {
  struct Node {
    std::string name;
    Op op = Op::input;
    std::vector<int> inputs;
    int channels = 0;
    GridDims dims;
    bool relu = false;
    int cin = 0, K = 1;
    int w = -1, b = -1, rm = -1, rv = -1;  // param indices
    double eps = 1e-5;
    std::shared_ptr<const KernelMap> fmap, bmap;
    // kept by forward for backward
    std::vector<uint8_t> arg;
    std::vector<double> mean, invstd;
    double bn_count = 0;  // values per channel of the global batch (synchronised batch norm)
    std::vector<T> packed;  // conv/deconv packed weights of this forward
  };
  std::vector<Node> nodes;  // graph inputs first
  std::map<std::string, int> by_name;
  std::map<std::string, int> outputs;
  std::vector<Batch<T>> act, grad;
  // Buffer arena: freed activations and gradients go back here and are handed
  // out again (best fit by capacity), so steady-state steps allocate nothing
  // (fresh allocations and their first-touch page faults are slow on these VMs).
  std::vector<std::vector<T>> pool;
  Batch<T> make(int bn, int64_t rows, int c) {
    const size_t need = size_t(bn) * size_t(rows) * size_t(c);
    size_t best = pool.size();
    for (size_t i = 0; i < pool.size(); ++i)
      if (pool[i].capacity() >= need && (best == pool.size() || pool[i].capacity() < pool[best].capacity())) best = i;
    Batch<T> b;
    b.n = bn;
    b.rows = rows;
    b.c = c;
    if (best < pool.size()) {
      b.v = std::move(pool[best]);
      pool[best] = std::move(pool.back());
      pool.pop_back();
    }
    // No zero fill: every op writes all of its output (conv tiles cover every
    // row, the elementwise ops every element), so recycled contents are never read.
    b.v.resize(need);
    return b;
  }
  void release(Batch<T>& b) {
    if (b.v.capacity() > 0) pool.push_back(std::move(b.v));
    b = Batch<T>();
  }
  int n = 0;
  BnMode mode = BnMode::train;
};

template <class T>
TrainGraph<T>::TrainGraph(const GraphDef& g, GridDims input_grid) : impl_(std::make_unique<Impl>()) {
  auto& I = *impl_;
  const ParamTable<T> names = ParamTable<T>::zeros_like(g);
  std::map<int64_t, CoordSetPtr> sets;
  auto set_of = [&](GridDims d) {
    const int64_t key = (int64_t(d.z) << 42) | (int64_t(d.y) << 21) | int64_t(d.x);
    auto it = sets.find(key);
    if (it != sets.end()) return it->second;
    return sets[key] = CoordSet::full(d);
  };
  if (g.inputs.size() != 1) throw Error("trainer: graph must have exactly one input");
  {
    typename Impl::Node in;
    in.name = g.inputs[0];
    in.channels = 1;
    in.dims = input_grid;
    I.by_name[in.name] = 0;
    I.nodes.push_back(std::move(in));
  }
  for (const auto& gn : g.nodes) {
    typename Impl::Node nd;
    nd.name = gn.name;
    for (const auto& in : gn.inputs) {
      auto it = I.by_name.find(in);
      if (it == I.by_name.end()) throw Error("trainer: node '" + gn.name + "' reads unknown '" + in + "'");
      nd.inputs.push_back(it->second);
    }
    if (nd.inputs.empty()) throw Error("trainer: node '" + gn.name + "' has no input");
    const auto& x = I.nodes[size_t(nd.inputs[0])];
    auto param = [&](const std::string& suffix) { return names.at(gn.name + "." + suffix); };
    if (gn.op == "conv3d" || gn.op == "deconv3d") {
      const bool de = gn.op == "deconv3d";
      nd.op = de ? Op::deconv : Op::conv;
      MapGeometry geo;
      geo.kernel = int(attr(gn, "kernel", de ? 2 : std::optional<int64_t>{}));
      geo.stride = int(attr(gn, "stride", de ? 2 : 1));
      geo.dilation = int(attr(gn, "dilation", 1));
      geo.padding = int(attr(gn, "padding", de ? 0 : int64_t(geo.dilation) * (geo.kernel - 1) / 2));
      geo.transposed = de;
      nd.cin = int(attr(gn, "cin"));
      nd.channels = int(attr(gn, "cout"));
      nd.relu = attr(gn, "relu", 0) != 0;
      if (nd.cin != x.channels)
        throw Error("trainer: node '" + gn.name + "' expects " + std::to_string(nd.cin) + " input channels, gets " +
                    std::to_string(x.channels));
      nd.K = geo.volume();
      nd.dims = engine::map_output_dims(x.dims, geo);
      if (nd.dims.count() <= 0) throw Error("trainer: node '" + gn.name + "' has an empty output grid");
      nd.w = param("weight");
      nd.b = attr(gn, "bias", 1) ? param("bias") : -1;
      nd.fmap = std::make_shared<KernelMap>(set_of(x.dims), set_of(nd.dims), geo);
      MapGeometry back = geo;
      back.transposed = !de;
      nd.bmap = std::make_shared<KernelMap>(set_of(nd.dims), set_of(x.dims), back);
    } else if (gn.op == "maxpool3d") {
      nd.op = Op::maxpool;
      MapGeometry geo;
      geo.kernel = int(attr(gn, "kernel", 2));
      geo.stride = int(attr(gn, "stride", 2));
      if (geo.kernel > 6) throw Error("trainer: node '" + gn.name + "': pooling kernel above 6 is not supported");
      nd.channels = x.channels;
      nd.K = geo.volume();
      nd.dims = engine::map_output_dims(x.dims, geo);
      if (nd.dims.count() <= 0) throw Error("trainer: node '" + gn.name + "' has an empty output grid");
      nd.fmap = std::make_shared<KernelMap>(set_of(x.dims), set_of(nd.dims), geo);
      MapGeometry back = geo;
      back.transposed = true;
      nd.bmap = std::make_shared<KernelMap>(set_of(nd.dims), set_of(x.dims), back);
    } else if (gn.op == "batchnorm") {
      nd.op = Op::batchnorm;
      nd.channels = x.channels;
      nd.dims = x.dims;
      nd.eps = attr_double(gn, "eps", 1e-5);
      nd.w = param("weight");
      nd.b = param("bias");
      nd.rm = param("running_mean");
      nd.rv = param("running_var");
    } else if (gn.op == "affine") {
      nd.op = Op::affine;
      nd.channels = x.channels;
      nd.dims = x.dims;
      nd.relu = attr(gn, "relu", 0) != 0;
      nd.w = param("scale");
      nd.b = param("shift");
    } else if (gn.op == "relu" || gn.op == "softmax") {
      nd.op = gn.op == "relu" ? Op::relu : Op::softmax;
      nd.channels = x.channels;
      nd.dims = x.dims;
    } else if (gn.op == "add") {
      nd.op = Op::add;
      if (nd.inputs.size() != 2) throw Error("trainer: add '" + gn.name + "' needs two inputs");
      const auto& y = I.nodes[size_t(nd.inputs[1])];
      if (y.channels != x.channels || !(y.dims == x.dims))
        throw Error("trainer: add '" + gn.name + "' of tensors of different shapes");
      nd.channels = x.channels;
      nd.dims = x.dims;
      nd.relu = attr(gn, "relu", 0) != 0;
    } else if (gn.op == "concat") {
      nd.op = Op::concat;
      nd.dims = x.dims;
      for (int in : nd.inputs) {
        if (!(I.nodes[size_t(in)].dims == x.dims)) throw Error("trainer: concat '" + gn.name + "' of different grids");
        nd.channels += I.nodes[size_t(in)].channels;
      }
    } else {
      throw Error("trainer: node '" + gn.name + "': op '" + gn.op + "' has no training implementation");
    }
    if (I.by_name.count(nd.name)) throw Error("trainer: duplicate node name '" + nd.name + "'");
    I.by_name[nd.name] = int(I.nodes.size());
    I.nodes.push_back(std::move(nd));
  }
  for (const auto& [role, node] : g.outputs) {
    auto it = I.by_name.find(node);
    if (it == I.by_name.end()) throw Error("trainer: output '" + role + "' names unknown node '" + node + "'");
    I.outputs[role] = it->second;
  }
}

template <class T>
TrainGraph<T>::~TrainGraph() = default;

template <class T>
GridDims TrainGraph<T>::input_grid() const {
  return impl_->nodes[0].dims;
}

template <class T>
GridDims TrainGraph<T>::grid_of(const std::string& role) const {
  auto it = impl_->outputs.find(role);
  if (it == impl_->outputs.end()) throw Error("trainer: model has no output '" + role + "'");
  return impl_->nodes[size_t(it->second)].dims;
}

template <class T>
int TrainGraph<T>::channels_of(const std::string& role) const {
  auto it = impl_->outputs.find(role);
  if (it == impl_->outputs.end()) throw Error("trainer: model has no output '" + role + "'");
  return impl_->nodes[size_t(it->second)].channels;
}

template <class T>
std::vector<std::string> TrainGraph<T>::output_roles() const {
  std::vector<std::string> r;
  for (const auto& [role, v] : impl_->outputs) r.push_back(role);
  return r;
}

template <class T>
const Batch<T>& TrainGraph<T>::output(const std::string& role) const {
  auto it = impl_->outputs.find(role);
  if (it == impl_->outputs.end()) throw Error("trainer: model has no output '" + role + "'");
  const auto& a = impl_->act[size_t(it->second)];
  if (a.v.empty()) throw Error("trainer: output '" + role + "' is not available (no forward pass since backward)");
  return a;
}

template <class T>
dist::Reducer TrainGraph<T>::reducer() const {
  const dist::Comm* c = comm_;
  return [c](double* v, size_t count) { c->allreduce_sum(v, count); };
}

template <class T>
void TrainGraph<T>::forward(const T* input, int n, ParamTable<T>& p, BnMode mode, bool update_running) {
  auto& I = *impl_;
  if (n < 1) throw Error("trainer: batch must hold at least one sample");
  const int th = threads_;
  I.n = n;
  I.mode = mode;
  for (auto& a : I.act) I.release(a);
  for (auto& g : I.grad) I.release(g);
  I.act.resize(I.nodes.size());
  I.grad.resize(I.nodes.size());
  {
    Batch<T>& in = I.act[0];
    in = I.make(n, I.nodes[0].dims.count(), 1);
    std::memcpy(in.v.data(), input, sizeof(T) * in.v.size());
  }
  for (size_t i = 1; i < I.nodes.size(); ++i) {
    auto& nd = I.nodes[i];
    const Batch<T>& x = I.act[size_t(nd.inputs[0])];
    Batch<T> y = I.make(n, nd.dims.count(), nd.channels);
    switch (nd.op) {
      case Op::conv:
      case Op::deconv: {
        nd.packed.resize(p.values[size_t(nd.w)].size());
        if (nd.op == Op::conv) pack_conv(p.values[size_t(nd.w)].data(), nd.channels, nd.cin, nd.K, nd.packed.data());
        else pack_deconv(p.values[size_t(nd.w)].data(), nd.cin, nd.channels, nd.K, nd.packed.data());
        const T* bias = nd.b >= 0 ? p.values[size_t(nd.b)].data() : nullptr;
        if constexpr (std::is_same_v<T, float>) {
          fast_conv_forward(*nd.fmap, x, nd.packed.data(), bias, nd.relu, y, th);
        } else {  // double: the reference path (gradient checks)
          conv_forward(*nd.fmap, x, nd.packed.data(), bias, y, th);
          if (nd.relu) relu_forward_inplace(y, th);
        }
        break;
      }
      case Op::maxpool:
        maxpool_forward(*nd.fmap, x, y, nd.arg, th);
        break;
      case Op::batchnorm: {
        const T* g = p.values[size_t(nd.w)].data();
        const T* b = p.values[size_t(nd.b)].data();
        if (mode == BnMode::train) {
          std::vector<double> var_unbiased;
          if (comm_ && comm_->distributed())
            dist::sync_batchnorm_forward(x, g, b, nd.eps, y, nd.mean, nd.invstd, var_unbiased, nd.bn_count,
                                         reducer(), th);
          else
            batchnorm_train_forward(x, g, b, nd.eps, y, nd.mean, nd.invstd, var_unbiased, th);
          if (update_running) {
            auto& rm = p.values[size_t(nd.rm)];
            auto& rv = p.values[size_t(nd.rv)];
            for (int c = 0; c < nd.channels; ++c) {
              rm[size_t(c)] = T(0.9 * double(rm[size_t(c)]) + 0.1 * nd.mean[size_t(c)]);
              rv[size_t(c)] = T(0.9 * double(rv[size_t(c)]) + 0.1 * var_unbiased[size_t(c)]);
            }
          }
        } else {
          batchnorm_eval_forward(x, g, b, p.values[size_t(nd.rm)].data(), p.values[size_t(nd.rv)].data(), nd.eps, y,
                                 th);
        }
        break;
      }
      case Op::affine:
        affine_forward(x, p.values[size_t(nd.w)].data(), p.values[size_t(nd.b)].data(), y, th);
        if (nd.relu) relu_forward_inplace(y, th);
        break;
      case Op::relu:
        parallel_elements(y.v.size(), th, [&](size_t e0, size_t e1) {
          for (size_t e = e0; e < e1; ++e) y.v[e] = std::max(x.v[e], T(0));
        });
        break;
      case Op::softmax:
        softmax_forward(x, y, th);
        break;
      case Op::add: {
        const Batch<T>& b = I.act[size_t(nd.inputs[1])];
        parallel_elements(y.v.size(), th, [&](size_t e0, size_t e1) {
          for (size_t e = e0; e < e1; ++e) y.v[e] = x.v[e] + b.v[e];
        });
        if (nd.relu) relu_forward_inplace(y, th);
        break;
      }
      case Op::concat: {
        int off = 0;
        for (int in : nd.inputs) {
          const Batch<T>& part = I.act[size_t(in)];
          const int64_t total = int64_t(n) * y.rows;
          parallel_elements(size_t(total), th, [&](size_t r0, size_t r1) {
            for (int64_t r = int64_t(r0); r < int64_t(r1); ++r)
              std::memcpy(y.v.data() + r * y.c + off, part.v.data() + r * part.c, sizeof(T) * size_t(part.c));
          });
          off += part.c;
        }
        break;
      }
      case Op::input:
        break;
    }
    I.act[i] = std::move(y);
  }
}

template <class T>
void TrainGraph<T>::backward(const std::map<std::string, const Batch<T>*>& doutputs, const ParamTable<T>& p,
                             ParamTable<T>& grads) {
  auto& I = *impl_;
  const int th = threads_;
  if (I.act.empty() || I.act[0].v.empty()) throw Error("trainer: backward without a forward pass");
  if (grads.size() != p.size()) grads = p;
  for (auto& g : grads.values) std::fill(g.begin(), g.end(), T(0));
  for (const auto& [role, d] : doutputs) {
    auto it = I.outputs.find(role);
    if (it == I.outputs.end()) throw Error("trainer: model has no output '" + role + "'");
    const Batch<T>& a = I.act[size_t(it->second)];
    if (!d || d->v.size() != a.v.size()) throw Error("trainer: gradient of output '" + role + "' has the wrong size");
    auto& g = I.grad[size_t(it->second)];
    if (g.v.empty()) {
      g = I.make(d->n, d->rows, d->c);
      parallel_elements(g.v.size(), th, [&](size_t e0, size_t e1) {
        std::copy(d->v.begin() + ptrdiff_t(e0), d->v.begin() + ptrdiff_t(e1), g.v.begin() + ptrdiff_t(e0));
      });
    } else
      parallel_elements(g.v.size(), th, [&](size_t e0, size_t e1) {
        for (size_t e = e0; e < e1; ++e) g.v[e] += d->v[e];
      });
  }
  auto accumulate = [&](int v, Batch<T>&& d) {
    if (v == 0) return;  // the graph input needs no gradient
    auto& g = I.grad[size_t(v)];
    if (g.v.empty()) {
      g = std::move(d);
    } else {
      parallel_elements(g.v.size(), th, [&](size_t e0, size_t e1) {
        for (size_t e = e0; e < e1; ++e) g.v[e] += d.v[e];
      });
      I.release(d);
    }
  };
  for (size_t i = I.nodes.size() - 1; i >= 1; --i) {
    auto& nd = I.nodes[i];
    Batch<T> dy = std::move(I.grad[i]);
    if (dy.v.empty()) {  // nothing flows back through this node
      I.release(I.act[i]);
      continue;
    }
    const Batch<T>& y = I.act[i];
    const int x0 = nd.inputs[0];
    const Batch<T>& x = I.act[size_t(x0)];
    switch (nd.op) {
      case Op::conv:
      case Op::deconv: {
        if (nd.relu) relu_backward_inplace(y, dy, th);
        std::vector<T> dpacked(nd.packed.size());
        std::vector<T> dbias(size_t(nd.channels));
        if constexpr (std::is_same_v<T, float>)
          fast_conv_backward_weights(*nd.fmap, *nd.bmap, x, dy, dpacked.data(), nd.b >= 0 ? dbias.data() : nullptr, th);
        else
          conv_backward_weights(*nd.fmap, x, dy, dpacked.data(), nd.b >= 0 ? dbias.data() : nullptr, th);
        if (nd.op == Op::conv) unpack_conv(dpacked.data(), nd.channels, nd.cin, nd.K, grads.values[size_t(nd.w)].data());
        else unpack_deconv(dpacked.data(), nd.cin, nd.channels, nd.K, grads.values[size_t(nd.w)].data());
        if (nd.b >= 0) grads.values[size_t(nd.b)] = dbias;
        if (x0 != 0) {
          std::vector<T> wt(nd.packed.size());
          transpose_packed(nd.packed.data(), nd.K, nd.cin, nd.channels, wt.data());
          Batch<T> dx = I.make(I.n, x.rows, nd.cin);
          if constexpr (std::is_same_v<T, float>)
            fast_conv_forward(*nd.bmap, dy, wt.data(), nullptr, false, dx, th);
          else
            conv_forward(*nd.bmap, dy, wt.data(), static_cast<const T*>(nullptr), dx, th);
          accumulate(x0, std::move(dx));
        }
        break;
      }
      case Op::maxpool: {
        Batch<T> dx = I.make(I.n, x.rows, x.c);
        maxpool_backward(*nd.bmap, dy, nd.arg, dx, th);
        accumulate(x0, std::move(dx));
        break;
      }
      case Op::batchnorm: {
        Batch<T> dx = I.make(I.n, x.rows, x.c);
        const T* g = p.values[size_t(nd.w)].data();
        if (I.mode == BnMode::train) {
          if (comm_ && comm_->distributed())
            dist::sync_batchnorm_backward(x, dy, g, nd.mean, nd.invstd, nd.bn_count, dx,
                                          grads.values[size_t(nd.w)].data(), grads.values[size_t(nd.b)].data(),
                                          reducer(), th);
          else
            batchnorm_train_backward(x, dy, g, nd.mean, nd.invstd, dx, grads.values[size_t(nd.w)].data(),
                                     grads.values[size_t(nd.b)].data(), th);
        } else {
          // Evaluation mode is an affine map of the input.
          std::vector<T> a(size_t(x.c));
          std::vector<double> mean(size_t(x.c)), invstd(size_t(x.c));
          const auto& rm = p.values[size_t(nd.rm)];
          const auto& rv = p.values[size_t(nd.rv)];
          for (int c = 0; c < x.c; ++c) {
            invstd[size_t(c)] = 1.0 / std::sqrt(double(rv[size_t(c)]) + nd.eps);
            a[size_t(c)] = T(double(g[c]) * invstd[size_t(c)]);
          }
          Batch<T> xhat = I.make(I.n, x.rows, x.c);
          for (size_t e = 0; e < x.v.size(); ++e) {
            const size_t c = e % size_t(x.c);
            xhat.v[e] = T((double(x.v[e]) - double(rm[c])) * invstd[c]);
          }
          affine_backward(xhat, dy, a.data(), dx, grads.values[size_t(nd.w)].data(), grads.values[size_t(nd.b)].data(),
                          th);
          I.release(xhat);
        }
        accumulate(x0, std::move(dx));
        break;
      }
      case Op::affine: {
        if (nd.relu) relu_backward_inplace(y, dy, th);
        Batch<T> dx = I.make(I.n, x.rows, x.c);
        affine_backward(x, dy, p.values[size_t(nd.w)].data(), dx, grads.values[size_t(nd.w)].data(),
                        grads.values[size_t(nd.b)].data(), th);
        accumulate(x0, std::move(dx));
        break;
      }
      case Op::relu:
        relu_backward_inplace(y, dy, th);
        accumulate(x0, std::move(dy));
        break;
      case Op::softmax: {
        Batch<T> dx = I.make(I.n, x.rows, x.c);
        softmax_backward(y, dy, dx, th);
        accumulate(x0, std::move(dx));
        break;
      }
      case Op::add: {
        if (nd.relu) relu_backward_inplace(y, dy, th);
        Batch<T> copy = I.make(dy.n, dy.rows, dy.c);
        parallel_elements(dy.v.size(), th, [&](size_t e0, size_t e1) {
          std::copy(dy.v.begin() + ptrdiff_t(e0), dy.v.begin() + ptrdiff_t(e1), copy.v.begin() + ptrdiff_t(e0));
        });
        accumulate(nd.inputs[1], std::move(copy));
        accumulate(x0, std::move(dy));
        break;
      }
      case Op::concat: {
        int off = 0;
        const int64_t total = int64_t(I.n) * dy.rows;
        for (int in : nd.inputs) {
          const int c = I.nodes[size_t(in)].channels;
          Batch<T> part = I.make(I.n, dy.rows, c);
          parallel_elements(size_t(total), th, [&](size_t r0, size_t r1) {
            for (int64_t r = int64_t(r0); r < int64_t(r1); ++r)
              std::memcpy(part.v.data() + r * c, dy.v.data() + r * dy.c + off, sizeof(T) * size_t(c));
          });
          accumulate(in, std::move(part));
          off += c;
        }
        break;
      }
      case Op::input:
        break;
    }
    I.release(dy);        // moved-from (empty) when it was passed on
    I.release(I.act[i]);  // every consumer of this value is done
  }
  I.release(I.act[0]);
}

template class TrainGraph<float>;
template class TrainGraph<double>;
template struct ParamTable<float>;
template struct ParamTable<double>;

}  // namespace ssc::train
