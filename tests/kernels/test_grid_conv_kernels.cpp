// The fast convolution kernels on the tables real layers produce: grids (dense
// or with inactive voxels), every kernel size / stride / dilation / padding the
// models use, grid extents that are not multiples of the micro-tiles (so tiles
// wrap from one grid line to the next), and packed or sliced inputs. Random
// tables (test_conv_kernels.cpp) almost never contain runs of consecutive rows,
// which is what the AVX-512 kernel's no-copy path looks for; these do.
// Checked against conv_kernel_reference, on every ISA the CPU has (AVX2 too on
// an AVX-512 machine), and bitwise against the same call split into odd pieces
// (a row's result must not depend on which rows share its call).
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

#include <omp.h>
#include <unistd.h>

#include "kernels/conv_dispatch.h"
#include "kernels/conv_kernel.h"
#include "kernels/cpu_features.h"
#include "kernel_test_util.h"

using namespace ssc::engine;
using namespace ssc::engine::test;

namespace {

struct Grid {
  int x = 1, y = 1, z = 1;
  int64_t count() const { return int64_t(x) * y * z; }
};

struct Geometry {
  int kernel = 3, stride = 1, dilation = 1, padding = 1;
};

Grid output_grid(Grid in, Geometry g) {
  auto ext = [&](int n) { return (n + 2 * g.padding - g.dilation * (g.kernel - 1) - 1) / g.stride + 1; };
  return Grid{ext(in.x), ext(in.y), ext(in.z)};
}

// The output-stationary table of a forward conv between full grids (an
// independent transcription of the rule in kernel_map.h); inactive input
// voxels (active[r] == false) give -1 like padding.
std::vector<int32_t> grid_table(Grid in, Grid out, Geometry g, const std::vector<bool>& active) {
  const int ks = g.kernel, K = ks * ks * ks;
  std::vector<int32_t> t(size_t(out.count()) * size_t(K));
  size_t at = 0;
  for (int oz = 0; oz < out.z; ++oz)
    for (int oy = 0; oy < out.y; ++oy)
      for (int ox = 0; ox < out.x; ++ox)
        for (int kz = 0; kz < ks; ++kz)
          for (int ky = 0; ky < ks; ++ky)
            for (int kx = 0; kx < ks; ++kx, ++at) {
              const int x = ox * g.stride - g.padding + kx * g.dilation;
              const int y = oy * g.stride - g.padding + ky * g.dilation;
              const int z = oz * g.stride - g.padding + kz * g.dilation;
              int32_t r = -1;
              if (x >= 0 && x < in.x && y >= 0 && y < in.y && z >= 0 && z < in.z) {
                r = int32_t((int64_t(z) * in.y + y) * in.x + x);
                if (!active[size_t(r)]) r = -1;
              }
              t[at] = r;
            }
  return t;
}

struct Layer {
  Grid in;
  Geometry g;
  int cin = 16, cout = 16;
  double p_active = 1.0;  // fraction of active input voxels
  int in_pad = 0;         // extra input columns (a slice of a wider matrix)
  bool bias = true, residual = false, relu = true;
  bool wino = false;  // the dense geometry also gets Winograd F(2x2x2, 3x3x3) weights (weights_wino)
  uint64_t seed = 1;
};

std::string describe(const Layer& L) {
  std::ostringstream s;
  s << "grid " << L.in.x << "x" << L.in.y << "x" << L.in.z << " k" << L.g.kernel << " s" << L.g.stride << " d"
    << L.g.dilation << " p" << L.g.padding << " cin=" << L.cin << " cout=" << L.cout << " active=" << L.p_active
    << " in_pad=" << L.in_pad << " bias=" << L.bias << " residual=" << L.residual << " relu=" << L.relu
    << " wino=" << L.wino;
  return s.str();
}

// Runs the layer through the reference and every ISA: values within float
// tolerance of the reference, and identical bits whether the rows come in one
// call or in odd pieces.
void check_layer(const Layer& L) {
  INFO(describe(L));
  std::mt19937_64 rng(L.seed);
  std::uniform_real_distribution<float> uni(-1.f, 1.f);
  std::bernoulli_distribution act(L.p_active);
  const Grid out = output_grid(L.in, L.g);
  const int K = L.g.kernel * L.g.kernel * L.g.kernel;
  const int64_t n_in = L.in.count(), n_out = out.count(), in_stride = L.cin + L.in_pad;
  std::vector<bool> active(static_cast<size_t>(n_in));
  for (size_t i = 0; i < active.size(); ++i) active[i] = act(rng);
  const std::vector<int32_t> nbr = grid_table(L.in, out, L.g, active);
  std::vector<float> in(size_t(n_in * in_stride)), w(size_t(K) * L.cin * L.cout), bias(size_t(L.cout)),
      res(size_t(n_out) * L.cout);
  for (float& x : in) x = uni(rng);
  for (float& x : w) x = uni(rng);
  for (float& x : bias) x = uni(rng);
  for (float& x : res) x = uni(rng);

  ConvKernelArgs a;
  a.in = in.data();
  a.in_stride = in_stride;
  a.cin = L.cin;
  a.nbr = nbr.data();
  a.K = K;
  a.n_out = n_out;
  a.weights = w.data();
  a.bias = L.bias ? bias.data() : nullptr;
  a.residual = L.residual ? res.data() : nullptr;
  a.residual_stride = L.cout;
  a.cout = L.cout;
  a.out_stride = L.cout;
  a.relu = L.relu;
  AlignedFloats scratch(conv_kernel_scratch_floats(L.cin, K, L.cout));
  a.scratch = scratch.get();

  std::vector<float> ref(size_t(n_out) * L.cout);
  a.out = ref.data();
  conv_kernel_reference(a);
  if (L.p_active == 1.0) {  // the implied table of a dense geometry is this test's table
    DenseConvGeometry dg;
    dg.in_x = L.in.x, dg.in_y = L.in.y, dg.in_z = L.in.z;
    dg.out_x = out.x, dg.out_y = out.y, dg.out_z = out.z;
    dg.kernel = L.g.kernel, dg.stride = L.g.stride, dg.dilation = L.g.dilation, dg.padding = L.g.padding;
    std::vector<int32_t> implied(nbr.size());
    dg.fill_table(0, n_out, implied.data());
    CHECK(implied == nbr);
    int64_t mismatches = 0;
    for (int64_t o = 0; o < n_out; o += 7)
      for (int k = 0; k < K; ++k) mismatches += dg.tap_row(o, k) != nbr[size_t(o * K + k)];
    CHECK(mismatches == 0);
  }
  float scale = 1.f;
  for (float v : ref) scale = std::max(scale, std::fabs(v));
  const float tol = 2e-5f * scale;

  for (Isa isa : kernel_isas()) {
    INFO("isa=" << std::string(isa_name(isa)));
    const ConvKernelFn fn = conv_kernel_for(isa);
    std::vector<float> whole(ref.size()), split(ref.size());
    a.nbr = nbr.data();
    a.n_out = n_out;
    a.out = whole.data();
    a.residual = L.residual ? res.data() : nullptr;
    fn(a);
    float worst = 0.f;
    for (size_t i = 0; i < ref.size(); ++i) worst = std::max(worst, std::fabs(whole[i] - ref[i]));
    INFO("worst |diff| " << worst << " (tolerance " << tol << ")");
    CHECK(worst <= tol);
    // Odd pieces: every row lands at another place of its micro-tile, and
    // runs of consecutive rows are cut at other places.
    const int64_t pieces[] = {1, 5, 23, 2, 64, 13, 7};
    int64_t begin = 0;
    for (int p = 0; begin < n_out; ++p) {
      const int64_t len = std::min(pieces[p % 7], n_out - begin);
      a.nbr = nbr.data() + begin * K;
      a.n_out = len;
      a.out = split.data() + begin * L.cout;
      a.residual = L.residual ? res.data() + begin * L.cout : nullptr;
      fn(a);
      begin += len;
    }
    CHECK(std::memcmp(whole.data(), split.data(), whole.size() * sizeof(float)) == 0);
    if (L.p_active < 1.0) continue;
    // The same layer described by its geometry (ConvKernelArgs::dense, no
    // table): the same bits as through the table, whole or in pieces.
    DenseConvGeometry dg;
    dg.in_x = L.in.x, dg.in_y = L.in.y, dg.in_z = L.in.z;
    dg.out_x = out.x, dg.out_y = out.y, dg.out_z = out.z;
    dg.kernel = L.g.kernel, dg.stride = L.g.stride, dg.dilation = L.g.dilation, dg.padding = L.g.padding;
    ConvKernelArgs b = a;
    b.nbr = nullptr;
    b.dense = &dg;
    const std::vector<float> w_wino = L.wino ? pack_conv_weights_wino(w.data(), L.cin, L.cout) : std::vector<float>();
    if (L.wino) b.weights_wino = w_wino.data();
    std::vector<float> dense_whole(ref.size()), dense_split(ref.size());
    dg.row0 = 0;
    b.n_out = n_out;
    b.out = dense_whole.data();
    b.residual = L.residual ? res.data() : nullptr;
    fn(b);
    if (isa == Isa::avx512 && (conv_avx512_shares_kx_taps(b) || conv_avx512_has_wino_path(b))) {
      // Another summation order than the table's (conv_avx512.cpp): within
      // float rounding of the reference, and still bitwise the same in pieces.
      float worst_dense = 0.f;
      for (size_t i = 0; i < ref.size(); ++i) worst_dense = std::max(worst_dense, std::fabs(dense_whole[i] - ref[i]));
      CHECK(worst_dense <= tol);
    } else {
      CHECK(std::memcmp(whole.data(), dense_whole.data(), whole.size() * sizeof(float)) == 0);
    }
    begin = 0;
    for (int p = 0; begin < n_out; ++p) {
      const int64_t len = std::min(pieces[(p + 3) % 7], n_out - begin);
      dg.row0 = begin;
      b.n_out = len;
      b.out = dense_split.data() + begin * L.cout;
      b.residual = L.residual ? res.data() + begin * L.cout : nullptr;
      fn(b);
      begin += len;
    }
    CHECK(std::memcmp(dense_whole.data(), dense_split.data(), whole.size() * sizeof(float)) == 0);
  }
}

// One kernel test case: a layer shape and its input's extra columns.
struct Case {
  Grid in;
  Geometry g;
  int cin, cout, in_pad;
};

// The case as a Layer, residual / ReLU / bias varied by the seed.
Layer case_layer(const Case& c, uint64_t seed, bool wino) {
  Layer L;
  L.in = c.in;
  L.g = c.g;
  L.cin = c.cin;
  L.cout = c.cout;
  L.in_pad = c.in_pad;
  L.wino = wino;
  L.residual = seed % 2;
  L.relu = seed % 3 != 0;
  L.bias = seed % 4 != 1;
  L.seed = seed;
  return L;
}

// Whether the case's dense call (weights_wino as given) satisfies `path`.
bool takes_path(const Case& c, const float* weights_wino, bool (*path)(const ConvKernelArgs&)) {
  const Grid out = output_grid(c.in, c.g);
  DenseConvGeometry dg{c.in.x, c.in.y, c.in.z, out.x, out.y, out.z, c.g.kernel, c.g.stride, c.g.dilation,
                       c.g.padding, 0};
  ConvKernelArgs a;
  a.cin = c.cin;
  a.in_stride = c.cin + c.in_pad;
  a.cout = c.cout;
  a.K = c.g.kernel * c.g.kernel * c.g.kernel;
  a.dense = &dg;
  a.weights_wino = weights_wino;
  AlignedFloats scratch(conv_kernel_scratch_floats(a.cin, a.K, a.cout));
  a.scratch = scratch.get();
  return path(a);
}

}  // namespace

