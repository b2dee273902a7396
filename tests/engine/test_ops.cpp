// Every op's optimised path against its reference kernel, over awkward shapes.
#include <doctest/doctest.h>

#include <algorithm>
#include <random>

#include "engine_test_util.h"
#include "kernels/conv_kernel.h"
#include "kernels/reference.h"
#include "tensor/ops.h"

using namespace ssc;
using namespace ssc::engine;

namespace {

struct Scratch {
  std::vector<float> f;
  std::vector<int32_t> t;
  OpScratch make(int threads, int cin, int K, int cout) {
    OpScratch s;
    s.threads = threads;
    s.floats_per_thread = conv_scratch_floats(cin, K, cout);
    s.table_per_thread = map_scratch_entries(K);
    f.assign(s.floats_per_thread * size_t(threads), 0.f);
    t.assign(s.table_per_thread * size_t(threads), 0);
    s.floats = f.data();
    s.table = t.data();
    return s;
  }
};

SparseTensor fast_conv(const SparseTensor& in, const CoordSetPtr& out_set, const std::vector<float>& w,
                       const std::vector<float>& bias, int cout, MapGeometry g, bool relu, int threads = 1,
                       const SparseTensor* residual = nullptr) {
  KernelMap map(in.set, out_set, g);
  const auto packed = g.transposed ? pack_deconv_weights(w.data(), in.channels, cout, g.kernel)
                                   : pack_conv_weights(w.data(), cout, in.channels, g.kernel);
  SparseTensor out(out_set, cout);
  Scratch sc;
  ConstFeatureView res;
  if (residual) res = residual->view();
  run_conv(map, in.view(), packed.data(), bias.empty() ? nullptr : bias.data(), residual ? &res : nullptr, out.view(),
           relu, sc.make(threads, in.channels, g.volume(), cout));
  return out;
}

// Independent of everything in the engine: zero-padded dense conv on NCDHW.
std::vector<float> naive_dense_conv(const std::vector<float>& x, int cin, GridDims d, const std::vector<float>& w,
                                    const std::vector<float>& b, int cout, int k, int s, int dil, int pad,
                                    GridDims& od) {
  auto ext = [&](int n) { return (n + 2 * pad - dil * (k - 1) - 1) / s + 1; };
  od = GridDims{ext(d.x), ext(d.y), ext(d.z)};
  std::vector<float> y(size_t(od.count() * cout));
  for (int co = 0; co < cout; ++co)
    for (int z = 0; z < od.z; ++z)
      for (int yy = 0; yy < od.y; ++yy)
        for (int xx = 0; xx < od.x; ++xx) {
          double acc = b.empty() ? 0.0 : b[size_t(co)];
          for (int ci = 0; ci < cin; ++ci)
            for (int kz = 0; kz < k; ++kz)
              for (int ky = 0; ky < k; ++ky)
                for (int kx = 0; kx < k; ++kx) {
                  const int iz = z * s - pad + kz * dil, iy = yy * s - pad + ky * dil, ix = xx * s - pad + kx * dil;
                  if (!d.contains(ix, iy, iz)) continue;
                  acc += double(x[size_t(ci * d.count() + d.index(ix, iy, iz))]) *
                         double(w[size_t((((co * cin + ci) * k + kz) * k + ky) * k + kx)]);
                }
          y[size_t(co * od.count() + od.index(xx, yy, z))] = float(acc);
        }
  return y;
}

}  // namespace

