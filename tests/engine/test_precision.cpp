// RunOptions::precision and the frustum policy on a shipped model.
// bf16 runs the full-grid convolutions with 16/32/64
// input channels in bfloat16. Its outputs stay close to float32, differ from
// it (the mode really is on), and are bitwise the same with 1 and 2 threads;
// unknown names and unsupported CPUs are clear errors.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"
#include "test_support.h"

using namespace ssc;

namespace {

test::GraphBuilder bf16_net() {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 16, 3, 1, 1, true);  // one channel: float32 always
  b.conv("c2", "c1", 16, 16, 3, 1, 1, true);   // bf16
  b.conv("c3", "c2", 16, 32, 3, 1, 2, true);   // bf16, dilated
  b.conv("c4", "c3", 32, 64, 3, 1, 1, true);   // bf16
  b.conv("fine", "c4", 64, 12, 1);             // 1x1: float32
  b.g.outputs = {{"fine", "fine"}};
  return b;
}

std::vector<float> fine(const Model& m, const std::vector<float>& x, GridDims d, Precision p, int threads) {
  RunOptions o;
  o.precision = p;
  o.threads = threads;
  o.labels = false;
  Workspace ws;
  m.run(x, {d.z, d.y, d.x}, ws, o);
  auto v = ws.output("fine");
  return {v.values.begin(), v.values.end()};
}

}  // namespace

TEST_CASE("bf16_precision_stays_close_to_fp32_and_gives_the_same_bits_with_1_and_2_threads") {
  if (!bf16_supported()) {
    MESSAGE("no AVX512_BF16 here (or SSC_ISA caps it): bf16 runs are refused, checked below");
    return;
  }
  auto b = bf16_net();
  Model m = Model::compile(b.g, b.w);
  const GridDims d{30, 12, 10};
  const auto x = test::random_values(size_t(d.count()), 5);
  const auto f32 = fine(m, x, d, Precision::fp32, 2);
  const auto b1 = fine(m, x, d, Precision::bf16, 1), b2 = fine(m, x, d, Precision::bf16, 2);
  REQUIRE(f32.size() == b1.size());
  CHECK(std::memcmp(b1.data(), b2.data(), b1.size() * sizeof(float)) == 0);
  float scale = 0, worst = 0;
  for (size_t i = 0; i < f32.size(); ++i) {
    scale = std::max(scale, std::fabs(f32[i]));
    worst = std::max(worst, std::fabs(f32[i] - b1[i]));
  }
  INFO("worst |bf16 - fp32| " << worst << " of scale " << scale);
  CHECK(worst > 0);              // bf16 was used
  CHECK(worst <= 3e-2f * scale);  // three bf16 layers deep
}

TEST_CASE("precision_names_parse_and_unknown_ones_are_errors") {
  CHECK(parse_precision("fp32") == Precision::fp32);
  CHECK(parse_precision("bf16") == Precision::bf16);
  CHECK(std::string(precision_name(Precision::bf16)) == "bf16");
  CHECK_THROWS_WITH_AS(parse_precision("fp16"), doctest::Contains("unknown precision 'fp16'"), Error);
}

TEST_CASE("a_bf16_run_where_the_cpu_or_SSC_ISA_does_not_allow_it_is_a_one_line_error") {
  // SSC_ISA=avx2 caps the kernels below AVX-512 in the child process.
  auto r = test::run_shell("SSC_ISA=avx2 '" + test::ssc_binary() +
                           "' bench --arch realtime --precision bf16 --runs 1 --warmup 0 --profile-runs 0 --threads 1");
  INFO(r.out << r.err);
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("bf16") != std::string::npos);
  CHECK(r.err.find("AVX512_BF16") != std::string::npos);
  auto u = test::run_ssc({"bench", "--arch", "realtime", "--precision", "int8", "--runs", "1"});
  CHECK(u.exit_code != 0);
  CHECK(u.err.find("unknown precision 'int8'") != std::string::npos);
}

// The shipped CGS-Real-Time on the real NYU frame: the frustum policy (each
// layer computes only the runs of voxels it must have) equals dense inside the
// evaluated region, bitwise, in fp32 and in bf16, with the same bits for 1 and
// 2 threads, and really computes fewer voxels.
TEST_CASE("frustum_equals_dense_bitwise_inside_the_region_on_the_shipped_cgs_realtime_and_the_nyu_frame") {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const Model m = Model::load(test::source_dir() + "/models/cgs-realtime.sscm");
  const SceneBin scene = read_scene_bin(*dir + "/NYU0001_0000.bin");
  const DepthImage depth = read_depth(*dir + "/NYU0001_0000.png");
  TsdfOptions to;
  to.dims = m.info().input_grid;
  to.voxel_size = m.info().input_voxel_size;
  to.truncation_voxels = m.info().truncation_voxels;
  to.variant = m.info().tsdf_variant;
  const TsdfResult t = compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  FrustumOptions fo;
  fo.output_grid = m.output_grid(to.dims);
  const FrustumRegion region = frustum_region(depth, Intrinsics{}, scene, fo);
  REQUIRE(region.active > 1000);
  const GridDims d = to.dims;
  std::vector<Precision> precisions = {Precision::fp32};
  if (bf16_supported()) precisions.push_back(Precision::bf16);
  for (Precision pr : precisions) {
    CAPTURE(precision_name(pr));
    auto run = [&](Policy policy, int threads, RunProfile* prof) {
      RunOptions o;
      o.policy = policy;
      o.region = policy == Policy::frustum ? &region.mask : nullptr;
      o.threads = threads;
      o.precision = pr;
      o.profile = prof;
      Workspace ws;
      m.run(t.tsdf.data, {d.z, d.y, d.x}, ws, o);
      auto v = ws.output("fine");
      return std::make_pair(std::vector<float>(v.values.begin(), v.values.end()), ws.labels().data);
    };
    RunProfile prof;
    const auto dense = run(Policy::dense, 2, nullptr);
    const auto fr2 = run(Policy::frustum, 2, &prof), fr1 = run(Policy::frustum, 1, nullptr);
    CHECK(fr1.first == fr2.first);
    const size_t n = region.mask.data.size();
    int64_t differ = 0, outside = 0;
    for (size_t e = 0; e < dense.first.size(); ++e) {
      if (region.mask.data[e % n]) differ += std::memcmp(&dense.first[e], &fr2.first[e], sizeof(float)) != 0;
      else outside += fr2.first[e] != 0.f;
    }
    CHECK(differ == 0);
    CHECK(outside == 0);
    for (size_t i = 0; i < n; ++i)
      if (region.mask.data[i]) CHECK(dense.second[i] == fr2.second[i]);
    int64_t active = 0, all = 0;
    for (const LayerProfile& l : prof.layers) active += l.rows_active, all += l.rows_dense;
    CHECK(active < all / 2);
  }
}
