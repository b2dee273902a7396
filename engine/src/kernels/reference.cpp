#include "kernels/reference.h"

#include <algorithm>
#include <cmath>

#include "ssc/formats/error.h"

namespace ssc::engine::reference {

SparseTensor conv3d(const SparseTensor& in, const CoordSetPtr& out_set, const float* weight, const float* bias,
                    int cout, int kernel, int stride, int dilation, int padding, bool relu) {
  const int cin = in.channels;
  SparseTensor out(out_set, cout);
  std::vector<double> acc(static_cast<size_t>(cout));
  for (int64_t o = 0; o < out.rows(); ++o) {
    const Coord c = out_set->coord(o);
    for (int co = 0; co < cout; ++co) acc[size_t(co)] = bias ? bias[co] : 0.0;
    for (int kz = 0; kz < kernel; ++kz)
      for (int ky = 0; ky < kernel; ++ky)
        for (int kx = 0; kx < kernel; ++kx) {
          const int32_t r = in.set->find(c.x * stride - padding + kx * dilation, c.y * stride - padding + ky * dilation,
                                         c.z * stride - padding + kz * dilation);
          if (r < 0) continue;
          const int k = (kz * kernel + ky) * kernel + kx;
          for (int co = 0; co < cout; ++co)
            for (int ci = 0; ci < cin; ++ci)
              acc[size_t(co)] += double(in.row(r)[ci]) *
                                 double(weight[((int64_t(co) * cin + ci) * kernel * kernel * kernel) + k]);
        }
    for (int co = 0; co < cout; ++co) {
      const float v = float(acc[size_t(co)]);
      out.row(o)[co] = relu ? std::max(v, 0.f) : v;
    }
  }
  return out;
}

SparseTensor deconv3d(const SparseTensor& in, const CoordSetPtr& out_set, const float* weight, const float* bias,
                      int cout, int kernel, int stride, int dilation, int padding, bool relu) {
  const int cin = in.channels;
  const int K = kernel * kernel * kernel;
  std::vector<double> acc(size_t(out_set->size()) * size_t(cout));
  for (int64_t o = 0; o < out_set->size(); ++o)
    for (int co = 0; co < cout; ++co) acc[size_t(o * cout + co)] = bias ? bias[co] : 0.0;
  for (int64_t i = 0; i < in.rows(); ++i) {
    const Coord c = in.set->coord(i);
    for (int kz = 0; kz < kernel; ++kz)
      for (int ky = 0; ky < kernel; ++ky)
        for (int kx = 0; kx < kernel; ++kx) {
          const int32_t o = out_set->find(c.x * stride - padding + kx * dilation, c.y * stride - padding + ky * dilation,
                                          c.z * stride - padding + kz * dilation);
          if (o < 0) continue;
          const int k = (kz * kernel + ky) * kernel + kx;
          for (int ci = 0; ci < cin; ++ci)
            for (int co = 0; co < cout; ++co)
              acc[size_t(int64_t(o) * cout + co)] +=
                  double(in.row(i)[ci]) * double(weight[(int64_t(ci) * cout + co) * K + k]);
        }
  }
  SparseTensor out(out_set, cout);
  for (size_t e = 0; e < acc.size(); ++e) {
    const float v = float(acc[e]);
    out.features[e] = relu ? std::max(v, 0.f) : v;
  }
  return out;
}

SparseTensor maxpool3d(const SparseTensor& in, const CoordSetPtr& out_set, int kernel, int stride) {
  SparseTensor out(out_set, in.channels);
  for (int64_t o = 0; o < out.rows(); ++o) {
    const Coord c = out_set->coord(o);
    for (int ch = 0; ch < in.channels; ++ch) {
      bool any = false;
      float m = 0.f;
      for (int kz = 0; kz < kernel; ++kz)
        for (int ky = 0; ky < kernel; ++ky)
          for (int kx = 0; kx < kernel; ++kx) {
            const int32_t r = in.set->find(c.x * stride + kx, c.y * stride + ky, c.z * stride + kz);
            if (r < 0) continue;
            const float v = in.row(r)[ch];
            m = any ? std::max(m, v) : v;
            any = true;
          }
      out.row(o)[ch] = m;
    }
  }
  return out;
}

SparseTensor affine(const SparseTensor& in, const float* scale, const float* shift, bool relu) {
  SparseTensor out(in.set, in.channels);
  for (int64_t r = 0; r < in.rows(); ++r)
    for (int c = 0; c < in.channels; ++c) {
      const float v = in.row(r)[c] * scale[c] + shift[c];
      out.row(r)[c] = relu ? std::max(v, 0.f) : v;
    }
  return out;
}

SparseTensor relu(const SparseTensor& in) {
  SparseTensor out(in.set, in.channels);
  for (size_t e = 0; e < in.features.size(); ++e) out.features[e] = std::max(in.features[e], 0.f);
  return out;
}

SparseTensor add(const SparseTensor& a, const SparseTensor& b, bool relu) {
  if (!a.set->same_voxels(*b.set) || a.channels != b.channels) throw Error("reference add: operands differ in shape");
  SparseTensor out(a.set, a.channels);
  for (size_t e = 0; e < a.features.size(); ++e) {
    const float v = a.features[e] + b.features[e];
    out.features[e] = relu ? std::max(v, 0.f) : v;
  }
  return out;
}

SparseTensor concat(const std::vector<const SparseTensor*>& parts) {
  int channels = 0;
  for (auto* p : parts) channels += p->channels;
  SparseTensor out(parts.at(0)->set, channels);
  for (int64_t r = 0; r < out.rows(); ++r) {
    int off = 0;
    for (auto* p : parts) {
      for (int c = 0; c < p->channels; ++c) out.row(r)[off + c] = p->row(r)[c];
      off += p->channels;
    }
  }
  return out;
}

SparseTensor softmax(const SparseTensor& in) {
  SparseTensor out(in.set, in.channels);
  for (int64_t r = 0; r < in.rows(); ++r) {
    double m = -INFINITY, sum = 0.0;
    for (int c = 0; c < in.channels; ++c) m = std::max(m, double(in.row(r)[c]));
    for (int c = 0; c < in.channels; ++c) sum += std::exp(double(in.row(r)[c]) - m);
    for (int c = 0; c < in.channels; ++c) out.row(r)[c] = float(std::exp(double(in.row(r)[c]) - m) / sum);
  }
  return out;
}

std::vector<int32_t> argmax(const SparseTensor& in) {
  std::vector<int32_t> out(size_t(in.rows()));
  for (int64_t r = 0; r < in.rows(); ++r) {
    int best = 0;
    for (int c = 1; c < in.channels; ++c)
      if (in.row(r)[c] > in.row(r)[best]) best = c;
    out[size_t(r)] = best;
  }
  return out;
}

int refine_voxel(const float* fine, int fine_classes, const std::vector<std::pair<int, const float*>>& ranks,
                 const Taxonomy& taxonomy) {
  // Eq. 6, first term: S(x^{R4}).
  std::vector<double> x(static_cast<size_t>(fine_classes));
  double m = -INFINITY, sum = 0.0;
  for (int n = 0; n < fine_classes; ++n) m = std::max(m, double(fine[n]));
  for (int n = 0; n < fine_classes; ++n) sum += std::exp(double(fine[n]) - m);
  for (int n = 0; n < fine_classes; ++n) x[size_t(n)] = std::exp(double(fine[n]) - m) / sum;
  // Eq. 5 per rank, distributed to the child fine classes (eq. 6, the sum).
  for (const auto& [rank, logits] : ranks) {
    const int classes = taxonomy.num_classes[size_t(rank)];
    float mx = logits[0];
    for (int c = 1; c < classes; ++c) mx = std::max(mx, logits[c]);
    for (int n = 0; n < fine_classes; ++n) {
      const int parent = taxonomy.from_fine[size_t(rank)][size_t(n)];
      if (logits[parent] == mx) x[size_t(n)] += 1.0;
    }
  }
  // Eq. 7.
  int best = 0;
  for (int n = 1; n < fine_classes; ++n)
    if (x[size_t(n)] > x[size_t(best)]) best = n;
  return best;
}

}  // namespace ssc::engine::reference
