// The block-level region (ssc::block_region, behind ssc::frustum_region) against
// its definition: the rule applied block by block to the full 240-grid codes of
// compute_mask_codes / compute_eval_codes (Embree for every undecided voxel).
// On the NYU sample, on synthetic scenes (ssc::synth, as `ssc synth` makes
// them), on frames with holes punched into the depth and on poses that leave
// much of the volume out of view; every output factor; 1 and 2 threads.
#include <doctest/doctest.h>
#include <omp.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <unistd.h>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/frustum.h"
#include "ssc/synth.h"
#include "ssc/visibility.h"
#include "test_support.h"
#include "visibility_block.h"

using namespace ssc;

namespace {

// The definition with the ground truth: -1 <= mean < 1 (include_free: <= 1).
LabelVolume reference_scored(const FloatVolume& c240, int factor, bool include_free) {
  const FloatVolume c = factor == 1 ? c240 : downsample_codes(c240, factor);
  LabelVolume m(c.dims, 0);
  for (size_t i = 0; i < c.data.size(); ++i) {
    const float v = c.data[i];
    m.data[i] = uint8_t((v >= -1.0f && v < 1.0f) || (include_free && v == 1.0f));
  }
  return m;
}

// The definition without ground truth: a voxel coded 0, 1 or -1 in the block.
LabelVolume reference_observed(const FloatVolume& c240, int f) {
  const GridDims g = c240.dims, o{g.x / f, g.y / f, g.z / f};
  LabelVolume m(o, 0);
  for (int z = 0; z < g.z; ++z)
    for (int y = 0; y < g.y; ++y)
      for (int x = 0; x < g.x; ++x) {
        const float c = c240.at(x, y, z);
        if (c == 0.0f || c == 1.0f || c == -1.0f) m.at(x / f, y / f, z / f) = 1;
      }
  return m;
}

int64_t differences(const LabelVolume& a, const LabelVolume& b) {
  REQUIRE(a.dims == b.dims);
  int64_t n = 0;
  for (size_t i = 0; i < a.data.size(); ++i) n += a.data[i] != b.data[i];
  return n;
}

int64_t ones(const LabelVolume& a) {
  int64_t n = 0;
  for (uint8_t v : a.data) n += v != 0;
  return n;
}

// Both regions of one frame at every factor, fast against the definition.
void check_frame(const std::string& what, const DepthImage& depth, const Intrinsics& in, const SceneBin& bin) {
  MaskOptions mo;
  mo.min_room_agreement = 0;
  const FloatVolume with_room = compute_mask_codes(depth, in, bin.pose, bin.origin, bin.labels, mo);
  const FloatVolume no_room = compute_mask_codes(depth, in, bin.pose, bin.origin, LabelVolume(kGrid240, 0), mo);
  for (int f : {4, 1, 2, 8}) {
    FrustumOptions fo;
    fo.output_grid = GridDims{240 / f, 144 / f, 240 / f};
    fo.mask.min_room_agreement = 0;
    for (bool include_free : {false, true}) {
      fo.include_free = include_free;
      const FrustumRegion r = frustum_region(depth, in, bin, fo);
      const LabelVolume ref = reference_scored(with_room, f, include_free);
      INFO(what << ", .bin, factor " << f << ", include_free " << include_free);
      CHECK(differences(r.mask, ref) == 0);
      CHECK(r.active == ones(ref));
      CHECK(r.room_known);
    }
    const FrustumRegion n = frustum_region(depth, in, bin.pose, bin.origin, fo);
    const LabelVolume ref = reference_observed(no_room, f);
    INFO(what << ", no ground truth, factor " << f);
    CHECK(differences(n.mask, ref) == 0);
    CHECK(n.active == ones(ref));
    CHECK(!n.room_known);
    if (f == 4)
      std::printf("region fast == definition: %s: %lld (.bin) and %lld (no ground truth) of %lld blocks\n",
                  what.c_str(), (long long)ones(reference_scored(with_room, 4, false)), (long long)ones(ref),
                  (long long)ref.data.size());
  }
}

struct Sample {
  SceneBin bin;
  DepthImage depth;
};
const Sample* sample() {
  static std::optional<Sample> s;
  static bool tried = false;
  if (!tried) {
    tried = true;
    if (auto dir = test::nyu_sample_dir())
      s = Sample{read_scene_bin(*dir + "/NYU0001_0000.bin"), read_depth(*dir + "/NYU0001_0000.png")};
  }
  return s ? &*s : nullptr;
}

// The camera at the volume's centre (world x, y, z = grid z, x, y of the
// 240x144x240 grid at 0.02 m): blocks on every side of the camera plane.
SceneBin camera_at_volume_centre(const SceneBin& bin) {
  SceneBin c = bin;
  c.pose[3] = c.origin[0] + 2.4f;
  c.pose[7] = c.origin[1] + 2.4f;
  c.pose[11] = c.origin[2] + 1.44f;
  return c;
}

// This test binary's test cases `cases` again, in a child on the scalar path
// (SSC_ISA=portable), with `env` ("NAME='value' ", or "") in its environment.
test::RunResult run_on_scalar_path(const std::string& cases, const std::string& env = "") {
  return test::run_shell("SSC_ISA=portable " + env + "/proc/" + std::to_string(::getpid()) + "/exe -tc='" + cases +
                         "' 2>&1");
}

}  // namespace

