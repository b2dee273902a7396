// The fast convolution kernels (AVX-512, AVX2, portable) against
// conv_kernel_reference over awkward shapes: channel counts around the vector
// widths, kernel volumes 1..343, row counts off the micro-tile sizes, random
// -1 entries, repeated rows, bias/residual/ReLU combinations and strided
// slices (whose padding holds NaN so a stray read shows, and whose output
// padding must stay untouched). Every ISA the CPU supports is run; the
// configuration is printed on failure.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "kernels/conv_dispatch.h"
#include "kernels/conv_kernel.h"
#include "kernels/cpu_features.h"
#include "kernel_test_util.h"
#include "ssc/formats/error.h"

using namespace ssc::engine;
using namespace ssc::engine::test;

namespace {

struct Case {
  int cin = 1, cout = 1, K = 1;
  int64_t n_out = 1, n_in = 1;
  double p_valid = 1.0;  // probability that a table entry is a row (else -1)
  bool identity = false;  // nbr == nullptr (K must be 1)
  bool bias = false, residual = false, relu = false;
  int in_pad = 0, out_pad = 0, res_pad = 0;  // extra columns of the slices
  bool empty_rows = false;                   // some rows have no valid entry at all
  uint64_t seed = 1;
};

std::string describe(const Case& c) {
  std::ostringstream s;
  s << "cin=" << c.cin << " cout=" << c.cout << " K=" << c.K << " n_out=" << c.n_out << " n_in=" << c.n_in
    << " p_valid=" << c.p_valid << (c.identity ? " identity" : "") << " bias=" << c.bias
    << " residual=" << c.residual << " relu=" << c.relu << " in_pad=" << c.in_pad << " out_pad=" << c.out_pad
    << " res_pad=" << c.res_pad << " empty_rows=" << c.empty_rows << " seed=" << c.seed;
  return s.str();
}

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kSentinel = 12345.5f;

// Runs every supported ISA on the case and compares with the reference.
void check_case(const Case& c) {
  INFO(describe(c));
  std::mt19937_64 rng(c.seed);
  std::uniform_real_distribution<float> uni(-1.f, 1.f);
  const int64_t in_stride = c.cin + c.in_pad, out_stride = c.cout + c.out_pad, res_stride = c.cout + c.res_pad;
  std::vector<float> in(size_t(c.n_in * in_stride));
  for (int64_t r = 0; r < c.n_in; ++r)
    for (int64_t i = 0; i < in_stride; ++i) in[size_t(r * in_stride + i)] = i < c.cin ? uni(rng) : kNaN;
  std::vector<float> w(size_t(c.K) * c.cin * c.cout);
  for (float& x : w) x = uni(rng);
  std::vector<float> bias(size_t(c.cout));
  for (float& x : bias) x = uni(rng);
  std::vector<float> res(size_t(c.n_out * res_stride));
  for (int64_t r = 0; r < c.n_out; ++r)
    for (int64_t i = 0; i < res_stride; ++i) res[size_t(r * res_stride + i)] = i < c.cout ? 4.f * uni(rng) : kNaN;
  std::vector<int32_t> nbr;
  if (!c.identity) {
    nbr.resize(size_t(c.n_out * c.K));
    std::uniform_int_distribution<int32_t> row(0, int32_t(c.n_in - 1));
    std::bernoulli_distribution valid(c.p_valid);
    for (auto& e : nbr) e = valid(rng) ? row(rng) : -1;
    if (c.empty_rows)
      for (int64_t o = 0; o < c.n_out; o += 3)
        for (int k = 0; k < c.K; ++k) nbr[size_t(o * c.K + k)] = -1;
  }

  ConvKernelArgs a;
  a.in = in.data();
  a.in_stride = in_stride;
  a.cin = c.cin;
  a.nbr = c.identity ? nullptr : nbr.data();
  a.K = c.K;
  a.n_out = c.n_out;
  a.weights = w.data();
  a.bias = c.bias ? bias.data() : nullptr;
  a.residual = c.residual ? res.data() : nullptr;
  a.residual_stride = res_stride;
  a.cout = c.cout;
  a.out_stride = out_stride;
  a.relu = c.relu;

  std::vector<float> ref(size_t(c.n_out * out_stride), kSentinel);
  a.out = ref.data();
  conv_kernel_reference(a);
  float scale = 1.f;
  for (int64_t o = 0; o < c.n_out; ++o)
    for (int ch = 0; ch < c.cout; ++ch) scale = std::max(scale, std::fabs(ref[size_t(o * out_stride + ch)]));
  const float tol = 1e-5f * scale;

  AlignedFloats scratch(conv_kernel_scratch_floats(c.cin, c.K, c.cout));
  for (Isa isa : kernel_isas()) {
    INFO("isa=" << std::string(isa_name(isa)));
    std::vector<float> out(size_t(c.n_out * out_stride), kSentinel);
    a.out = out.data();
    a.scratch = scratch.get();
    conv_kernel_for(isa)(a);
    float worst = 0.f;
    int64_t worst_at = -1, pad_touched = 0, not_finite = 0;
    for (int64_t o = 0; o < c.n_out; ++o)
      for (int64_t ch = 0; ch < out_stride; ++ch) {
        const size_t at = size_t(o * out_stride + ch);
        if (ch >= c.cout) {
          pad_touched += out[at] != kSentinel;
          continue;
        }
        if (!std::isfinite(out[at])) ++not_finite;
        const float e = std::fabs(out[at] - ref[at]);
        if (!(e <= worst)) {
          worst = e;
          worst_at = int64_t(at);
        }
      }
    INFO("worst |diff| " << worst << " at row " << worst_at / out_stride << " channel " << worst_at % out_stride
                         << " (tolerance " << tol << ")");
    CHECK(not_finite == 0);
    CHECK(pad_touched == 0);
    CHECK(worst <= tol);
  }
}

const int kChannels[] = {1, 13, 16, 17, 32, 33, 64};

// All cin x cout pairs for one kernel volume, varying the other knobs with the seed.
void sweep_channels(int K, const std::vector<int>& cins, const std::vector<int>& couts, int64_t n_out) {
  uint64_t seed = 1000 + uint64_t(K);
  for (int cin : cins)
    for (int cout : couts) {
      ++seed;
      Case c;
      c.cin = cin;
      c.cout = cout;
      c.K = K;
      c.n_out = n_out + int64_t(seed % 5);  // never a multiple of the micro-tiles
      c.n_in = std::max<int64_t>(3, c.n_out / 2);  // fewer inputs than outputs: rows repeat
      c.p_valid = (seed % 3 == 0) ? 0.15 : (seed % 3 == 1 ? 0.8 : 1.0);
      c.bias = seed % 2;
      c.residual = (seed / 2) % 2;
      c.relu = (seed / 4) % 2;
      c.in_pad = (seed % 4 == 1) ? 3 : 0;
      c.out_pad = (seed % 4 == 2) ? 5 : 0;
      c.res_pad = (seed % 4 == 3) ? 7 : 0;
      c.empty_rows = seed % 7 == 0;
      c.seed = seed;
      check_case(c);
    }
}

}  // namespace

