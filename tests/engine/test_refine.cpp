// The refinement's filtered, vectorised path (graph/refine.h) against its
// exact definition, voxel by voxel, on logits made to tie.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <random>

#include "engine_test_util.h"
#include "graph/refine.h"
#include "ssc/formats/error.h"
#include "test_support.h"

using namespace ssc;
using namespace ssc::engine;

TEST_CASE("exp_nonpositive_is_within_its_stated_bound_of_std_exp_on_every_sampled_float_in_minus_88_to_0") {
  // Every 61st float bit pattern from -0 down to -88 (about 18 million values;
  // the case below, every float there, gives the same worst error), and every
  // float within 4096 ulps of 0 and of -2^-20 (where the d of near-ties lie).
  double worst = 0;
  int64_t checked = 0, over = 0;
  auto check = [&](float d) {
    const float a = exp_nonpositive(d), e = std::exp(d);
    const double err = std::fabs(double(a) - double(e));
    if (err > 2e-6 * double(e) + 1e-37) ++over;
    if (e > 1e-37f) worst = std::max(worst, err / double(e));
    ++checked;
  };
  const float lo = -88.0f;
  uint32_t lo_bits;
  std::memcpy(&lo_bits, &lo, 4);
  for (uint32_t b = 0x80000000u; b <= lo_bits; b += 61) {
    float d;
    std::memcpy(&d, &b, 4);
    check(d);
  }
  for (float start : {-0.f, -0x1p-20f}) {
    float d = start;
    for (int i = 0; i < 4096; ++i, d = std::nextafter(d, -INFINITY)) check(d);
  }
  MESSAGE("exp_nonpositive: " << checked << " values, worst relative error " << worst);
  CHECK(over == 0);
  CHECK(worst < 1e-6);
  CHECK(exp_nonpositive(0.f) == 1.f);  // the arg-max class's term is exactly 1, as std::exp's
  CHECK(exp_nonpositive(-INFINITY) >= 0.f);
  CHECK(exp_nonpositive(-INFINITY) < 1e-37f);
}

TEST_CASE("exp_nonpositive_on_every_float_in_minus_88_to_0_with_SSC_TEST_EXHAUSTIVE") {
  // 1.12e9 values: 9.5 s on the project's VM (one thread, release), so only on request.
  if (!std::getenv("SSC_TEST_EXHAUSTIVE")) {
    test::skip("set SSC_TEST_EXHAUSTIVE=1 to check all 1.12e9 floats");
    return;
  }
  const float lo = -88.0f;
  uint32_t lo_bits;
  std::memcpy(&lo_bits, &lo, 4);
  double worst = 0;
  int64_t over = 0;
  for (uint32_t b = 0x80000000u; b <= lo_bits; ++b) {
    float d;
    std::memcpy(&d, &b, 4);
    const float a = exp_nonpositive(d), e = std::exp(d);
    const double err = std::fabs(double(a) - double(e));
    over += err > 2e-6 * double(e) + 1e-37;
    if (e > 1e-37f) worst = std::max(worst, err / double(e));
  }
  MESSAGE("exp_nonpositive: every float in [-88, -0], worst relative error " << worst);
  CHECK(over == 0);
  CHECK(worst < 1e-6);
}

namespace {

// Logits for n voxels and `classes` classes, channel-major, with near-ties,
// exact ties, saturated voxels and non-finite values mixed in.
std::vector<float> tricky_logits(int classes, int64_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> g(0.f, 3.f);
  std::uniform_int_distribution<int> pick(0, classes - 1), kind(0, 19), ulps(0, 40);
  std::vector<float> f(size_t(classes) * size_t(n));
  for (int64_t v = 0; v < n; ++v) {
    const int k = kind(rng);
    const float scale = k == 0 ? 40.f : 1.f;  // saturated: p is 1 and tiny
    for (int c = 0; c < classes; ++c) f[size_t(c * n + v)] = scale * g(rng);
    if (classes < 2) continue;
    const int a = pick(rng), b = pick(rng);
    float& fa = f[size_t(a * n + v)];
    float& fb = f[size_t(b * n + v)];
    if (k <= 6) {  // b a few ulps from a (or equal), both lifted to the top
      fa = 30.f;
      fb = fa;
      for (int u = ulps(rng); u > 0; --u) fb = std::nextafter(fb, -INFINITY);
    } else if (k == 7) {
      fa = fb;  // an exact tie anywhere
    } else if (k == 8 && v % 7 == 0) {
      fa = std::nanf("");
    } else if (k == 8 && v % 7 == 1) {
      fa = INFINITY;
    } else if (k == 8 && v % 7 == 2) {
      fa = -INFINITY;
    } else if (k == 9) {
      fa = fb + 1e-5f * float(ulps(rng));  // a near-tie in logits, not in ulps
    }
  }
  return f;
}

std::vector<float> tricky_rank(int classes, int64_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> val(0, 3);  // small integers: ties are common
  std::vector<float> f(size_t(classes) * size_t(n));
  for (auto& x : f) x = float(val(rng));
  if (n > 5) f[5] = std::nanf("");
  return f;
}

int64_t compare_with_exact(const RefineInput& in, int64_t& exact_voxels, float margin = kRefineMargin) {
  std::vector<uint8_t> out(size_t(in.n), 77);
  exact_voxels = refine_labels(in, 0, in.n, out.data(), margin);
  int64_t wrong = 0;
  for (int64_t v = 0; v < in.n; ++v) {
    const uint8_t want = in.region && !in.region[v] ? uint8_t(255) : refine_label_exact(in, v);
    wrong += out[size_t(v)] != want;
  }
  return wrong;
}

}  // namespace