TEST_CASE("fast_region_equals_the_code_definition_on_the_nyu_sample") {
  const Sample* s = sample();
  if (!s) return;
  check_frame("NYU0001_0000", s->depth, Intrinsics{}, s->bin);
  // The same, with the room check on (it passes on the sample).
  const FrustumRegion r = frustum_region(s->depth, Intrinsics{}, s->bin, {});
  CHECK(r.active > 1000);
}

TEST_CASE("fast_region_equals_the_code_definition_with_holes_and_poses_out_of_the_volume") {
  const Sample* s = sample();
  if (!s) return;
  // Rectangular holes of missing depth, and single missing pixels.
  DepthImage holes = s->depth;
  std::mt19937 rng(5);
  for (int k = 0; k < 40; ++k) {
    const int u0 = int(rng() % 600), v0 = int(rng() % 440), du = 2 + int(rng() % 40), dv = 2 + int(rng() % 40);
    for (int v = v0; v < std::min(480, v0 + dv); ++v)
      for (int u = u0; u < std::min(640, u0 + du); ++u) holes.metres[size_t(v) * 640 + size_t(u)] = 0.0f;
  }
  for (int k = 0; k < 5000; ++k) holes.metres[rng() % holes.metres.size()] = 0.0f;
  check_frame("NYU0001_0000 with holes", holes, Intrinsics{}, s->bin);
  // The camera moved back and turned: much of the volume out of view or behind it.
  SceneBin moved = s->bin;
  moved.pose[3] -= 0.7f;
  moved.pose[7] += 0.4f;
  const float c = std::cos(0.35f), sn = std::sin(0.35f);
  for (int r = 0; r < 3; ++r) {
    const float a = moved.pose[size_t(r) * 4 + 0], b = moved.pose[size_t(r) * 4 + 2];
    moved.pose[size_t(r) * 4 + 0] = c * a - sn * b;
    moved.pose[size_t(r) * 4 + 2] = sn * a + c * b;
  }
  check_frame("NYU0001_0000 moved camera", s->depth, Intrinsics{}, moved);
  // The camera inside the volume's first voxels (blocks straddling the camera plane).
  SceneBin inside = s->bin;
  inside.pose[3] = inside.origin[0] + 0.05f;
  check_frame("NYU0001_0000 camera at the volume edge", s->depth, Intrinsics{}, inside);
}

// Without ground truth a block is in the region when it holds a surface voxel
// even if none of its voxel centres projects onto a valid pixel: isolated
// valid pixels a few centimetres in front of the camera (a 2 cm voxel spans
// tens of pixels there), with the camera inside the volume, so that such
// blocks also straddle the camera plane (where their corners' projection
// does not bound their voxels').
TEST_CASE("fast_region_equals_the_code_definition_with_isolated_pixels_next_to_the_camera") {
  const Sample* s = sample();
  if (!s) return;
  const SceneBin inside = camera_at_volume_centre(s->bin);
  DepthImage sparse = s->depth;
  std::fill(sparse.metres.begin(), sparse.metres.end(), 0.0f);
  int k = 0;
  for (int v = 11; v < 480; v += 37)
    for (int u = 7; u < 640; u += 41, ++k) sparse.metres[size_t(v) * 640 + size_t(u)] = 0.04f + 0.01f * float(k % 20);
  check_frame("isolated pixels next to the camera", sparse, Intrinsics{}, inside);
  // The real frame from there: blocks next to the camera cover more pixels
  // than the valid-pixel counts hold exactly (mod 65536).
  check_frame("NYU0001_0000 from the volume's centre", s->depth, Intrinsics{}, inside);
  // The same pixels farther away (no block near the camera plane).
  for (float& d : sparse.metres)
    if (d > 0) d += 1.5f;
  check_frame("isolated pixels", sparse, Intrinsics{}, s->bin);
}