TEST_CASE("conv_kernel_matches_its_contract_reference_with_slices_residual_and_missing_rows") {
  for (int cin : {1, 13, 16, 17})
    for (int cout : {1, 13, 16, 17})
      for (int K : {1, 8, 27}) {
        const int64_t n_in = 50, n_out = 150;  // not a multiple of the tile
        const int64_t in_stride = cin + 3, out_stride = cout + 5;
        auto in = test::random_values(size_t(n_in * in_stride), 1);
        auto w = test::random_values(size_t(K * cin * cout), 2);
        auto bias = test::random_values(size_t(cout), 3);
        auto res = test::random_values(size_t(n_out * cout), 4);
        std::vector<int32_t> nbr(size_t(n_out * K));
        std::mt19937 rng(uint32_t(cin * 100 + cout + K));
        const int density = K == 1 ? 90 : (cin == 13 ? 20 : 85);  // exercise both strategies
        for (auto& e : nbr) e = int32_t(rng() % 100) < density ? int32_t(rng() % n_in) : -1;
        std::vector<float> out_fast(size_t(n_out * out_stride), 7.f), out_ref = out_fast;
        ConvKernelArgs a;
        a.in = in.data();
        a.in_stride = in_stride;
        a.cin = cin;
        a.nbr = nbr.data();
        a.K = K;
        a.n_out = n_out;
        a.weights = w.data();
        a.bias = (cout % 2) ? bias.data() : nullptr;
        a.residual = (cin % 2) ? res.data() : nullptr;
        a.residual_stride = cout;
        a.cout = cout;
        a.out_stride = out_stride;
        a.relu = K != 8;
        std::vector<float> scratch(conv_kernel_scratch_floats(cin, K, cout));
        a.scratch = scratch.data();
        a.out = out_fast.data();
        conv_kernel(a);
        a.out = out_ref.data();
        conv_kernel_reference(a);
        CHECK(test::rel_diff(out_fast, out_ref) < 1e-5f);
        for (int64_t o = 0; o < n_out; ++o)  // the padding columns are untouched
          for (int64_t c = cout; c < out_stride; ++c) CHECK(out_fast[size_t(o * out_stride + c)] == 7.f);
      }
}

TEST_CASE("conv3d_matches_reference_for_every_kernel_stride_and_dilation_dense_and_sparse") {
  const GridDims d{7, 5, 9};
  const int chans[4][2] = {{1, 13}, {13, 16}, {16, 17}, {17, 1}};
  int variant = 0;
  for (int k : {1, 3, 5, 7})
    for (int s : {1, 2})
      for (int dil : {1, 2, 3}) {
        if (k == 1 && dil > 1) continue;
        const int cin = chans[variant % 4][0], cout = chans[variant % 4][1];
        ++variant;
        const int pad = dil * (k - 1) / 2;
        const MapGeometry g{k, s, dil, pad, false};
        const GridDims od = map_output_dims(d, g);
        CAPTURE(k);
        CAPTURE(s);
        CAPTURE(dil);
        auto w = test::random_values(size_t(cout * cin * k * k * k), 11);
        auto b = test::random_values(size_t(cout), 12);
        // Dense.
        auto in = test::random_tensor(CoordSet::full(d), cin, 13);
        auto out_set = CoordSet::full(od);
        auto fast = fast_conv(in, out_set, w, b, cout, g, variant % 2 == 0);
        auto ref = reference::conv3d(in, out_set, w.data(), b.data(), cout, k, s, dil, pad, variant % 2 == 0);
        CHECK(test::rel_diff(fast.features, ref.features) < 1e-5f);
        // Sparse: random active input and output subsets.
        auto sin = test::random_tensor(test::random_set(d, 0.35, uint32_t(variant)), cin, 14);
        auto sout = test::random_set(od, 0.5, uint32_t(variant + 50));
        auto sfast = fast_conv(sin, sout, w, {}, cout, g, false);
        auto sref = reference::conv3d(sin, sout, w.data(), nullptr, cout, k, s, dil, pad, false);
        CHECK(test::rel_diff(sfast.features, sref.features) < 1e-5f);
      }
}

TEST_CASE("dense_conv_equals_naive_zero_padded_dense_convolution") {
  const GridDims d{7, 5, 9};
  for (auto [k, s, dil] : {std::tuple{3, 1, 1}, {3, 1, 2}, {7, 2, 1}, {5, 2, 3}, {1, 1, 1}, {3, 2, 1}}) {
    const int cin = 3, cout = 5, pad = dil * (k - 1) / 2;
    auto x = test::random_values(size_t(cin * d.count()), 21);
    auto w = test::random_values(size_t(cout * cin * k * k * k), 22);
    auto b = test::random_values(size_t(cout), 23);
    GridDims od;
    auto naive = naive_dense_conv(x, cin, d, w, b, cout, k, s, dil, pad, od);
    auto set = CoordSet::full(d);
    SparseTensor in(set, cin);
    gather_dense(x.data(), cin, *set, in.view());
    auto out = fast_conv(in, CoordSet::full(od), w, b, cout, MapGeometry{k, s, dil, pad, false}, false);
    std::vector<float> dense(size_t(od.count() * cout));
    scatter_dense(out.view(), *out.set, dense.data(), 0.f);
    CHECK(test::rel_diff(dense, naive) < 1e-5f);
  }
}