TEST_CASE("refine_labels_equals_the_exact_definition_on_every_voxel_with_ties_ranks_regions_and_nan") {
  const Taxonomy t = test::hand_taxonomy();
  const int64_t n = 20000 + 37;  // not a whole number of blocks
  for (int classes : {1, 2, 3, 12, 32, 33}) {
    const auto f = tricky_logits(classes, n, 1000u + uint32_t(classes));
    RefineInput in;
    in.fine = f.data();
    in.classes = classes;
    in.n = n;
    int64_t exact = 0;
    CAPTURE(classes);
    CHECK(compare_with_exact(in, exact) == 0);
    if (classes <= kRefineFastClasses) {
      CHECK(exact < n / 2);  // the fast path decides most voxels
      if (classes >= 2) CHECK(exact > 0);  // the ties reach the exact path
    } else {
      CHECK(exact == n);
    }
  }
  // The twelve fine classes with coarse ranks, and a region.
  const auto f = tricky_logits(12, n, 7);
  const auto r1 = tricky_rank(2, n, 11), r2 = tricky_rank(3, n, 12), r3 = tricky_rank(6, n, 13);
  std::vector<uint8_t> region(static_cast<size_t>(n));
  for (int64_t v = 0; v < n; ++v) region[size_t(v)] = uint8_t((v / 64) % 3 != 0 && v % 5 != 0);
  for (int subset = 1; subset < 8; ++subset)
    for (int with_region = 0; with_region < 2; ++with_region) {
      RefineInput in;
      in.fine = f.data();
      in.classes = 12;
      in.n = n;
      in.taxonomy = &t;
      if (subset & 1) in.add_rank(1, r1.data());
      if (subset & 2) in.add_rank(2, r2.data());
      if (subset & 4) in.add_rank(3, r3.data());
      if (with_region) in.region = region.data();
      int64_t exact = 0;
      CAPTURE(subset);
      CAPTURE(with_region);
      CHECK(compare_with_exact(in, exact) == 0);
      CHECK(exact < n / 2);
      CHECK(exact > 0);
    }
}

TEST_CASE("refine_labels_needs_its_margin_where_coarse_votes_round_close_probabilities_together") {
  // Chair (5) and sofa (7) share their rank-3 and rank-2 parents, which the
  // ranks vote for; empty (0) has the largest logit but no vote. So the winner
  // is whichever of chair and sofa has the larger fl(fl(p + 1) + 1): their
  // probabilities differ by a few ulps, the "+ 1"s round them onto a grid 8-16
  // times coarser, and exp_nonpositive's few ulps decide some of those roundings
  // differently. Without the margin the fast path gets such voxels wrong.
  const Taxonomy t = test::hand_taxonomy();
  const int64_t n = 50000;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-2.5f, -0.2f), low(-6.f, -3.f);
  std::uniform_int_distribution<int> steps(0, 6);
  std::vector<float> f(size_t(12 * n)), r2(size_t(3 * n), 0.f), r3(size_t(6 * n), 0.f);
  for (int64_t v = 0; v < n; ++v) {
    for (int c = 0; c < 12; ++c) f[size_t(c * n + v)] = low(rng);
    f[size_t(v)] = 0.f;
    float d = u(rng);
    f[size_t(5 * n + v)] = d;
    for (int s = steps(rng); s > 0; --s) d = std::nextafter(d, 0.f);
    f[size_t(7 * n + v)] = d;
    r2[size_t(2 * n + v)] = 1.f;
    r3[size_t(3 * n + v)] = 1.f;
  }
  RefineInput in;
  in.fine = f.data();
  in.classes = 12;
  in.n = n;
  in.taxonomy = &t;
  in.add_rank(2, r2.data());
  in.add_rank(3, r3.data());
  {
    RefineInput four = in;
    four.add_rank(1, r2.data());
    CHECK_THROWS_AS(four.add_rank(3, r3.data()), Error);  // the margin's account covers three ranks
  }
  int64_t exact = 0;
  const int64_t unfiltered = compare_with_exact(in, exact, -1.f);
  MESSAGE("without the margin " << unfiltered << " of " << n << " voxels differ from the definition");
  CHECK(unfiltered > 0);
  CHECK(compare_with_exact(in, exact) == 0);
  CHECK(exact >= unfiltered);  // all near-ties: they go to the definition
}