TEST_CASE("fast_kernels_match_reference_on_dense_3x3x3_grids_whose_lines_are_not_tile_multiples") {
  uint64_t seed = 1;
  for (int ch : {16, 32, 64, 128, 256})
    for (int cout : {16, 13, 32, 33, 64, 80}) {
      if (ch > 64 && cout != 16 && cout != 33) continue;  // wide inputs: two widths (the double reference is slow)
      Layer L;
      L.in = Grid{13, 5, 4};  // 13-voxel lines: tiles of 24/12/8/6 rows wrap
      L.cin = ch;
      L.cout = cout;
      L.residual = (++seed) % 2;
      L.relu = seed % 3 != 0;
      L.bias = seed % 4 != 1;
      L.seed = seed;
      check_layer(L);
    }
}

TEST_CASE("fast_kernels_match_reference_on_grid_tables_with_strides_dilations_and_inactive_voxels") {
  uint64_t seed = 100;
  const Geometry geoms[] = {{3, 1, 2, 2}, {3, 2, 1, 1}, {1, 1, 1, 0}, {4, 2, 1, 1}, {5, 1, 1, 2}, {2, 2, 1, 0}};
  for (const Geometry& g : geoms)
    for (int ch : {16, 32, 64})
      for (double p : {1.0, 0.6}) {
        if (g.kernel > 3 && ch != 32) continue;  // big kernels: one packed width (the double reference is slow)
        Layer L;
        L.in = Grid{27, 6, 5};
        L.g = g;
        L.cin = ch;
        L.cout = ch == 64 ? 48 : ch;
        L.p_active = p;
        L.residual = (++seed) % 2;
        L.seed = seed;
        check_layer(L);
      }
}