TEST_CASE("fast_conv_kernels_match_reference_for_every_channel_pair_with_K1_and_K8") {
  const std::vector<int> ch(std::begin(kChannels), std::end(kChannels));
  sweep_channels(1, ch, ch, 70);
  sweep_channels(8, ch, ch, 61);
}

TEST_CASE("fast_conv_kernels_match_reference_for_every_channel_pair_with_K27") {
  const std::vector<int> ch(std::begin(kChannels), std::end(kChannels));
  sweep_channels(27, ch, ch, 53);
}

TEST_CASE("fast_conv_kernels_match_reference_with_K125_and_K343") {
  sweep_channels(125, {1, 13, 17, 33}, {1, 16, 33, 64}, 29);
  sweep_channels(343, {1, 16, 33}, {13, 16, 32, 64}, 27);
  sweep_channels(343, {2, 64}, {17}, 11);
}

TEST_CASE("fast_conv_kernels_match_reference_on_the_identity_table_with_strided_slices") {
  uint64_t seed = 77;
  for (int cin : {1, 13, 16, 33, 64, 100, 128, 256})
    for (int cout : {1, 12, 16, 17, 48, 64, 80, 128, 130}) {
      Case c;
      c.cin = cin;
      c.cout = cout;
      c.K = 1;
      c.identity = true;
      c.n_out = 133;
      c.n_in = c.n_out;
      c.bias = true;
      c.residual = (++seed) % 2;
      c.relu = true;
      c.in_pad = seed % 3 == 0 ? 5 : 0;  // mostly packed: the in-place path
      c.out_pad = 3;
      c.res_pad = 2;
      c.seed = seed;
      check_case(c);
    }
}

TEST_CASE("fast_conv_kernels_match_reference_with_wide_cout_and_cin") {
  uint64_t seed = 500;
  for (int cout : {65, 96, 112, 128, 200})
    for (int cin : {7, 64, 129}) {
      Case c;
      c.cin = cin;
      c.cout = cout;
      c.K = 27;
      c.n_out = 31;
      c.n_in = 40;
      c.p_valid = 0.9;
      c.bias = true;
      c.residual = true;
      c.relu = (++seed) % 2;
      c.seed = seed;
      check_case(c);
    }
  // A reduction far larger than one panel (many refills per micro-tile).
  Case big;
  big.cin = 300;
  big.cout = 70;
  big.K = 27;
  big.n_out = 9;
  big.n_in = 12;
  big.bias = true;
  big.seed = 9;
  check_case(big);
}