TEST_CASE("sparse_conv_equals_dense_conv_of_the_zero_filled_volume_on_active_outputs") {
  const GridDims d{9, 7, 5};
  const int cin = 16, cout = 13;
  auto set = test::random_set(d, 0.3, 31);
  auto in = test::random_tensor(set, cin, 32);
  std::vector<float> dense_in(size_t(d.count() * cin));
  scatter_dense(in.view(), *set, dense_in.data(), 0.f);
  auto w = test::random_values(size_t(cout * cin * 27), 33);
  auto b = test::random_values(size_t(cout), 34);
  GridDims od;
  auto naive = naive_dense_conv(dense_in, cin, d, w, b, cout, 3, 1, 2, 2, od);
  auto out = fast_conv(in, set, w, b, cout, MapGeometry{3, 1, 2, 2, false}, false);
  for (int64_t r = 0; r < out.rows(); ++r)
    for (int c = 0; c < cout; ++c)
      CHECK(std::abs(out.row(r)[c] - naive[size_t(c * od.count() + set->linear(r))]) < 2e-5f);
}

TEST_CASE("deconv3d_matches_the_scatter_form_reference_including_generative_outputs") {
  const GridDims coarse{4, 3, 5};
  const MapGeometry g{2, 2, 1, 0, true};
  const GridDims fine = map_output_dims(coarse, g);
  for (auto [cin, cout] : {std::pair{1, 13}, {16, 17}, {17, 16}}) {
    auto w = test::random_values(size_t(cin * cout * 8), 41);
    auto b = test::random_values(size_t(cout), 42);
    auto in = test::random_tensor(CoordSet::full(coarse), cin, 43);
    auto fast = fast_conv(in, CoordSet::full(fine), w, b, cout, g, true);
    auto ref = reference::deconv3d(in, CoordSet::full(fine), w.data(), b.data(), cout, 2, 2, 1, 0, true);
    CHECK(test::rel_diff(fast.features, ref.features) < 1e-5f);
    // Sparse coarse set, full fine set: fine voxels without a coarse parent are
    // generated from the bias alone.
    auto sin = test::random_tensor(test::random_set(coarse, 0.4, 44), cin, 45);
    auto sfast = fast_conv(sin, CoordSet::full(fine), w, b, cout, g, false);
    auto sref = reference::deconv3d(sin, CoordSet::full(fine), w.data(), b.data(), cout, 2, 2, 1, 0, false);
    CHECK(test::rel_diff(sfast.features, sref.features) < 1e-5f);
  }
}