// Crops of the real frame (the intrinsics' centre moved with them) as narrow
// and tiny images: the quads of the last column and row are clamped onto
// themselves, one and two pixels wide everywhere (the 64-pixel strips along
// the right and lower edges hold .bin blocks).
TEST_CASE("fast_region_equals_the_code_definition_on_narrow_and_tiny_images") {
  const Sample* s = sample();
  if (!s) return;
  struct Crop {
    int u0, w, v0, h;
  };
  for (const Crop c : {Crop{300, 1, 0, 480}, Crop{300, 2, 0, 480}, Crop{0, 640, 200, 1}, Crop{0, 640, 200, 2},
                       Crop{311, 3, 225, 5}, Crop{639, 1, 479, 1}, Crop{576, 64, 0, 480},
                       Crop{0, 640, 416, 64}}) {
    DepthImage d;
    d.width = c.w, d.height = c.h;
    for (int v = c.v0; v < c.v0 + c.h; ++v)
      for (int u = c.u0; u < c.u0 + c.w; ++u) d.metres.push_back(s->depth.metres[size_t(v) * 640 + size_t(u)]);
    Intrinsics in;
    in.width = c.w, in.height = c.h;
    in.cx -= float(c.u0), in.cy -= float(c.v0);
    check_frame("NYU0001_0000 cropped to " + std::to_string(c.w) + "x" + std::to_string(c.h) + " at (" +
                    std::to_string(c.u0) + ", " + std::to_string(c.v0) + ")",
                d, in, s->bin);
  }
}

TEST_CASE("fast_region_equals_the_code_definition_on_synthetic_scenes") {
  for (int i = 1; i <= 3; ++i) {
    const synth::Scene sc = synth::generate_scene(7, i, i == 3 ? synth::Style::nyucad : synth::Style::nyu);
    check_frame(sc.name, sc.depth, Intrinsics{}, sc.bin);
  }
}

TEST_CASE("fast_region_is_identical_with_one_and_two_threads_and_on_reuse") {
  const synth::Scene sc = synth::generate_scene(3, 1, synth::Style::nyu);
  const int before = omp_get_max_threads();
  FrustumOptions fo;
  omp_set_num_threads(1);
  const FrustumRegion a = frustum_region(sc.depth, Intrinsics{}, sc.bin, fo);
  const FrustumRegion an = frustum_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, fo);
  omp_set_num_threads(2);
  const FrustumRegion b = frustum_region(sc.depth, Intrinsics{}, sc.bin, fo);
  const FrustumRegion bn = frustum_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, fo);
  // Another frame in between, then the first again (the reused buffers are clean).
  const synth::Scene other = synth::generate_scene(3, 2, synth::Style::nyu);
  (void)frustum_region(other.depth, Intrinsics{}, other.bin, fo);
  const FrustumRegion c = frustum_region(sc.depth, Intrinsics{}, sc.bin, fo);
  omp_set_num_threads(before);
  CHECK(a.active > 0);
  CHECK(a.mask.data == b.mask.data);
  CHECK(an.mask.data == bn.mask.data);
  CHECK(a.mask.data == c.mask.data);
}

// MaskTimings' block counts (bench_preprocess prints them): they add up over
// calls and do not depend on the thread count or on the timings being read.
TEST_CASE("block_region_counts_its_blocks_by_path_the_same_with_one_and_two_threads") {
  const synth::Scene sc = synth::generate_scene(3, 1, synth::Style::nyu);
  const int before = omp_get_max_threads();
  MaskTimings t[2];
  FrustumRegion r[2];
  for (int k = 0; k < 2; ++k) {
    omp_set_num_threads(k + 1);
    FrustumOptions fo;
    fo.mask.timings = &t[k];
    r[k] = frustum_region(sc.depth, Intrinsics{}, sc.bin, fo);
  }
  omp_set_num_threads(before);
  const int64_t blocks = kGrid60.count();
  CHECK(t[0].blocks_tested > 0);
  CHECK(t[0].blocks_tested <= blocks);
  CHECK(t[0].blocks_by_voxel > 0);
  CHECK(t[0].blocks_by_voxel <= blocks);
  CHECK(t[0].voxels_analytic <= 64 * t[0].blocks_by_voxel);
  CHECK(t[1].blocks_tested == t[0].blocks_tested);
  CHECK(t[1].blocks_by_voxel == t[0].blocks_by_voxel);
  CHECK(t[1].voxels_analytic == t[0].voxels_analytic);
  CHECK(r[1].mask.data == r[0].mask.data);
  const FrustumRegion plain = frustum_region(sc.depth, Intrinsics{}, sc.bin, {});
  CHECK(plain.mask.data == r[0].mask.data);
  // A second call adds its counts.
  FrustumOptions fo;
  fo.mask.timings = &t[0];
  (void)frustum_region(sc.depth, Intrinsics{}, sc.bin, fo);
  CHECK(t[0].blocks_by_voxel == 2 * t[1].blocks_by_voxel);
  // Without ground truth (the path by validity: groups, vectors of blocks).
  MaskTimings n[3];
  FrustumRegion nr[3];
  for (int k = 0; k < 3; ++k) {
    omp_set_num_threads(k + 1);
    FrustumOptions no;
    no.mask.timings = &n[k];
    nr[k] = frustum_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, no);
  }
  omp_set_num_threads(before);
  CHECK(n[0].blocks_tested > 0);
  CHECK(n[0].blocks_tested < blocks);  // the groups settle some
  CHECK(n[0].blocks_by_voxel > 0);
  for (int k = 1; k < 3; ++k) {
    CHECK(n[k].blocks_tested == n[0].blocks_tested);
    CHECK(n[k].blocks_by_voxel == n[0].blocks_by_voxel);
    CHECK(n[k].voxels_analytic == n[0].voxels_analytic);
    CHECK(nr[k].mask.data == nr[0].mask.data);
  }
}