TEST_CASE("fast_kernels_match_reference_on_grid_tables_over_sliced_or_odd_width_inputs") {
  uint64_t seed = 300;
  for (int cin : {1, 8, 17, 48})
    for (int pad : {0, 3}) {
      Layer L;
      L.in = Grid{29, 4, 5};
      L.cin = cin;
      L.cout = 24;
      L.in_pad = pad;
      L.seed = ++seed;
      check_layer(L);
    }
  for (int ch : {16, 32, 64}) {  // packed channel counts, but a slice of a wider matrix
    Layer L;
    L.in = Grid{29, 4, 5};
    L.cin = ch;
    L.cout = 32;
    L.in_pad = 16;
    L.seed = ++seed;
    check_layer(L);
  }
}

TEST_CASE("fast_kernels_match_reference_on_the_first_layer_shape_7x7x7_stride_2_one_channel") {
  Layer L;
  L.in = Grid{30, 18, 10};
  L.g = Geometry{7, 2, 1, 3};
  L.cin = 1;
  L.cout = 16;
  L.seed = 7;
  check_layer(L);
  L.in = Grid{64, 9, 8};  // 32-voxel output lines: whole 24-row tiles inside a line
  L.cout = 13;
  L.residual = true;
  L.seed = 9;
  check_layer(L);
  L.in = Grid{30, 18, 10};
  L.residual = false;
  L.p_active = 0.3;  // sparse input (an F-TSDF's informative voxels)
  L.cout = 8;
  L.seed = 8;
  check_layer(L);
}

// Dense calls with cout <= 8 (or <= 16 over input channel counts the
// channel-vector paths do not serve) take the x-vectorised path on AVX-512
// (conv_avx512_xvec.cpp): transposed stages (16-position blocks for 8 and
// multiples of 16 channels, one channel, element by element otherwise or for
// slices), even/odd stages for stride 2 (odd padding: blocks start on odd
// positions), channel passes of 8, 7, 6 and less, tails of 1-3 vectors, and
// lines longer than one stage segment. Same bits as through the table.
TEST_CASE("x_vectorised_dense_path_for_few_output_channels_matches_the_table_path") {
  uint64_t seed = 700;
  const Case cases[] = {
      {{45, 4, 3}, {3, 1, 1, 1}, 8, 8, 0},   {{45, 4, 3}, {3, 1, 1, 1}, 8, 16, 0},
      {{45, 5, 4}, {3, 2, 1, 1}, 8, 7, 0},   {{45, 4, 3}, {3, 1, 2, 2}, 8, 12, 3},
      {{40, 4, 3}, {3, 1, 1, 1}, 16, 5, 0},  {{37, 5, 5}, {3, 2, 1, 1}, 16, 8, 0},
      {{33, 4, 4}, {3, 1, 3, 3}, 32, 7, 0},  {{21, 3, 3}, {5, 1, 1, 2}, 3, 16, 0},
      {{70, 9, 9}, {7, 2, 1, 3}, 1, 8, 0},   {{70, 9, 9}, {7, 2, 1, 3}, 1, 1, 2},
      {{50, 3, 3}, {3, 1, 1, 1}, 24, 2, 0},  {{200, 3, 2}, {3, 1, 1, 1}, 256, 6, 0},
      {{29, 4, 3}, {3, 1, 1, 1}, 17, 13, 0},
      {{66, 3, 3}, {4, 2, 1, 1}, 16, 6, 16}, {{19, 4, 4}, {2, 2, 1, 0}, 8, 8, 0},
  };
  for (const Case& c : cases) {
    const Layer L = case_layer(c, ++seed, false);
    if (isa_supported(Isa::avx512)) {  // the path under test is the one these calls take
      INFO(describe(L));
      CHECK(takes_path(c, nullptr, conv_avx512_has_xvec_path));
    }
    check_layer(L);
  }
}