// A transposed conv whose kernel equals its stride, between full grids, runs
// as 1x1 calls per output line and offset (ops.cpp, run_disjoint_transposed).
// Against the table path (the same kernel through the transposed map's
// table: the same products in the same order, so the same bits), the
// contract's reference, every thread count, rows given as ranges, and a
// residual that is the output itself (as the engine runs Real-Time's `up`).
TEST_CASE("disjoint_transposed_conv_gives_the_table_paths_bits_with_ranges_residual_and_any_thread_count") {
  struct Shape {
    int cin, cout, s;
    GridDims coarse;
  };
  for (const Shape& sh : {Shape{1, 13, 2, {4, 3, 5}}, Shape{16, 17, 2, {5, 3, 2}}, Shape{32, 16, 2, {15, 9, 4}},
                          Shape{64, 32, 2, {3, 4, 3}}, Shape{17, 5, 3, {3, 2, 3}}, Shape{128, 64, 2, {2, 3, 2}}}) {
    CAPTURE(sh.cin);
    CAPTURE(sh.cout);
    CAPTURE(sh.s);
    const MapGeometry g{sh.s, sh.s, 1, 0, true};
    const GridDims fine = map_output_dims(sh.coarse, g);
    REQUIRE(fine == GridDims{sh.coarse.x * sh.s, sh.coarse.y * sh.s, sh.coarse.z * sh.s});
    const int K = g.volume();
    auto w = test::random_values(size_t(sh.cin * sh.cout * K), 81);
    auto b = test::random_values(size_t(sh.cout), 82);
    auto in = test::random_tensor(CoordSet::full(sh.coarse), sh.cin, 83);
    auto res = test::random_tensor(CoordSet::full(fine), sh.cout, 84);
    const auto packed = pack_deconv_weights(w.data(), sh.cin, sh.cout, sh.s);
    KernelMap map(in.set, CoordSet::full(fine), g);
    const int64_t rows = fine.count();
    // The table path and the reference, over the whole grid in one call each.
    std::vector<int32_t> table(size_t(rows * K));
    const int32_t* t = map.range(0, rows, table.data());
    std::vector<float> scratch(conv_kernel_scratch_floats(sh.cin, K, sh.cout));
    auto table_call = [&](std::vector<float>& out, void (*kernel)(const ConvKernelArgs&)) {
      ConvKernelArgs a;
      a.in = in.features.data(), a.in_stride = sh.cin, a.cin = sh.cin;
      a.nbr = t, a.K = K, a.n_out = rows;
      a.weights = packed.data(), a.bias = b.data();
      a.residual = res.features.data(), a.residual_stride = sh.cout;
      a.out = out.data(), a.out_stride = sh.cout, a.cout = sh.cout, a.relu = true;
      a.scratch = scratch.data();
      kernel(a);
    };
    std::vector<float> by_table(size_t(rows * sh.cout)), ref(size_t(rows * sh.cout));
    table_call(by_table, &conv_kernel);
    table_call(ref, &conv_kernel_reference);
    for (int threads : {1, 2, 3}) {
      CAPTURE(threads);
      SparseTensor out = res;  // the residual is the output, overwritten row by row
      Scratch sc;
      OpScratch os = sc.make(threads, sh.cin, K, sh.cout);
      const ConstFeatureView rv = out.view();
      run_conv(map, in.view(), packed.data(), b.data(), &rv, out.view(), true, os);
      CHECK(out.features == by_table);
      CHECK(test::rel_diff(out.features, ref) < 1e-5f);
      // Only some rows (runs of 1 to 7 voxels, any parity, on some lines):
      // those get the same bits, the others stay as they were.
      std::mt19937 rng(uint32_t(85 + threads));
      std::vector<uint8_t> mask(size_t(rows), 0);
      for (int64_t r = 0; r < rows;) {
        const int64_t n = 1 + int64_t(rng() % 7);
        const bool on = rng() % 2;
        for (int64_t i = r; i < std::min(rows, r + n); ++i) mask[size_t(i)] = on;
        r += n;
      }
      const auto rr = RowRanges::from_mask(fine, mask.data(), 1);
      SparseTensor part(CoordSet::full(fine), sh.cout);
      std::fill(part.features.begin(), part.features.end(), 7.0f);
      os.ranges = rr.get();
      run_conv(map, in.view(), packed.data(), b.data(), nullptr, part.view(), false, os);
      std::vector<float> plain(size_t(rows * sh.cout));
      ConvKernelArgs a;
      a.in = in.features.data(), a.in_stride = sh.cin, a.cin = sh.cin;
      a.nbr = t, a.K = K, a.n_out = rows, a.weights = packed.data(), a.bias = b.data();
      a.out = plain.data(), a.out_stride = sh.cout, a.cout = sh.cout, a.scratch = scratch.data();
      conv_kernel(a);
      int64_t wrong = 0;
      for (int64_t r = 0; r < rows; ++r)
        for (int c = 0; c < sh.cout; ++c) {
          const float got = part.features[size_t(r * sh.cout + c)];
          wrong += mask[size_t(r)] ? got != plain[size_t(r * sh.cout + c)] : got != 7.0f;
        }
      CHECK(wrong == 0);
    }
  }
}

TEST_CASE("maxpool_matches_reference_dense_sparse_and_on_odd_grids") {
  const GridDims d{7, 5, 9};
  const MapGeometry g{2, 2, 1, 0, false};
  const GridDims od = map_output_dims(d, g);
  CHECK(od == GridDims{3, 2, 4});
  for (double density : {1.0, 0.3}) {
    auto in = test::random_tensor(density == 1.0 ? CoordSet::full(d) : test::random_set(d, density, 51), 17, 52);
    auto out_set = CoordSet::full(od);
    KernelMap map(in.set, out_set, g);
    SparseTensor out(out_set, 17);
    Scratch sc;
    run_maxpool(map, in.view(), out.view(), sc.make(2, 17, 8, 17));
    auto ref = reference::maxpool3d(in, out_set, 2, 2);
    CHECK(out.features == ref.features);
  }
}

