// The labels of a run: the refinement of paper eqs. 5-7 (docs/engine.md,
// "Labels and the refinement").
//
// refine_label_exact is the definition, in float: p = softmax(fine) with
// std::exp, x_c = p_c + one per listed rank whose arg-max class is c's parent,
// label = the first class with the largest x. refine_labels gives exactly its
// labels, faster: per block of voxels (vectorised across voxels) it computes
// x with exp_nonpositive, an exponential within a few ulps of std::exp, and keeps
// the winner where it leads every other class by more than kRefineMargin, a
// bound on how far the two computations' x can differ (below). Every other
// voxel (near-ties, non-finite logits) gets refine_label_exact.
//
// Why the margin suffices: the two computations share mx and d_c = f_c - mx
// bit for bit. |exp_nonpositive(d) - exp(d)| <= 2e-6 exp(d) + 1e-37 (checked
// on every float in [-88, 0]; the worst is 2.53e-7). A float sum
// of n <= 32 nonnegative terms is within (n - 1) u (u = 2^-24) of the exact
// sum, relatively, so the two sums differ by at most 2e-6 + 2 x 31 u = 5.7e-6
// relatively; 1/sum and the product add 2 u each, so |p~ - p| <= 8e-6 (p <= 1).
// Each of the up to three "+ 1" roundings of x (below 4) moves them apart by
// at most one ulp of 4 (4.8e-7). So |x~ - x| <= 9.5e-6, and a lead of more
// than 1.9e-5 in x~ is a strict lead in x.
#pragma once

#include <array>
#include <cstdint>
#include <span>

#include "ssc/formats/taxonomy.h"
#include "tensor/exp.h"

namespace ssc::engine {

inline constexpr float kRefineMargin = 0x1p-15f;  // 3.05e-5, over the 1.9e-5 the bound needs
inline constexpr int kRefineFastClasses = 32;     // more fine classes: every voxel exact

struct RefineInput {
  const float* fine = nullptr;  // [classes][n], channel-major (the dense output)
  int classes = 0;  // 1..255 (labels are bytes, 255 the outside of the region)
  int64_t n = 0;
  struct Rank {
    int rank = 0;                  // 1..3
    const float* logits = nullptr;  // [num_classes[rank]][n]
  };
  // The coarse ranks that vote, at most three (the margin's account assumes
  // at most three "+ 1"s); a fixed array, so that a run allocates nothing.
  std::array<Rank, 3> ranks{};
  int num_ranks = 0;
  void add_rank(int rank, const float* logits);  // ssc::Error past three
  std::span<const Rank> listed() const { return {ranks.data(), size_t(num_ranks)}; }
  const Taxonomy* taxonomy = nullptr;  // needed when a rank is listed
  const uint8_t* region = nullptr;                  // [n]; 0 -> label 255; nullptr = every voxel
};

// Voxel v's label by the definition.
uint8_t refine_label_exact(const RefineInput& in, int64_t v);

// Labels of voxels [begin, end) into out[begin, end): refine_label_exact's, or
// 255 outside the region. Returns how many went to refine_label_exact.
// (margin: tests only; below 0 every finite voxel keeps the fast path's winner.)
int64_t refine_labels(const RefineInput& in, int64_t begin, int64_t end, uint8_t* out,
                      float margin = kRefineMargin);

// The filter's exponential is exp_nonpositive (tensor/exp.h).

}  // namespace ssc::engine