// Winograd F(2x2x2, 3x3x3) (conv_avx512_wino.cpp): within float rounding of the
// reference on awkward shapes (odd lines, borders, dilation 1-3, slices,
// 16-256 input channels, channel tails), bitwise the same in odd pieces (whole
// tile groups, lone lines, partial lines); an output depends only on its own
// taps (NaN anywhere else changes no bit: what the frustum's uncomputed voxels
// and the far field rely on); a constant window gives the same bits at every
// member of a tile and through the far field's one-voxel geometry; calls over
// tile groups (wino_grouped) give every line of the group the whole call's bits.
// Uniform random input rows (grid `in`), weights and bias of a 3x3x3
// cin -> cout layer, its F(2x2x2, 3x3x3) weights and the kernel's scratch.
struct WinoData {
  std::vector<float> x, w, bias, ww;
  AlignedFloats scratch;
  WinoData(const Grid& in, int cin, int cout, uint64_t seed)
      : x(size_t(in.count()) * cin), w(size_t(27) * cin * cout), bias(size_t(cout)),
        scratch(conv_kernel_scratch_floats(cin, 27, cout)) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<float> uni(-1.f, 1.f);
    for (auto* v : {&x, &w, &bias})
      for (float& f : *v) f = uni(rng);
    ww = pack_conv_weights_wino(w.data(), cin, cout);
  }
  // A call over packed rows of x (no residual, no ReLU); dense, out and rows left to the caller.
  ConvKernelArgs args(int cin, int cout) {
    ConvKernelArgs a;
    a.in = x.data();
    a.in_stride = a.cin = cin;
    a.K = 27;
    a.weights = w.data();
    a.weights_wino = ww.data();
    a.bias = bias.data();
    a.cout = a.out_stride = cout;
    a.scratch = scratch.get();
    return a;
  }
};