TEST_CASE("elementwise_ops_match_reference_on_strided_views") {
  auto set = test::random_set({7, 5, 9}, 0.6, 61);
  auto a = test::random_tensor(set, 13, 62), b = test::random_tensor(set, 13, 63);
  auto scale = test::random_values(13, 64), shift = test::random_values(13, 65);
  SparseTensor out(set, 13);
  run_affine(a.view(), scale.data(), shift.data(), true, out.view(), 2);
  CHECK(out.features == reference::affine(a, scale.data(), shift.data(), true).features);
  run_relu(a.view(), out.view(), 2);
  CHECK(out.features == reference::relu(a).features);
  run_add(a.view(), b.view(), false, out.view(), 2);
  CHECK(out.features == reference::add(a, b, false).features);
  run_softmax(a.view(), out.view(), 2);
  CHECK(test::max_abs_diff(out.features, reference::softmax(a).features) < 1e-6f);
  // In place, and rows longer than run_softmax's 1,024-value chunk; the same
  // bits for 1 and 2 threads.
  for (int ch : {13, 1030}) {
    auto w = test::random_tensor(set, ch, 70 + uint32_t(ch));
    for (size_t i = 0; i < w.features.size(); i += 7) w.features[i] *= 30.f;  // spread: exponentials far below 1
    const auto want = reference::softmax(w).features;
    SparseTensor two = w;
    run_softmax(w.view(), w.view(), 1);
    run_softmax(two.view(), two.view(), 2);
    CAPTURE(ch);
    CHECK(test::max_abs_diff(w.features, want) < 1e-6f);
    CHECK(two.features == w.features);
  }
  // Concat into slices of a wider matrix.
  SparseTensor cat(set, 26);
  run_copy(a.view(), FeatureView{cat.features.data(), cat.rows(), 13, 26}, 1);
  run_copy(b.view(), FeatureView{cat.features.data() + 13, cat.rows(), 13, 26}, 1);
  CHECK(cat.features == reference::concat({&a, &b}).features);
}

TEST_CASE("conv_results_are_bitwise_identical_with_one_and_two_threads") {
  const GridDims d{17, 13, 11};
  auto in = test::random_tensor(CoordSet::full(d), 16, 71);
  auto w = test::random_values(size_t(17 * 16 * 27), 72);
  auto b = test::random_values(17, 73);
  const MapGeometry g{3, 1, 2, 2, false};
  auto one = fast_conv(in, CoordSet::full(d), w, b, 17, g, true, 1);
  auto two = fast_conv(in, CoordSet::full(d), w, b, 17, g, true, 2);
  CHECK(one.features == two.features);
}

TEST_CASE("refinement_reference_follows_equations_5_to_7") {
  const Taxonomy t = test::hand_taxonomy();
  // Fine logits prefer "chair" (5) slightly over "sofa" (7); rank 3 says
  // "seating" (3), rank 2 "objects" (2): both are parents of chair and sofa,
  // so the fine preference stays.
  float fine[12] = {0, 0, 0, 0, 0, 2.0f, 0, 1.9f, 0, 0, 0, 0};
  float r3[6] = {0, 0, 0, 5, 0, 0};
  float r2[3] = {0, 0, 5};
  CHECK(reference::refine_voxel(fine, 12, {{3, r3}, {2, r2}}, t) == 5);
  // Rank 1 says "empty": the +1 on empty beats any softmax gap below 1.
  float r1[2] = {4, 1};
  CHECK(reference::refine_voxel(fine, 12, {{1, r1}}, t) == 0);
  // No ranks: plain argmax.
  CHECK(reference::refine_voxel(fine, 12, {}, t) == 5);
  // Ties in a coarse rank give every tied class its 1 (eq. 5 is "equals the max").
  float r2tie[3] = {1, 3, 3};
  float fine2[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.5f};
  CHECK(reference::refine_voxel(fine2, 12, {{2, r2tie}}, t) == 11);
}