TEST_CASE("block_region_refuses_bad_factors_and_grids") {
  const synth::Scene sc = synth::generate_scene(3, 1, synth::Style::nyu);
  CHECK_THROWS_AS(block_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, nullptr, 7, BlockRule::observed),
                  Error);
  CHECK_THROWS_AS(block_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, nullptr, 0, BlockRule::observed),
                  Error);
  const LabelVolume wrong(GridDims{10, 10, 10}, 0);
  CHECK_THROWS_AS(block_region(sc.depth, Intrinsics{}, sc.bin.pose, sc.bin.origin, &wrong, 4, BlockRule::scored),
                  Error);
  // An absurd image size (its pixel indices would not fit the 32-bit tables).
  DepthImage wide;
  wide.width = 40000, wide.height = 1;
  wide.metres.assign(40000, 1.0f);
  Intrinsics wide_in;
  wide_in.width = 40000, wide_in.height = 1;
  CHECK_THROWS_WITH_AS(block_region(wide, wide_in, sc.bin.pose, sc.bin.origin, nullptr, 4, BlockRule::observed),
                       doctest::Contains("absurd depth image size 40000x1"), Error);
  // A depth frame from another scene is refused with the .bin, as ssc eval refuses it.
  SceneBin turned = sc.bin;
  for (int r = 0; r < 3; ++r) turned.pose[size_t(r) * 4 + 2] = -turned.pose[size_t(r) * 4 + 2];
  for (int r = 0; r < 3; ++r) turned.pose[size_t(r) * 4 + 0] = -turned.pose[size_t(r) * 4 + 0];
  CHECK_THROWS_AS(frustum_region(sc.depth, Intrinsics{}, turned, {}), Error);
}

// Without ground truth, observed_row (the scalar code, on SSC_ISA=portable)
// and observed_row_avx512 settle the same blocks: the same blocks tested one
// by one and left to the voxels, on the NYU frame and from the volume's
// centre. This process computes the counts; a child on the scalar path
// computes them again and compares (SSC_TEST_REGION_COUNTS).
TEST_CASE("region_without_ground_truth_settles_the_same_blocks_on_the_scalar_and_vector_paths") {
  const Sample* s = sample();
  if (!s) return;
  const SceneBin centre = camera_at_volume_centre(s->bin);
  std::string counts;
  const SceneBin* frames[] = {&s->bin, &centre};
  for (const SceneBin* b : frames) {
    MaskTimings t;
    FrustumOptions fo;
    fo.mask.timings = &t;
    (void)frustum_region(s->depth, Intrinsics{}, b->pose, b->origin, fo);
    counts += std::to_string(t.blocks_tested) + " " + std::to_string(t.blocks_by_voxel) + " ";
  }
  if (const char* expected = std::getenv("SSC_TEST_REGION_COUNTS")) {
    CHECK(counts == std::string(expected));
    return;
  }
  if (!detail::block_codes_available()) return;  // this process already runs the scalar path
  const test::RunResult r =
      run_on_scalar_path("region_without_ground_truth_settles_the_same_blocks*", "SSC_TEST_REGION_COUNTS='" + counts + "' ");
  INFO(counts);
  INFO(r.out);
  CHECK(r.exit_code == 0);
  CHECK(r.out.find("Status: SUCCESS") != std::string::npos);
}