// The F(2x2x2, 3x3x3) kernel computes a tile group once in a call that holds
// its lines whole, and a tile per line in calls of pieces of lines; the
// chunks differ too (a 120-voxel line: 60 tiles in chunks of 32, a 30-voxel
// piece: 15). Both are the same FMA chains: same bits.
TEST_CASE("winograd_whole_calls_and_pieces_of_lines_give_the_same_bits") {
  if (!isa_supported(Isa::avx512)) return;
  for (const int d : {1, 2}) {
    const Grid in{120, 6, 4};
    const Geometry g{3, 1, d, d};
    const Grid out = output_grid(in, g);
    const int cin = 32, cout = 32;
    INFO("dilation " << d);
    WinoData data(in, cin, cout, uint64_t(501 + d));
    auto run = [&](int64_t row0, int64_t n, float* dst) {
      DenseConvGeometry dg{in.x, in.y, in.z, out.x, out.y, out.z, 3, 1, d, d, row0};
      ConvKernelArgs a = data.args(cin, cout);
      a.out = dst + row0 * cout;
      a.dense = &dg;
      a.n_out = n;
      REQUIRE(conv_avx512_has_wino_path(a));
      conv_kernel_for(Isa::avx512)(a);
    };
    std::vector<float> whole(size_t(out.count()) * cout), cut(whole.size());
    run(0, out.count(), whole.data());
    for (int64_t r = 0; r < out.count(); r += 30) run(r, std::min<int64_t>(30, out.count() - r), cut.data());
    CHECK(std::memcmp(whole.data(), cut.data(), whole.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("winograd_dense_path_matches_reference_and_depends_only_on_each_outputs_own_taps") {
  uint64_t seed = 900;
  const Case cases[] = {
      {{45, 4, 3}, {3, 1, 1, 1}, 16, 16, 0},  {{37, 5, 4}, {3, 1, 1, 1}, 32, 32, 0},
      {{29, 4, 3}, {3, 1, 1, 1}, 64, 64, 0},  {{31, 4, 5}, {3, 1, 2, 2}, 64, 64, 0},
      {{23, 5, 5}, {3, 1, 3, 3}, 32, 48, 0},  {{61, 3, 3}, {3, 1, 1, 1}, 16, 24, 16},
      {{17, 3, 4}, {3, 1, 2, 2}, 64, 72, 64}, {{40, 3, 3}, {3, 1, 1, 1}, 256, 16, 0},
      {{9, 3, 3}, {3, 1, 1, 1}, 128, 20, 0},  {{2, 3, 3}, {3, 1, 1, 1}, 16, 16, 0},
      {{1, 4, 3}, {3, 1, 2, 2}, 32, 9, 0},    {{70, 4, 3}, {3, 1, 1, 0}, 16, 33, 0},
  };
  for (const Case& c : cases) {
    const Layer L = case_layer(c, ++seed, true);
    if (isa_supported(Isa::avx512)) {  // F(2x2x2, 3x3x3) for more than 16 output channels (16 up to 64 inputs), the direct paths below
      INFO(describe(L));
      const float any = 0.f;  // only whether weights_wino is set matters here
      CHECK(takes_path(c, &any, conv_avx512_has_wino_path) == (c.cout > 16 || (c.cout == 16 && c.cin <= 64)));
    }
    check_layer(L);
  }
  if (!isa_supported(Isa::avx512)) return;

  // Own taps only: a call over one line segment, inputs outside the union of
  // its outputs' taps set to NaN.
  for (const Geometry g : {Geometry{3, 1, 1, 1}, Geometry{3, 1, 2, 2}, Geometry{3, 1, 3, 3}}) {
    const Grid in{26, 7, 7};
    const Grid out = output_grid(in, g);
    const int cin = 32, cout = 32, K = 27;
    INFO("dilation " << g.dilation);
    WinoData data(in, cin, cout, uint64_t(77 + g.dilation));
    auto& [x, w, bias, ww, scratch] = data;
    DenseConvGeometry dg{in.x, in.y, in.z, out.x, out.y, out.z, 3, 1, g.dilation, g.padding, 0};
    const int oy = 3, oz = 3;
    for (auto [x0, x1] : {std::pair{5, 6}, std::pair{6, 7}, std::pair{3, 12}, std::pair{0, 1}, std::pair{25, 26}}) {
      INFO("x " << x0 << ".." << x1);
      ConvKernelArgs a;
      a.in_stride = a.cin = cin;
      a.K = K;
      a.weights = w.data();
      a.weights_wino = ww.data();
      a.bias = bias.data();
      a.cout = cout;
      a.out_stride = cout;
      a.scratch = scratch.get();
      a.relu = false;
      dg.row0 = (int64_t(oz) * out.y + oy) * out.x + x0;
      a.dense = &dg;
      a.n_out = x1 - x0;
      CHECK(conv_avx512_has_wino_path(a));
      std::vector<float> clean(size_t(a.n_out) * cout), poisoned(clean.size());
      a.in = x.data();
      a.out = clean.data();
      conv_kernel_for(Isa::avx512)(a);
      std::vector<float> xp = x;
      for (int z = 0; z < in.z; ++z)
        for (int y = 0; y < in.y; ++y)
          for (int xx = 0; xx < in.x; ++xx) {
            bool read = false;
            for (int ox = x0; ox < x1; ++ox)
              for (int k = 0; k < 3; ++k)
                for (int ky = 0; ky < 3; ++ky)
                  for (int kz = 0; kz < 3; ++kz)
                    read |= xx == ox - g.padding + k * g.dilation && y == oy - g.padding + ky * g.dilation &&
                            z == oz - g.padding + kz * g.dilation;
            if (!read)
              std::fill_n(xp.begin() + ((int64_t(z) * in.y + y) * in.x + xx) * cin, cin,
                          std::numeric_limits<float>::quiet_NaN());
          }
      a.in = xp.data();
      a.out = poisoned.data();
      conv_kernel_for(Isa::avx512)(a);
      CHECK(std::memcmp(clean.data(), poisoned.data(), clean.size() * sizeof(float)) == 0);
    }

    // A constant input: every interior output (both members of a tile) and the
    // far field's one-voxel geometry over a constant window give the same bits.
    std::vector<float> xc(x.size());
    for (int64_t r = 0; r < in.count(); ++r) std::copy_n(x.begin(), cin, xc.begin() + r * cin);
    std::vector<float> all(size_t(out.count()) * cout);
    ConvKernelArgs a = data.args(cin, cout);
    a.in = xc.data();
    dg.row0 = 0;
    a.dense = &dg;
    a.n_out = out.count();
    a.out = all.data();
    conv_kernel_for(Isa::avx512)(a);
    const int ext = 2 * g.dilation + 1;
    std::vector<float> window(size_t(ext) * ext * ext * cin), one(static_cast<size_t>(cout));
    for (int64_t r = 0; r < int64_t(ext) * ext * ext; ++r) std::copy_n(x.begin(), cin, window.begin() + r * cin);
    DenseConvGeometry wg{ext, ext, ext, 1, 1, 1, 3, 1, g.dilation, 0, 0};
    a.in = window.data();
    a.dense = &wg;
    a.n_out = 1;
    a.out = one.data();
    conv_kernel_for(Isa::avx512)(a);
    int64_t differ = 0, interior = 0;
    const int lo = g.dilation, hi_x = out.x - g.dilation, hi_y = out.y - g.dilation, hi_z = out.z - g.dilation;
    for (int z = lo; z < hi_z; ++z)
      for (int y = lo; y < hi_y; ++y)
        for (int xx = lo; xx < hi_x; ++xx, ++interior)
          differ += std::memcmp(all.data() + ((int64_t(z) * out.y + y) * out.x + xx) * cout, one.data(),
                                sizeof(float) * cout) != 0;
    CHECK(interior > 0);
    CHECK(differ == 0);

    // Tile groups (ConvKernelArgs::wino_grouped): a call over x0..x1 of a base
    // line that also computes its group's other lines gives all of them the
    // bits of the whole-grid call (which groups whole lines itself); the
    // grid leaves some base lines without a y partner, some without a z
    // partner, and some with neither (not paired).
    const Grid pin{19, 2 * g.dilation + 5, 2 * g.dilation + 3};
    const Grid pout = output_grid(pin, g);
    std::vector<float> xq(size_t(pin.count()) * cin), whole(size_t(pout.count()) * cout);
    std::mt19937_64 rng(uint64_t(177 + g.dilation));
    std::uniform_real_distribution<float> uni(-1.f, 1.f);
    for (float& v : xq) v = uni(rng);
    DenseConvGeometry pg{pin.x, pin.y, pin.z, pout.x, pout.y, pout.z, 3, 1, g.dilation, g.padding, 0};
    a.in = xq.data();
    a.dense = &pg;
    a.n_out = pout.count();
    a.out = whole.data();
    a.wino_grouped = false;
    conv_kernel_for(Isa::avx512)(a);
    CHECK(wino_member_offset(pg, 1, 0) == int64_t(g.dilation) * pout.x);
    CHECK(wino_member_offset(pg, 0, 1) == int64_t(g.dilation) * pout.x * pout.y);
    int64_t calls = 0, no_y = 0, no_z = 0;
    for (int z = 0; z < pout.z; ++z)
      for (int y = 0; y < pout.y; ++y) {
        const WinoGroup grp = wino_group(pg, int64_t(z) * pout.y + y);
        if (grp.my != 0 || grp.mz != 0 || grp.present == 1u) continue;
        no_y += !(grp.present & 2u);
        no_z += !(grp.present & 4u);
        for (auto [x0, x1] : {std::pair{0, 19}, std::pair{3, 4}, std::pair{5, 13}}) {
          std::vector<float> got(whole.size(), -7.f);
          pg.row0 = (int64_t(z) * pout.y + y) * pout.x + x0;
          a.n_out = x1 - x0;
          a.out = got.data() + pg.row0 * cout;
          a.wino_grouped = true;
          conv_kernel_for(Isa::avx512)(a);
          ++calls;
          for (int b = 0; b < 4; ++b) {
            const int64_t r = pg.row0 + wino_member_offset(pg, b & 1, b >> 1);
            if (!(grp.present >> b & 1u)) continue;
            CHECK(std::memcmp(got.data() + r * cout, whole.data() + r * cout, sizeof(float) * size_t(a.n_out * cout)) == 0);
            if (x1 < pout.x) CHECK(got[size_t((r + a.n_out) * cout)] == -7.f);  // nothing beyond the run
          }
          int64_t stored = 0;
          for (float v : got) stored += v != -7.f;
          CHECK(stored == int64_t(grp.members()) * a.n_out * cout);  // nothing else
        }
      }
    CHECK(calls > 0);
    CHECK(no_y > 0);
    CHECK(no_z > 0);
    // Every other kernel serves a grouped call line by line (conv_ungroup):
    // the reference and AVX2 over one group equal their calls line by line.
    int last_base = pout.z - 1;  // the last base plane: its groups lack a z partner
    while (wino_group(pg, int64_t(last_base) * pout.y).mz != 0) --last_base;
    for (const int z : {0, last_base}) {
      const WinoGroup grp = wino_group(pg, int64_t(z) * pout.y);
      REQUIRE(grp.my == 0);
      REQUIRE(grp.mz == 0);
      REQUIRE(grp.present != 1u);
      pg.row0 = int64_t(z) * pout.y * pout.x + 2;
      a.n_out = 9;
      std::vector<ConvKernelFn> fns{&conv_kernel_reference};
      if (isa_supported(Isa::avx2)) fns.push_back(conv_kernel_for(Isa::avx2));
      for (ConvKernelFn fn : fns) {
        std::vector<float> paired_out(whole.size(), -7.f), single(whole.size(), -7.f);
        a.wino_grouped = true;
        a.out = paired_out.data() + pg.row0 * cout;
        fn(a);
        a.wino_grouped = false;
        const int64_t base = pg.row0;
        for (int b = 0; b < 4; ++b) {
          if (!(grp.present >> b & 1u)) continue;
          pg.row0 = base + wino_member_offset(pg, b & 1, b >> 1);
          a.out = single.data() + pg.row0 * cout;
          fn(a);
          CHECK(paired_out[size_t(pg.row0 * cout)] != -7.f);
        }
        pg.row0 = base;
        CHECK(std::memcmp(paired_out.data(), single.data(), sizeof(float) * single.size()) == 0);
      }
    }
    a.wino_grouped = false;
  }
}

// The engine splits rows into fixed tiles and hands them to OpenMP threads
// statically: 1 and 2 threads must give the same bits, through a table and
// through a dense geometry.
TEST_CASE("fast_kernels_give_identical_bits_with_1_and_2_threads_over_fixed_tiles") {
  const Grid in{33, 7, 6};
  for (const Geometry g : {Geometry{3, 1, 1, 1}, Geometry{7, 2, 1, 3}})
    for (int cin : {1, 32}) {
      const Grid out = output_grid(in, g);
      const int K = g.kernel * g.kernel * g.kernel, cout = 16;
      INFO("kernel " << g.kernel << " cin " << cin);
      const int64_t n_out = out.count();
      std::mt19937_64 rng(uint64_t(K + cin));
      std::uniform_real_distribution<float> uni(-1.f, 1.f);
      std::vector<float> x(size_t(in.count()) * cin), w(size_t(K) * cin * cout), bias(static_cast<size_t>(cout));
      for (float& v : x) v = uni(rng);
      for (float& v : w) v = uni(rng);
      for (float& v : bias) v = uni(rng);
      const std::vector<int32_t> nbr = grid_table(in, out, g, std::vector<bool>(size_t(in.count()), true));
      DenseConvGeometry dg{in.x, in.y, in.z, out.x, out.y, out.z, g.kernel, g.stride, g.dilation, g.padding, 0};
      for (Isa isa : kernel_isas())
        for (bool dense : {false, true}) {
          INFO("isa=" << std::string(isa_name(isa)) << " dense=" << dense);
          const ConvKernelFn fn = conv_kernel_for(isa);
          std::vector<float> result[2];
          for (int threads : {1, 2}) {
            std::vector<float>& o = result[threads - 1];
            o.assign(size_t(n_out) * cout, 0.f);
            const int64_t tile = 64, tiles = (n_out + tile - 1) / tile;
#pragma omp parallel for schedule(static) num_threads(threads)
            for (int64_t t = 0; t < tiles; ++t) {
              const int64_t begin = t * tile, end = std::min(n_out, begin + tile);
              DenseConvGeometry tg = dg;
              tg.row0 = begin;
              ConvKernelArgs a;
              a.in = x.data();
              a.in_stride = cin;
              a.cin = cin;
              a.K = K;
              a.nbr = dense ? nullptr : nbr.data() + begin * K;
              a.dense = dense ? &tg : nullptr;
              a.n_out = end - begin;
              a.weights = w.data();
              a.bias = bias.data();
              a.out = o.data() + begin * cout;
              a.out_stride = cout;
              a.cout = cout;
              a.relu = true;
              fn(a);
            }
          }
          CHECK(std::memcmp(result[0].data(), result[1].data(), result[0].size() * sizeof(float)) == 0);
        }
    }
}

// SSC_ISA=avx2 must send conv_kernel() itself to the AVX2 kernel (the
// fallback a machine without AVX-512 runs): checked in a child process.
TEST_CASE("conv_kernel_dispatches_to_the_isa_SSC_ISA_names") {
  const char* env = std::getenv("SSC_ISA");
  if (env && std::string(env) == "avx2") {
    CHECK(selected_isa() == Isa::avx2);
    CHECK(bool(conv_kernel_fast() == &conv_kernel_avx2));
    Layer L;
    L.in = Grid{27, 6, 5};
    L.cin = 32;
    L.cout = 24;
    L.seed = 41;
    check_layer(L);  // includes conv_kernel_for(avx2) == what conv_kernel() now runs
    return;
  }
  if (env) return;  // another forced ISA: nothing to check here
  if (isa_supported(Isa::avx512)) CHECK(bool(conv_kernel_fast() == &conv_kernel_avx512));
  if (isa_supported(Isa::avx2)) run_self_with_isa("avx2", "conv_kernel_dispatches_to_the_isa_SSC_ISA_names");
}

// A kernel whose implied table does not fit the 64 KiB stack chunk even for
// one row (26^3 = 17,576 offsets) is still computed, entry by entry.
TEST_CASE("dense_calls_whose_kernel_is_too_big_for_the_stack_table_match_reference") {
  const Grid in{27, 26, 26};
  const Geometry g{26, 1, 1, 0};
  const Grid out = output_grid(in, g);  // 2 x 1 x 1
  const int K = 26 * 26 * 26, cout = 3;
  std::mt19937_64 rng(26);
  std::uniform_real_distribution<float> uni(-1.f, 1.f);
  std::vector<float> x(size_t(in.count())), w(size_t(K) * cout), bias(static_cast<size_t>(cout));
  for (float& v : x) v = uni(rng);
  for (float& v : w) v = uni(rng);
  for (float& v : bias) v = uni(rng);
  DenseConvGeometry dg{in.x, in.y, in.z, out.x, out.y, out.z, g.kernel, g.stride, g.dilation, g.padding, 0};
  ConvKernelArgs a;
  a.in = x.data();
  a.in_stride = 1;
  a.cin = 1;
  a.K = K;
  a.dense = &dg;
  a.n_out = out.count();
  a.weights = w.data();
  a.bias = bias.data();
  a.cout = cout;
  a.out_stride = cout;
  std::vector<float> ref(size_t(out.count()) * cout), got(ref.size());
  a.out = ref.data();
  conv_kernel_reference(a);
  for (Isa isa : kernel_isas()) {
    INFO("isa=" << std::string(isa_name(isa)));
    a.out = got.data();
    conv_kernel_for(isa)(a);
    for (size_t i = 0; i < ref.size(); ++i) CHECK(std::fabs(got[i] - ref[i]) <= 1e-3f * (1.f + std::fabs(ref[i])));
  }
}

// The portable path is what conv_kernel() runs when SSC_ISA=portable: re-run
// these cases in such a child process.
TEST_CASE("portable_kernel_matches_reference_on_grid_tables_when_forced_by_SSC_ISA") {
  if (conv_kernel_fast() == nullptr) return;  // this process already tests it
  run_self_with_portable_isa("fast_kernels_match_reference_on_*");
}

// bf16 mode (ConvKernelArgs::weights_bf16) on the AVX-512 kernel's dense path:
// against conv_kernel_reference_bf16 (inputs and weights rounded to bfloat16,
// sums in double) to float32 accumulation error; against the float32
// reference to bfloat16 error only; bitwise the same whole and in odd pieces;
// and the calls the path does not take give the float32 bits.
TEST_CASE("bf16_dense_path_matches_the_bf16_reference_and_does_not_depend_on_how_rows_are_grouped") {
  if (!cpu_features().avx512_bf16) {
    MESSAGE("this CPU has no AVX512_BF16: the bf16 path is not tested here");
    return;
  }
  const Case cases[] = {
      {{13, 5, 4}, {3, 1, 1, 1}, 16, 16, 0}, {{13, 5, 4}, {3, 1, 1, 1}, 16, 13, 0},
      {{27, 6, 5}, {3, 1, 2, 2}, 32, 33, 0}, {{27, 6, 5}, {3, 2, 1, 1}, 64, 64, 0},
      {{29, 4, 5}, {3, 1, 1, 1}, 16, 80, 11}, {{64, 7, 3}, {3, 1, 1, 1}, 32, 32, 0},
      {{64, 5, 3}, {3, 1, 1, 1}, 64, 12, 16}, {{20, 6, 5}, {5, 1, 1, 2}, 16, 8, 0},
      {{13, 5, 4}, {3, 1, 1, 1}, 256, 16, 11}, {{27, 4, 3}, {3, 1, 2, 2}, 128, 33, 0},
  };
  uint64_t seed = 900;
  for (const Case& c : cases) {
    const Grid out = output_grid(c.in, c.g);
    const int K = c.g.kernel * c.g.kernel * c.g.kernel;
    const int64_t n_in = c.in.count(), n_out = out.count(), in_stride = c.cin + c.in_pad;
    INFO("grid " << c.in.x << "x" << c.in.y << "x" << c.in.z << " k" << c.g.kernel << " s" << c.g.stride << " d"
                 << c.g.dilation << " cin " << c.cin << " cout " << c.cout << " in_pad " << c.in_pad);
    std::mt19937_64 rng(++seed);
    std::uniform_real_distribution<float> uni(-1.f, 1.f);
    std::vector<float> in(size_t(n_in * in_stride)), w(size_t(K) * c.cin * c.cout), bias(size_t(c.cout)),
        res(size_t(n_out) * c.cout);
    for (float& x : in) x = uni(rng);
    for (float& x : w) x = uni(rng);
    for (float& x : bias) x = uni(rng);
    for (float& x : res) x = uni(rng);
    const std::vector<uint32_t> wb = pack_conv_weights_bf16(w.data(), K, c.cin, c.cout);
    DenseConvGeometry dg;
    dg.in_x = c.in.x, dg.in_y = c.in.y, dg.in_z = c.in.z;
    dg.out_x = out.x, dg.out_y = out.y, dg.out_z = out.z;
    dg.kernel = c.g.kernel, dg.stride = c.g.stride, dg.dilation = c.g.dilation, dg.padding = c.g.padding;
    AlignedFloats scratch(conv_kernel_scratch_floats(c.cin, K, c.cout));
    ConvKernelArgs a;
    a.in = in.data();
    a.in_stride = in_stride;
    a.cin = c.cin;
    a.K = K;
    a.n_out = n_out;
    a.weights = w.data();
    a.weights_bf16 = wb.data();
    a.bias = bias.data();
    a.residual = (seed % 2) ? res.data() : nullptr;
    a.residual_stride = c.cout;
    a.cout = c.cout;
    a.out_stride = c.cout;
    a.relu = seed % 3 != 0;
    a.scratch = scratch.get();
    a.dense = &dg;
    REQUIRE(conv_kernel_uses_bf16(a) == (selected_isa() == Isa::avx512));
    if (selected_isa() != Isa::avx512) return;  // SSC_ISA caps the choice below avx512
    std::vector<float> ref16(size_t(n_out) * c.cout), ref32(ref16.size()), whole(ref16.size()), split(ref16.size());
    a.out = ref16.data();
    conv_kernel_reference_bf16(a);
    a.out = ref32.data();
    conv_kernel_reference(a);
    a.out = whole.data();
    conv_kernel_avx512(a);
    float scale = 1.f, worst16 = 0.f, worst32 = 0.f;
    for (float v : ref32) scale = std::max(scale, std::fabs(v));
    for (size_t i = 0; i < whole.size(); ++i) {
      worst16 = std::max(worst16, std::fabs(whole[i] - ref16[i]));
      worst32 = std::max(worst32, std::fabs(whole[i] - ref32[i]));
    }
    INFO("worst |diff| vs bf16 reference " << worst16 << ", vs fp32 reference " << worst32 << ", scale " << scale);
    CHECK(worst16 <= 2e-5f * scale);
    CHECK(worst32 <= 2e-2f * scale);  // bfloat16 keeps 8 significant bits
    CHECK(worst32 > worst16);         // the path really rounded to bf16
    const int64_t pieces[] = {1, 5, 23, 2, 64, 13, 7};
    int64_t begin = 0;
    for (int p = 0; begin < n_out; ++p) {
      const int64_t len = std::min(pieces[p % 7], n_out - begin);
      ConvKernelArgs b = a;
      DenseConvGeometry tg = dg;
      tg.row0 = begin;
      b.dense = &tg;
      b.n_out = len;
      b.out = split.data() + begin * c.cout;
      b.residual = a.residual ? res.data() + begin * c.cout : nullptr;
      conv_kernel_avx512(b);
      begin += len;
    }
    CHECK(std::memcmp(whole.data(), split.data(), whole.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("bf16_weights_are_ignored_where_the_kernel_has_no_bf16_path") {
  // A table call (no geometry) and a one-channel geometry: float32 bits.
  const Grid in{13, 5, 4};
  const Geometry g{3, 1, 1, 1};
  const Grid out = output_grid(in, g);
  const int K = 27;
  for (int cin : {1, 16}) {
    INFO("cin " << cin);
    std::mt19937_64 rng(77 + cin);
    std::uniform_real_distribution<float> uni(-1.f, 1.f);
    std::vector<float> x(size_t(in.count()) * cin), w(size_t(K) * cin * 16);
    for (float& v : x) v = uni(rng);
    for (float& v : w) v = uni(rng);
    const std::vector<bool> active(size_t(in.count()), true);
    const std::vector<int32_t> nbr = grid_table(in, out, g, active);
    const std::vector<uint32_t> wb = cin % 2 ? std::vector<uint32_t>(size_t(K) * 16 * 8, 0u)
                                             : pack_conv_weights_bf16(w.data(), K, cin, 16);
    DenseConvGeometry dg;
    dg.in_x = in.x, dg.in_y = in.y, dg.in_z = in.z, dg.out_x = out.x, dg.out_y = out.y, dg.out_z = out.z;
    // (Without these the geometry is 1x1x1 against K = 27: the AVX2 kernel's
    // table then held 26 unwritten entries a row, found under an emulated
    // Haswell by scripts/emulated_cpus.sh.)
    dg.kernel = g.kernel, dg.stride = g.stride, dg.dilation = g.dilation, dg.padding = g.padding;
    AlignedFloats scratch(conv_kernel_scratch_floats(cin, K, 16));
    ConvKernelArgs a;
    a.in = x.data();
    a.in_stride = cin;
    a.cin = cin;
    a.K = K;
    a.n_out = out.count();
    a.weights = w.data();
    a.cout = 16;
    a.out_stride = 16;
    a.scratch = scratch.get();
    std::vector<float> plain(size_t(out.count()) * 16), with(plain.size());
    if (cin == 16) a.nbr = nbr.data();
    else a.dense = &dg;
    a.out = plain.data();
    conv_kernel(a);
    a.weights_bf16 = wb.data();
    CHECK_FALSE(conv_kernel_uses_bf16(a));
    a.out = with.data();
    conv_kernel(a);
    CHECK(std::memcmp(plain.data(), with.data(), plain.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("bf16_rounding_is_to_nearest_even_and_keeps_nan_and_infinity") {
  CHECK(to_bf16(1.0f) == 0x3f80);
  CHECK(from_bf16(to_bf16(1.0f)) == 1.0f);
  // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties to even (1.0).
  CHECK(to_bf16(1.0f + 1.0f / 256) == 0x3f80);
  // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: to even (1 + 2^-6).
  CHECK(to_bf16(1.0f + 3.0f / 256) == 0x3f82);
  CHECK(to_bf16(-2.0f) == 0xc000);
  CHECK(std::isinf(from_bf16(to_bf16(INFINITY))));
  CHECK(std::isnan(from_bf16(to_bf16(NAN))));
  CHECK(std::isinf(from_bf16(to_bf16(3.4e38f))));  // rounds past the largest bf16
}
