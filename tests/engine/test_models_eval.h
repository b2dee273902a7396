// A plain dense evaluator of ssc::GraphDef for the model tests: written from
// docs/graph.md alone, independent of the engine, so that graphs can be checked
// against PyTorch (and frozen graphs against trainable ones) on small grids.
#pragma once
#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/volume.h"

namespace ssc::test {

struct DenseTensor {
  int64_t c = 0;
  GridDims g;  // x, y, z; data is C x Z x Y x X, x fastest
  std::vector<float> v;
  DenseTensor() = default;
  DenseTensor(int64_t channels, GridDims grid)
      : c(channels), g(grid), v(size_t(channels * grid.count()), 0.0f) {}
  float& at(int64_t ch, int z, int y, int x) { return v[size_t(((ch * g.z + z) * g.y + y) * g.x + x)]; }
  float at(int64_t ch, int z, int y, int x) const { return v[size_t(((ch * g.z + z) * g.y + y) * g.x + x)]; }
};

inline int64_t ref_attr(const GraphNode& n, const std::string& k, int64_t dflt) {
  auto it = n.attrs.find(k);
  if (it == n.attrs.end()) return dflt;
  return std::get<int64_t>(it->second);
}

inline const HostTensor& ref_weight(const WeightMap& w, const std::string& name) {
  auto it = w.find(name);
  if (it == w.end()) throw std::runtime_error("reference eval: missing weight " + name);
  return it->second;
}

inline void ref_relu(DenseTensor& t) {
  for (float& x : t.v) x = std::max(x, 0.0f);
}

inline DenseTensor ref_conv3d(const GraphNode& n, const DenseTensor& in, const WeightMap& w) {
  const int64_t cin = ref_attr(n, "cin", 0), cout = ref_attr(n, "cout", 0), k = ref_attr(n, "kernel", 3);
  const int64_t s = ref_attr(n, "stride", 1), d = ref_attr(n, "dilation", 1);
  const int64_t p = ref_attr(n, "padding", d * (k - 1) / 2);
  auto od = [&](int64_t len) { return int((len + 2 * p - d * (k - 1) - 1) / s + 1); };
  DenseTensor out(cout, {od(in.g.x), od(in.g.y), od(in.g.z)});
  const HostTensor& wt = ref_weight(w, n.name + ".weight");
  const int64_t plane = int64_t(out.g.y) * out.g.x;
  for (int64_t co = 0; co < cout; ++co) {
    float* o = out.v.data() + co * out.g.count();
    if (ref_attr(n, "bias", 1)) std::fill(o, o + out.g.count(), ref_weight(w, n.name + ".bias").values[size_t(co)]);
    for (int64_t ci = 0; ci < cin; ++ci)
      for (int64_t kz = 0; kz < k; ++kz)
        for (int64_t ky = 0; ky < k; ++ky)
          for (int64_t kx = 0; kx < k; ++kx) {
            const float wv = wt.values[size_t((((co * cin + ci) * k + kz) * k + ky) * k + kx)];
            for (int oz = 0; oz < out.g.z; ++oz) {
              const int64_t iz = oz * s - p + kz * d;
              if (iz < 0 || iz >= in.g.z) continue;
              for (int oy = 0; oy < out.g.y; ++oy) {
                const int64_t iy = oy * s - p + ky * d;
                if (iy < 0 || iy >= in.g.y) continue;
                const float* src = in.v.data() + ((ci * in.g.z + iz) * in.g.y + iy) * in.g.x;
                float* dst = o + oz * plane + int64_t(oy) * out.g.x;
                for (int ox = 0; ox < out.g.x; ++ox) {
                  const int64_t ix = ox * s - p + kx * d;
                  if (ix >= 0 && ix < in.g.x) dst[ox] += wv * src[ix];
                }
              }
            }
          }
  }
  if (ref_attr(n, "relu", 0)) ref_relu(out);
  return out;
}

inline DenseTensor ref_deconv3d(const GraphNode& n, const DenseTensor& in, const WeightMap& w) {
  const int64_t cin = ref_attr(n, "cin", 0), cout = ref_attr(n, "cout", 0);
  DenseTensor out(cout, {in.g.x * 2, in.g.y * 2, in.g.z * 2});
  const HostTensor& wt = ref_weight(w, n.name + ".weight");
  for (int64_t co = 0; co < cout; ++co) {
    const float b = ref_attr(n, "bias", 1) ? ref_weight(w, n.name + ".bias").values[size_t(co)] : 0.0f;
    for (int z = 0; z < out.g.z; ++z)
      for (int y = 0; y < out.g.y; ++y)
        for (int x = 0; x < out.g.x; ++x) {
          float acc = b;
          for (int64_t ci = 0; ci < cin; ++ci)
            acc += in.at(ci, z / 2, y / 2, x / 2) *
                   wt.values[size_t((((ci * cout + co) * 2 + z % 2) * 2 + y % 2) * 2 + x % 2)];
          out.at(co, z, y, x) = acc;
        }
  }
  if (ref_attr(n, "relu", 0)) ref_relu(out);
  return out;
}

// Every node's output for input `tsdf` (1 channel). Returns the output roles.
inline std::map<std::string, DenseTensor> ref_run(const GraphDef& g, const WeightMap& w, const DenseTensor& tsdf) {
  std::map<std::string, DenseTensor> t;
  t[g.inputs.at(0)] = tsdf;
  for (const auto& n : g.nodes) {
    const DenseTensor& a = t.at(n.inputs.at(0));
    DenseTensor out;
    if (n.op == "conv3d") {
      out = ref_conv3d(n, a, w);
    } else if (n.op == "deconv3d") {
      out = ref_deconv3d(n, a, w);
    } else if (n.op == "maxpool3d") {
      out = DenseTensor(a.c, {a.g.x / 2, a.g.y / 2, a.g.z / 2});
      for (int64_t c = 0; c < a.c; ++c)
        for (int z = 0; z < out.g.z; ++z)
          for (int y = 0; y < out.g.y; ++y)
            for (int x = 0; x < out.g.x; ++x) {
              float m = -INFINITY;
              for (int i = 0; i < 8; ++i) m = std::max(m, a.at(c, 2 * z + (i >> 2), 2 * y + ((i >> 1) & 1), 2 * x + (i & 1)));
              out.at(c, z, y, x) = m;
            }
    } else if (n.op == "batchnorm" || n.op == "affine") {
      out = a;
      const int64_t vox = a.g.count();
      for (int64_t c = 0; c < a.c; ++c) {
        double scale, shift;
        if (n.op == "batchnorm") {
          const double eps = std::get<double>(n.attrs.at("eps"));
          const double inv = 1.0 / std::sqrt(double(ref_weight(w, n.name + ".running_var").values[size_t(c)]) + eps);
          scale = ref_weight(w, n.name + ".weight").values[size_t(c)] * inv;
          shift = ref_weight(w, n.name + ".bias").values[size_t(c)] -
                  ref_weight(w, n.name + ".running_mean").values[size_t(c)] * scale;
        } else {
          scale = ref_weight(w, n.name + ".scale").values[size_t(c)];
          shift = ref_weight(w, n.name + ".shift").values[size_t(c)];
        }
        for (int64_t i = 0; i < vox; ++i) {
          float& x = out.v[size_t(c * vox + i)];
          x = float(x * scale + shift);
        }
      }
      if (ref_attr(n, "relu", 0)) ref_relu(out);
    } else if (n.op == "relu") {
      out = a;
      ref_relu(out);
    } else if (n.op == "add") {
      out = a;
      const DenseTensor& b = t.at(n.inputs.at(1));
      for (size_t i = 0; i < out.v.size(); ++i) out.v[i] += b.v[i];
      if (ref_attr(n, "relu", 0)) ref_relu(out);
    } else if (n.op == "concat") {
      int64_t c = 0;
      for (const auto& in : n.inputs) c += t.at(in).c;
      out = DenseTensor(c, a.g);
      size_t off = 0;
      for (const auto& in : n.inputs) {
        const auto& src = t.at(in).v;
        std::copy(src.begin(), src.end(), out.v.begin() + long(off));
        off += src.size();
      }
    } else if (n.op == "softmax") {
      out = a;
      const int64_t vox = a.g.count();
      for (int64_t i = 0; i < vox; ++i) {
        double m = -INFINITY, sum = 0;
        for (int64_t c = 0; c < a.c; ++c) m = std::max(m, double(a.v[size_t(c * vox + i)]));
        for (int64_t c = 0; c < a.c; ++c) sum += std::exp(double(a.v[size_t(c * vox + i)]) - m);
        for (int64_t c = 0; c < a.c; ++c)
          out.v[size_t(c * vox + i)] = float(std::exp(double(a.v[size_t(c * vox + i)]) - m) / sum);
      }
    } else {
      throw std::runtime_error("reference eval: unknown op " + n.op);
    }
    t[n.name] = std::move(out);
  }
  std::map<std::string, DenseTensor> roles;
  for (const auto& [role, node] : g.outputs) roles[role] = t.at(node);
  return roles;
}

}  // namespace ssc::test