TEST_CASE("fast_conv_kernels_gather_single_channel_inputs_from_strided_slices") {
  for (int K : {1, 8, 27, 343}) {
    Case c;
    c.cin = 1;
    c.cout = 16;
    c.K = K;
    c.n_out = 45;
    c.n_in = 50;
    c.p_valid = 0.6;
    c.in_pad = 2;
    c.bias = true;
    c.relu = true;
    c.seed = uint64_t(K);
    check_case(c);
  }
}

TEST_CASE("fast_conv_kernels_write_bias_only_when_every_entry_is_missing") {
  Case c;
  c.cin = 32;
  c.cout = 33;
  c.K = 27;
  c.n_out = 20;
  c.n_in = 10;
  c.p_valid = 0.0;
  c.bias = true;
  c.residual = true;
  c.relu = true;
  check_case(c);
}

// The contract: a row's result must not depend on which other rows share the
// call, so that any split of rows over threads gives identical bits. Every
// ISA, the portable path included (in the SSC_ISA=portable child below).
TEST_CASE("fast_conv_kernels_give_identical_rows_whatever_the_split_of_the_call") {
  for (Isa isa : kernel_isas()) {
    for (int cout : {16, 32, 48, 64, 96}) {
      INFO("isa=" << std::string(isa_name(isa)) << " cout=" << cout);
      const int cin = 24, K = 27;
      const int64_t n_out = 200, n_in = 150;
      std::mt19937_64 rng{uint64_t(cout)};
      std::uniform_real_distribution<float> uni(-1.f, 1.f);
      std::vector<float> in(size_t(n_in) * cin), w(size_t(K) * cin * cout), bias(static_cast<size_t>(cout));
      for (float& x : in) x = uni(rng);
      for (float& x : w) x = uni(rng);
      for (float& x : bias) x = uni(rng);
      std::vector<int32_t> nbr(size_t(n_out * K));
      std::uniform_int_distribution<int32_t> row(-60, int32_t(n_in - 1));
      for (auto& e : nbr) e = std::max(row(rng), -1);
      AlignedFloats scratch(conv_kernel_scratch_floats(cin, K, cout));
      ConvKernelArgs a;
      a.in = in.data();
      a.in_stride = cin;
      a.cin = cin;
      a.K = K;
      a.weights = w.data();
      a.bias = bias.data();
      a.cout = cout;
      a.out_stride = cout;
      a.relu = true;
      a.scratch = scratch.get();
      std::vector<float> whole(size_t(n_out * cout)), split(size_t(n_out * cout));
      a.nbr = nbr.data();
      a.n_out = n_out;
      a.out = whole.data();
      conv_kernel_for(isa)(a);
      // Odd pieces so that every row lands at a different place in its micro-tile.
      int64_t begin = 0;
      for (int64_t len : {1, 7, 13, 64, 5, 110}) {
        a.nbr = nbr.data() + begin * K;
        a.n_out = len;
        a.out = split.data() + begin * cout;
        conv_kernel_for(isa)(a);
        begin += len;
      }
      REQUIRE(begin == n_out);
      CHECK(std::memcmp(whole.data(), split.data(), whole.size() * sizeof(float)) == 0);
    }
  }
}

TEST_CASE("isa_names_parse_and_unknown_names_are_errors") {
  CHECK(parse_isa("avx512") == Isa::avx512);
  CHECK(parse_isa("avx2") == Isa::avx2);
  CHECK(parse_isa("portable") == Isa::portable);
  CHECK_THROWS_AS(parse_isa("sse9"), ssc::Error);
  CHECK(isa_supported(Isa::portable));
  CHECK(isa_supported(best_isa()));
  CHECK(bool(conv_kernel_for(Isa::portable) == &conv_kernel));
  // AVX-512 implies AVX2 here (the detection requires both).
  if (isa_supported(Isa::avx512)) CHECK(isa_supported(Isa::avx2));
  MESSAGE("best ISA on this machine: " << std::string(isa_name(best_isa())));
}

// The portable (Eigen) path is what conv_kernel() runs when SSC_ISA=portable:
// re-run the reference sweeps in such a child process.
TEST_CASE("portable_conv_kernel_matches_reference_when_forced_by_SSC_ISA") {
  if (conv_kernel_fast() == nullptr) return;  // this process already tests it
  run_self_with_portable_isa("fast_conv_kernels_match_reference*,fast_conv_kernels_give_identical_rows*");
}