// Without AVX-512 (or with SSC_ISA=avx2|portable) the blocks of the 60 grid
// are decided voxel by voxel in scalar code instead of visibility_avx512.cpp:
// the same comparisons against the definition in a child process that runs
// that path.
TEST_CASE("fast_region_equals_the_code_definition_on_the_scalar_path") {
  if (!detail::block_codes_available()) return;  // this process already runs the scalar path
  const test::RunResult r = run_on_scalar_path(
      "fast_region_equals_the_code_definition_on_the_nyu_sample,fast_region_equals_the_code_definition_with_holes*,"
      "fast_region_equals_the_code_definition_with_isolated*,fast_region_equals_the_code_definition_on_narrow*,"
      "fast_region_is_identical*,block_region_counts*");
  INFO(r.out);
  CHECK(r.exit_code == 0);
  CHECK(r.out.find("Status: SUCCESS") != std::string::npos);
}

// The AVX-512 helpers of the region without ground truth against plain loops:
// ValidCounts' row prefix (valid depths counted mod 65536 onto the row above)
// and has_surface's span of depths in range, over widths around the 16- and
// 32-lane edges, with zeros, negatives, NaN and infinities.
TEST_CASE("valid_prefix_row_and_depth_span_avx512_equal_plain_loops") {
  if (!detail::block_codes_available()) return;
  std::mt19937 rng(7);
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const float odd[] = {0.0f, -1.0f, nan, inf, -inf, -0.0f, std::numeric_limits<float>::denorm_min()};
  for (int w : {1, 2, 15, 16, 17, 31, 32, 33, 63, 64, 65, 640, 641}) {
    CAPTURE(w);
    std::vector<float> d(size_t(w) + 32, 5.0f);  // beyond w: never read as valid
    for (int u = 0; u < w; ++u) {
      d[size_t(u)] = rng() % 2 ? 0.5f + float(rng() % 1000) * 0.004f : odd[rng() % 7];
    }
    std::vector<uint16_t> up(size_t(w) + 1), out(size_t(w) + 1, 12345), with_up(size_t(w) + 1, 12345);
    for (auto& x : up) x = uint16_t(rng());
    detail::valid_prefix_row_avx512(d.data(), w, nullptr, out.data());
    detail::valid_prefix_row_avx512(d.data(), w, up.data(), with_up.data());
    uint16_t acc = 0;
    CHECK(out[0] == 0);
    CHECK(with_up[0] == 0);
    for (int u = 0; u < w; ++u) {
      const float x = d[size_t(u)];
      acc = uint16_t(acc + (x > 0.0f && std::isfinite(x)));
      CHECK(out[size_t(u) + 1] == acc);
      CHECK(with_up[size_t(u) + 1] == uint16_t(up[size_t(u) + 1] + acc));
    }
    for (int trial = 0; trial < 40; ++trial) {
      const int u0 = int(rng() % uint32_t(w)), u1 = u0 + int(rng() % uint32_t(w - u0));
      const float lo = 0.5f + float(rng() % 1000) * 0.004f, hi = lo + float(rng() % 100) * 0.01f;
      int first = -7, last = -7, f0 = -1, l0 = -1;
      for (int u = u0; u <= u1; ++u)
        if (d[size_t(u)] >= lo && d[size_t(u)] <= hi) f0 = f0 < 0 ? u : f0, l0 = u;
      const bool any = detail::depth_span_avx512(d.data(), u0, u1, lo, hi, first, last);
      CHECK(any == (f0 >= 0));
      if (any) {
        CHECK(first == f0);
        CHECK(last == l0);
      }
    }
  }
}

// A bad SSC_ISA is a one-line ssc::Error, also when the region without ground
// truth is the process's first engine call (its ISA was once first read
// inside a parallel region, where a throw ends in std::terminate). The child
// (SSC_TEST_BAD_ISA) makes that call first.
TEST_CASE("region_without_ground_truth_as_first_call_reports_a_bad_SSC_ISA_as_an_error") {
  const Sample* s = sample();
  if (!s) return;
  if (std::getenv("SSC_TEST_BAD_ISA")) {
    CHECK_THROWS_WITH_AS(frustum_region(s->depth, Intrinsics{}, s->bin.pose, s->bin.origin, {}),
                         doctest::Contains("unknown instruction set 'sse9'"), ssc::Error);
    return;
  }
  const test::RunResult r = test::run_shell("SSC_ISA=sse9 SSC_TEST_BAD_ISA=1 /proc/" + std::to_string(::getpid()) +
                                            "/exe -tc='region_without_ground_truth_as_first_call*' 2>&1");
  INFO(r.out);
  CHECK(r.exit_code == 0);
  CHECK(r.out.find("Status: SUCCESS") != std::string::npos);
}
