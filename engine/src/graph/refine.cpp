// The refinement (paper eqs. 5-7): the exact definition and its filtered,
// vectorised form (refine.h says why the two give the same labels).
#include "graph/refine.h"

#include <algorithm>
#include <cmath>

#include "ssc/formats/error.h"

namespace ssc::engine {

void RefineInput::add_rank(int rank, const float* logits) {
  if (num_ranks == int(ranks.size())) throw Error("refine: more than three coarse ranks");
  ranks[size_t(num_ranks++)] = Rank{rank, logits};
}

uint8_t refine_label_exact(const RefineInput& in, int64_t v) {
  const int64_t n = in.n;
  const float* f = in.fine;
  float x[256];
  float mx = f[v];
  for (int c = 1; c < in.classes; ++c) mx = std::max(mx, f[c * n + v]);
  float sum = 0.f;
  for (int c = 0; c < in.classes; ++c) {
    x[c] = std::exp(f[c * n + v] - mx);
    sum += x[c];
  }
  const float inv = 1.f / sum;
  for (int c = 0; c < in.classes; ++c) x[c] *= inv;
  for (const auto& [r, logits] : in.listed()) {
    const int rc = in.taxonomy->num_classes[size_t(r)];
    float rm = logits[v];
    for (int c = 1; c < rc; ++c) rm = std::max(rm, logits[c * n + v]);
    for (int c = 0; c < in.classes; ++c)
      if (logits[int64_t(in.taxonomy->from_fine[size_t(r)][size_t(c)]) * n + v] == rm) x[c] += 1.f;
  }
  int best = 0;
  for (int c = 1; c < in.classes; ++c)
    if (x[c] > x[best]) best = c;
  return uint8_t(best);
}

namespace {

constexpr int kBlock = 64;

// std::max(a, b) by value, which the vectoriser takes (std::max returns a
// reference, a select of addresses it does not): the same result, NaN included.
inline float max_of(float a, float b) { return a < b ? b : a; }

// Voxels [v0, v0 + len), len <= kBlock: the winner where it leads by more
// than the margin, else 255 and keep[j] = 0. (Whole-block loops over j, so
// that they vectorise across voxels; the build is picked at load time.)
__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
void refine_block(const RefineInput& in, int64_t v0, int len, float margin, uint8_t* out, uint8_t* keep) {
  const int64_t n = in.n;
  const int classes = in.classes;
  alignas(64) float x[kRefineFastClasses][kBlock];
  alignas(64) float mx[kBlock], sum[kBlock], b1[kBlock], b2[kBlock];
  alignas(64) int32_t bad[kBlock], i1[kBlock];
  {
    const float* f = in.fine + v0;
    for (int j = 0; j < len; ++j) mx[j] = f[j];
    for (int c = 1; c < classes; ++c)
      for (int j = 0; j < len; ++j) mx[j] = max_of(mx[j], f[c * n + j]);
    for (int j = 0; j < len; ++j) sum[j] = 0.f, bad[j] = 0;
    for (int c = 0; c < classes; ++c) {
      float* xc = x[c];
      const float* fc = f + c * n;
#pragma omp simd
      for (int j = 0; j < len; ++j) {
        const float d = fc[j] - mx[j];
        bad[j] |= int32_t(!(d <= 0.f));  // NaN (or an infinite max)
        const float e = exp_nonpositive(d);
        xc[j] = e;
        sum[j] += e;
      }
    }
    for (int j = 0; j < len; ++j) sum[j] = 1.f / sum[j];
    for (int c = 0; c < classes; ++c)
      for (int j = 0; j < len; ++j) x[c][j] *= sum[j];
  }
  for (const auto& [r, logits] : in.listed()) {
    const int rc = in.taxonomy->num_classes[size_t(r)];
    const float* l = logits + v0;
    float* rm = b1;  // scratch until the winner search
    for (int j = 0; j < len; ++j) rm[j] = l[j];
    for (int c = 1; c < rc; ++c)
      for (int j = 0; j < len; ++j) rm[j] = max_of(rm[j], l[c * n + j]);
    for (int c = 0; c < classes; ++c) {
      const float* lp = l + int64_t(in.taxonomy->from_fine[size_t(r)][size_t(c)]) * n;
      float* xc = x[c];
      for (int j = 0; j < len; ++j) xc[j] += lp[j] == rm[j] ? 1.f : 0.f;
    }
  }
  for (int j = 0; j < len; ++j) b1[j] = x[0][j], b2[j] = -INFINITY, i1[j] = 0;
  for (int c = 1; c < classes; ++c) {
    const float* xc = x[c];
    for (int j = 0; j < len; ++j) {
      const float v = xc[j];
      const bool lead = v > b1[j];
      b2[j] = lead ? b1[j] : max_of(b2[j], v);
      b1[j] = lead ? v : b1[j];
      i1[j] = lead ? c : i1[j];
    }
  }
  for (int j = 0; j < len; ++j) {
    const bool ok = !bad[j] && b1[j] - b2[j] > margin;  // NaN: not ok
    keep[j] = uint8_t(ok);
    out[v0 + j] = ok ? uint8_t(i1[j]) : uint8_t(255);
  }
}

}  // namespace

int64_t refine_labels(const RefineInput& in, int64_t begin, int64_t end, uint8_t* out, float margin) {
  int64_t exact = 0;
  const bool fast = in.classes >= 1 && in.classes <= kRefineFastClasses;
  uint8_t keep[kBlock];
  for (int64_t v0 = begin; v0 < end; v0 += kBlock) {
    const int len = int(std::min<int64_t>(kBlock, end - v0));
    if (in.region) {
      bool any = false;
      for (int j = 0; j < len; ++j) any |= in.region[v0 + j] != 0;
      if (!any) {
        std::fill(out + v0, out + v0 + len, uint8_t(255));
        continue;
      }
    }
    if (fast)
      refine_block(in, v0, len, margin, out, keep);
    else
      std::fill(keep, keep + len, uint8_t(0));
    for (int j = 0; j < len; ++j) {
      const int64_t v = v0 + j;
      if (in.region && !in.region[v]) {
        out[v] = 255;
      } else if (!keep[j]) {
        out[v] = refine_label_exact(in, v);
        ++exact;
      }
    }
  }
  return exact;
}

}  // namespace ssc::engine
