// `ssc infer` end to end on synthetic scenes (`ssc synth` at test time): labels
// equal to the engine on the F-TSDF, frustum equal to dense inside the evaluated
// region, directory mode, bad inputs, thread-count independence.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <unistd.h>

#include "engine_test_util.h"
#include "kernels/cpu_features.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscm.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"
#include "ssc/visibility.h"
#include "test_support.h"

using namespace ssc;
namespace fs = std::filesystem;

namespace {

bool under_ci() {
  const char* ci = std::getenv("CI");
  return ci && std::string(ci) == "true";
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// `ssc synth --count n` into a fresh directory; returns the directory.
std::string synth_scenes(const std::string& tag, int count, int seed) {
  const std::string dir = test::temp_dir(tag);
  const auto r = test::run_ssc({"synth", "--out", dir, "--count", std::to_string(count), "--seed", std::to_string(seed),
                                "--threads", "2"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  fs::remove(dir + "/manifest.json");
  return dir;
}

std::vector<std::string> scene_names(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().extension() == ".bin") names.push_back(e.path().stem().string());
  std::sort(names.begin(), names.end());
  return names;
}

// A small random model on Real-Time's input grid (60x36x60 at 0.08 m), written
// as a .sscm: enough receptive field (dilated conv) to test the frustum policy.
std::string tiny_model(const std::string& dir, GridDims input = kGrid60, int first_stride = 1) {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 8, 3, first_stride, 1, true);
  b.conv("c2", "c1", 8, 8, 3, 1, 2, true);
  b.conv("fine", "c2", 8, 12, 1);
  b.conv("r1", "c2", 8, 2, 1);
  b.g.outputs = {{"fine", "fine"}, {"rank1", "r1"}};
  SscmModel sm;
  sm.meta.arch = "tiny-test";
  sm.meta.input_grid = input;
  sm.meta.input_voxel_size = 0.08f;
  sm.meta.truncation_voxels = 3;
  sm.meta.output_grid = GridDims{input.x / first_stride, input.y / first_stride, input.z / first_stride};
  sm.meta.taxonomy = Taxonomy::default_taxonomy();
  sm.meta.cgs_ranks = {1};
  sm.graph = b.g;
  sm.weights = b.w;
  const std::string path = dir + "/tiny-" + std::to_string(input.x) + "-" + std::to_string(first_stride) + ".sscm";
  write_sscm(path, sm);
  return path;
}

// A random Real-Time model (tools/pytorch/make_golden.py weights, converted by
// `ssc convert`), made once per build tree under <build>/test-cache. Empty when
// torch is missing outside CI (the caller skips).
std::string realtime_model() {
  if (!test::have_torch()) {
    if (under_ci()) FAIL("torch is needed for the realtime model under CI");
    test::skip("/usr/bin/python3 cannot import torch");
    return {};
  }
  const std::string py = test::source_dir() + "/tools/pytorch/";
  char hex[32];
  std::snprintf(hex, sizeof hex, "%016zx",
                std::hash<std::string>{}(slurp(py + "make_golden.py") + slurp(py + "ssc_models.py") + "realtime-11"));
  const fs::path cache = fs::path(SSC_BIN).parent_path().parent_path() / "test-cache";
  const fs::path dir = cache / (std::string("infer-realtime-") + hex);
  if (fs::exists(dir / "model.sscm")) return (dir / "model.sscm").string();
  const fs::path tmp = cache / (std::string("infer-realtime-") + hex + ".tmp." + std::to_string(::getpid()));
  fs::create_directories(tmp);
  // Weights do not depend on the grid: a small grid keeps PyTorch's pass short.
  auto r = test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + py + "make_golden.py' --arch realtime --seed 11 --grid 8,6,8 --out '" +
                           tmp.string() + "'");
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  r = test::run_ssc({"convert", "--arch", "realtime", "--in", (tmp / "model.pt").string(), "--out",
                     (tmp / "model.sscm").string()});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  std::error_code ec;
  fs::rename(tmp, dir, ec);  // a concurrent test process may have won the race: use its copy
  if (ec) fs::remove_all(tmp);
  REQUIRE(fs::exists(dir / "model.sscm"));
  return (dir / "model.sscm").string();
}

std::vector<float> floats(const NpyArray& a) {
  REQUIRE(a.dtype == DType::f32);
  std::vector<float> v(size_t(a.numel()));
  std::memcpy(v.data(), a.bytes.data(), v.size() * sizeof(float));
  return v;
}

std::string numbers(const float* v, int n) {
  std::string s;
  char buf[32];
  for (int i = 0; i < n; ++i) {
    std::snprintf(buf, sizeof buf, "%s%.9g", i ? "," : "", double(v[i]));
    s += buf;
  }
  return s;
}

// `ssc infer ARGS --out OUT` must fail with one line holding `needle`, and write nothing.
void expect_infer_error(std::vector<std::string> args, const std::string& out, const std::string& needle) {
  args.insert(args.begin(), "infer");
  args.push_back("--out");
  args.push_back(out);
  const auto r = test::run_ssc(args);
  CHECK_MESSAGE(r.exit_code != 0, needle);
  CHECK_MESSAGE(r.err.find(needle) != std::string::npos, r.err);
  CHECK_MESSAGE(std::count(r.err.begin(), r.err.end(), '\n') <= 1, r.err);
  CHECK_FALSE(fs::exists(out));
}

}  // namespace

TEST_CASE("infer_labels_a_synthetic_frame_exactly_as_the_engine_does_on_its_ftsdf") {
  const std::string model = realtime_model();
  if (model.empty()) return;
  const std::string scenes = synth_scenes("infer-e2e", 1, 3);
  const std::string name = scene_names(scenes).at(0);
  const std::string png = scenes + "/" + name + ".png", bin = scenes + "/" + name + ".bin";
  const std::string out = test::temp_dir("infer-e2e-out");
  fs::create_directories(out + "/pred");
  auto r = test::run_ssc({"infer", "--model", model, "--depth", png, "--bin", bin, "--out", out + "/pred/" + name + ".npy",
                          "--logits", out + "/logits.npy", "--render", out + "/pic.png", "--quiet"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  const LabelVolume labels = read_label_volume(out + "/pred/" + name + ".npy", kGrid60);
  CHECK(fs::file_size(out + "/pic.png") > 1000);

  // The same pipeline by hand: F-TSDF with the model's metadata, one forward pass.
  const Model m = Model::load(model);
  const SceneBin scene = read_scene_bin(bin);
  const DepthImage depth = read_depth(png);
  TsdfOptions to;
  to.dims = m.info().input_grid;
  to.voxel_size = m.info().input_voxel_size;
  to.truncation_voxels = m.info().truncation_voxels;
  to.variant = m.info().tsdf_variant;
  const TsdfResult t = compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  Workspace ws;
  m.run(t.tsdf.data, {to.dims.z, to.dims.y, to.dims.x}, ws);
  CHECK(labels.data == ws.labels().data);
  const auto logits = floats(read_npy(out + "/logits.npy"));
  const auto fine = ws.output("fine");
  REQUIRE(logits.size() == fine.values.size());
  CHECK(std::memcmp(logits.data(), fine.values.data(), logits.size() * sizeof(float)) == 0);
  int64_t occupied = 0;
  for (uint8_t v : labels.data) occupied += v > 0 && v < 12;
  CHECK(occupied > 0);
  for (uint8_t v : labels.data) REQUIRE(v < 12);

  // --pose/--origin instead of --bin: the same labels.
  r = test::run_ssc({"infer", "--model", model, "--depth", png, "--pose", numbers(scene.pose.data(), 16), "--origin",
                     numbers(scene.origin.data(), 3), "--out", out + "/posed.npy", "--quiet"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(read_label_volume(out + "/posed.npy").data == labels.data);

  // ssc eval takes the prediction as it is.
  r = test::run_ssc({"eval", "--pred", out + "/pred", "--gt", scenes});
  CHECK_MESSAGE(r.exit_code == 0, r.err);
}

TEST_CASE("infer_frustum_equals_dense_inside_the_region_ssc_eval_scores") {
  const std::string model = realtime_model();
  if (model.empty()) return;
  const std::string scenes = synth_scenes("infer-frustum", 1, 4);
  const std::string name = scene_names(scenes).at(0);
  const std::string png = scenes + "/" + name + ".png", bin = scenes + "/" + name + ".bin";
  const std::string out = test::temp_dir("infer-frustum-out");
  for (const char* policy : {"dense", "frustum"}) {
    const auto r = test::run_ssc({"infer", "--model", model, "--depth", png, "--bin", bin, "--policy", policy, "--out",
                                  out + "/" + policy + ".npy", "--logits", out + "/" + policy + "-logits.npy"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    if (std::string(policy) == "frustum") CHECK(r.out.find("region") != std::string::npos);
  }
  // The region by its definition: -1 <= block-mean code < 1 (ssc eval's SC and SSC regions).
  const SceneBin scene = read_scene_bin(bin);
  const DepthImage depth = read_depth(png);
  const FloatVolume codes = compute_eval_codes(depth, Intrinsics{}, scene, 60);
  const FrustumRegion region = frustum_region(depth, Intrinsics{}, scene);
  int64_t inside = 0;
  for (size_t i = 0; i < codes.data.size(); ++i) {
    const bool scored = codes.data[i] >= -1.f && codes.data[i] < 1.f;
    REQUIRE(bool(region.mask.data[i]) == scored);
    inside += scored;
  }
  CHECK(inside == region.active);
  CHECK(inside > 1000);
  CHECK(inside < int64_t(codes.data.size()) / 2);

  const LabelVolume dense = read_label_volume(out + "/dense.npy"), frustum = read_label_volume(out + "/frustum.npy");
  const auto ld = floats(read_npy(out + "/dense-logits.npy")), lf = floats(read_npy(out + "/frustum-logits.npy"));
  REQUIRE(ld.size() == lf.size());
  float scale = 1.f, diff = 0.f;
  for (float v : ld) scale = std::max(scale, std::abs(v));
  const size_t n = region.mask.data.size();
  int64_t label_mismatch = 0, outside_nonzero = 0;
  for (size_t e = 0; e < ld.size(); ++e) {
    if (region.mask.data[e % n]) diff = std::max(diff, std::abs(ld[e] - lf[e]));
    else outside_nonzero += lf[e] != 0.f;
  }
  for (size_t i = 0; i < n; ++i) {
    if (region.mask.data[i]) label_mismatch += dense.data[i] != frustum.data[i];
    else CHECK(frustum.data[i] == 0);
  }
  CHECK(diff <= 1e-5f * scale);
  CHECK(label_mismatch == 0);
  CHECK(outside_nonzero == 0);

  // Without the ground truth the region is the observed frustum in the volume:
  // it contains the region eval scores for this room.
  const FrustumRegion open = frustum_region(depth, Intrinsics{}, scene.pose, scene.origin);
  CHECK_FALSE(open.room_known);
  for (size_t i = 0; i < n; ++i)
    if (region.mask.data[i]) REQUIRE(open.mask.data[i] == 1);
  CHECK(open.active > region.active);
}

TEST_CASE("infer_directory_mode_pairs_frames_with_their_bins_and_matches_single_frames") {
  const std::string scenes = synth_scenes("infer-dir", 2, 5);
  const std::string work = test::temp_dir("infer-dir-out");
  const std::string model = tiny_model(work);
  const auto names = scene_names(scenes);
  REQUIRE(names.size() == 2);
  auto r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--out", work + "/pred", "--policy", "frustum",
                          "--logits", work + "/logits"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(r.out.find("2 frame(s)") != std::string::npos);
  for (const std::string& nm : names) {
    r = test::run_ssc({"infer", "--model", model, "--depth", scenes + "/" + nm + ".png", "--bin", scenes + "/" + nm + ".bin",
                       "--policy", "frustum", "--out", work + "/" + nm + ".npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    CHECK(slurp(work + "/pred/" + nm + ".npy") == slurp(work + "/" + nm + ".npy"));
    CHECK(fs::exists(work + "/logits/" + nm + ".npy"));
  }
  // A frame without its partner: an error naming it, nothing written.
  fs::remove(scenes + "/" + names[1] + ".bin");
  r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--out", work + "/pred2"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find(names[1] + ".png") != std::string::npos);
  CHECK(r.err.find("no ground truth") != std::string::npos);
  CHECK_FALSE(fs::exists(work + "/pred2"));
  fs::copy_file(scenes + "/" + names[0] + ".bin", scenes + "/extra.bin");
  fs::remove(scenes + "/" + names[1] + ".png");
  r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--out", work + "/pred3"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("extra.bin") != std::string::npos);
  CHECK_FALSE(fs::exists(work + "/pred3"));
}

TEST_CASE("infer_refuses_wrong_models_grids_depth_sizes_and_missing_or_corrupt_files") {
  const std::string scenes = synth_scenes("infer-bad", 1, 6);
  const std::string name = scene_names(scenes).at(0);
  const std::string png = scenes + "/" + name + ".png", bin = scenes + "/" + name + ".bin";
  const std::string work = test::temp_dir("infer-bad-out");
  const std::string good = tiny_model(work);
  auto expect_error = [&](std::vector<std::string> args, const std::string& needle) {
    expect_infer_error(std::move(args), work + "/o.npy", needle);
  };
  // A model whose output is not the 60x36x60 grid ssc eval scores.
  expect_error({"--model", tiny_model(work, kGrid60, 2), "--depth", png, "--bin", bin}, "60x36x60");
  expect_error({"--model", work + "/none.sscm", "--depth", png, "--bin", bin}, "none.sscm");
  // A corrupt model: truncated.
  {
    const std::string bytes = slurp(good);
    write_file_atomic(work + "/cut.sscm", std::string_view(bytes).substr(0, bytes.size() / 2));
  }
  expect_error({"--model", work + "/cut.sscm", "--depth", png, "--bin", bin}, "cut.sscm");
  // Depth of the wrong size for the (default NYU) intrinsics.
  DepthImage small{320, 240, std::vector<float>(320 * 240, 2.0f)};
  write_depth(work + "/small.png", small);
  expect_error({"--model", good, "--depth", work + "/small.png", "--bin", bin}, "small.png");
  // Missing or truncated partner files, contradictory camera options.
  expect_error({"--model", good, "--depth", png, "--bin", work + "/none.bin"}, "none.bin");
  {
    const std::string bytes = slurp(bin);
    write_file_atomic(work + "/cut.bin", std::string_view(bytes).substr(0, 50));
  }
  expect_error({"--model", good, "--depth", png, "--bin", work + "/cut.bin"}, "cut.bin");
  expect_error({"--model", good, "--depth", work + "/none.png", "--bin", bin}, "none.png");
  expect_error({"--model", good, "--depth", png}, "--bin");
  expect_error({"--model", good, "--depth", png, "--pose", "1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1"}, "--bin");
  expect_error({"--model", good, "--depth", png, "--pose", "1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,2", "--origin", "0,0,0"}, "--pose");
  expect_error({"--model", good, "--depth", png, "--bin", bin, "--policy", "sparse"}, "sparse");
  expect_error({"--model", good, "--depth", png, "--bin", bin, "--ranks", "2"}, "rank 2");
  // A depth frame of another room (rotated pose): frustum refuses it.
  SceneBin s = read_scene_bin(bin);
  // Turn the camera 180 degrees about the world Z (up) axis where it stands:
  // rows 0 and 1 of the rotation change sign.
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c) s.pose[size_t(r * 4 + c)] = -s.pose[size_t(r * 4 + c)];
  write_scene_bin(work + "/turned.bin", s);
  expect_error({"--model", good, "--depth", png, "--bin", work + "/turned.bin", "--policy", "frustum"}, "does not match");
}

TEST_CASE("infer_labels_are_identical_with_one_and_two_threads") {
  const std::string scenes = synth_scenes("infer-threads", 1, 7);
  const std::string name = scene_names(scenes).at(0);
  const std::string work = test::temp_dir("infer-threads-out");
  const std::string model = tiny_model(work);
  for (const char* policy : {"dense", "frustum"})
    for (const char* threads : {"1", "2"}) {
      const auto r = test::run_ssc({"infer", "--model", model, "--depth", scenes + "/" + name + ".png", "--bin",
                                    scenes + "/" + name + ".bin", "--policy", policy, "--threads", threads, "--out",
                                    work + "/" + policy + threads + ".npy", "--logits", work + "/l" + policy + threads + ".npy",
                                    "--quiet"});
      REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    }
  for (const std::string policy : {"dense", "frustum"}) {
    CHECK(slurp(work + "/" + policy + "1.npy") == slurp(work + "/" + policy + "2.npy"));
    CHECK(slurp(work + "/l" + policy + "1.npy") == slurp(work + "/l" + policy + "2.npy"));
  }
}

// Across instruction sets (SSC_ISA: AVX-512 with its Winograd layers, AVX2,
// the portable path), on the real NYU frame with the shipped models, dense
// and frustum: the labels are identical; the logits differ only by float
// summation order (within 1e-5 of the output scale).
TEST_CASE("infer_labels_are_identical_across_instruction_sets_on_the_nyu_frame") {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const std::string work = test::temp_dir("infer-isa");
  std::vector<std::string> isas;
  for (auto [isa, name] : {std::pair{engine::Isa::avx512, "avx512"}, std::pair{engine::Isa::avx2, "avx2"}})
    if (engine::isa_supported(isa)) isas.push_back(name);
  isas.push_back("portable");
  if (isas.size() < 2) return;
  for (const std::string model : {"realtime", "cgs-realtime"})
    for (const std::string policy : {"dense", "frustum"}) {
      CAPTURE(model);
      CAPTURE(policy);
      std::vector<std::string> labels;
      std::vector<std::vector<float>> logits;
      for (const std::string& isa : isas) {
        const std::string out = work + "/" + model + "-" + policy + "-" + isa;
        const auto r = test::run_shell("SSC_ISA=" + isa + " '" + test::ssc_binary() + "' infer --model '" +
                                       test::source_dir() + "/models/" + model + ".sscm' --depth '" + *dir +
                                       "/NYU0001_0000.png' --bin '" + *dir + "/NYU0001_0000.bin' --policy " + policy +
                                       " --threads 1 --quiet --out '" + out + ".npy' --logits '" + out + "-logits.npy'");
        REQUIRE_MESSAGE(r.exit_code == 0, r.err);
        labels.push_back(slurp(out + ".npy"));
        logits.push_back(floats(read_npy(out + "-logits.npy")));
      }
      float scale = 0.f;
      for (float v : logits[0]) scale = std::max(scale, std::abs(v));
      REQUIRE(scale > 0.f);
      for (size_t k = 1; k < isas.size(); ++k) {
        CAPTURE(isas[k]);
        CHECK(labels[k] == labels[0]);
        REQUIRE(logits[k].size() == logits[0].size());
        float worst = 0.f;
        for (size_t i = 0; i < logits[0].size(); ++i) worst = std::max(worst, std::abs(logits[k][i] - logits[0][i]));
        CHECK(worst <= 1e-5f * scale);
      }
    }
}

TEST_CASE("infer_frustum_without_a_bin_uses_the_observed_frustum_and_equals_dense_there") {
  const std::string scenes = synth_scenes("infer-open", 1, 8);
  const std::string name = scene_names(scenes).at(0);
  const std::string png = scenes + "/" + name + ".png";
  const std::string work = test::temp_dir("infer-open-out");
  const std::string model = tiny_model(work);
  const SceneBin scene = read_scene_bin_header(scenes + "/" + name + ".bin");
  for (const char* policy : {"dense", "frustum"}) {
    const auto r = test::run_ssc({"infer", "--model", model, "--depth", png, "--pose", numbers(scene.pose.data(), 16),
                                  "--origin", numbers(scene.origin.data(), 3), "--policy", policy, "--out",
                                  work + "/" + policy + ".npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  }
  const FrustumRegion open = frustum_region(read_depth(png), Intrinsics{}, scene.pose, scene.origin);
  CHECK(open.active > 0);
  CHECK(open.active < int64_t(open.mask.data.size()));
  const LabelVolume dense = read_label_volume(work + "/dense.npy"), frustum = read_label_volume(work + "/frustum.npy");
  int64_t mismatch = 0, outside_nonzero = 0;
  for (size_t i = 0; i < open.mask.data.size(); ++i) {
    if (open.mask.data[i]) mismatch += dense.data[i] != frustum.data[i];
    else outside_nonzero += frustum.data[i] != 0;
  }
  CHECK(mismatch == 0);
  CHECK(outside_nonzero == 0);
}

TEST_CASE("infer_frustum_from_precomputed_codes_equals_the_bin_region_and_refuses_bad_codes") {
  const std::string scenes = synth_scenes("infer-codes", 2, 9);
  const std::string work = test::temp_dir("infer-codes-out");
  const std::string model = tiny_model(work);
  const auto names = scene_names(scenes);
  REQUIRE(names.size() == 2);
  // Codes computed earlier, as a user would: ssc masks --res 60, a NAME.npy per frame.
  const std::string codes = work + "/codes";
  fs::create_directories(codes);
  for (const std::string& nm : names) {
    const auto r = test::run_ssc({"masks", "--depth", scenes + "/" + nm + ".png", "--bin", scenes + "/" + nm + ".bin",
                                  "--res", "60", "--out", codes + "/" + nm + ".npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  }
  // The engine: the same mask bit for bit as the region from the .bin, with and without the all-free blocks.
  for (const std::string& nm : names) {
    const SceneBin scene = read_scene_bin(scenes + "/" + nm + ".bin");
    const DepthImage depth = read_depth(scenes + "/" + nm + ".png");
    const FloatVolume c = read_float_volume(codes + "/" + nm + ".npy", kGrid60);
    for (bool free : {false, true}) {
      FrustumOptions fo;
      fo.include_free = free;
      const FrustumRegion want = frustum_region(depth, Intrinsics{}, scene, fo);
      const FrustumRegion got = frustum_region_from_codes(c, fo);
      CHECK(got.room_known);
      CHECK(got.active == want.active);
      CHECK(got.mask.data == want.mask.data);
      CHECK(want.active > 0);
    }
  }
  // ssc infer: --codes gives the .bin region's labels and logits byte for byte,
  // also with --pose/--origin (the codes, not the camera, define the region).
  const std::string nm = names[0];
  const std::string png = scenes + "/" + nm + ".png", bin = scenes + "/" + nm + ".bin";
  const SceneBin header = read_scene_bin_header(bin);
  const std::vector<std::vector<std::string>> ways = {
      {"--bin", bin},
      {"--bin", bin, "--codes", codes + "/" + nm + ".npy"},
      {"--pose", numbers(header.pose.data(), 16), "--origin", numbers(header.origin.data(), 3), "--codes",
       codes + "/" + nm + ".npy"}};
  for (size_t k = 0; k < ways.size(); ++k) {
    std::vector<std::string> args = {"infer", "--model", model, "--depth", png, "--policy", "frustum", "--out",
                                     work + "/w" + std::to_string(k) + ".npy", "--logits",
                                     work + "/wl" + std::to_string(k) + ".npy", "--quiet"};
    args.insert(args.end(), ways[k].begin(), ways[k].end());
    const auto r = test::run_ssc(args);
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  }
  for (const char* k : {"1", "2"}) {
    CHECK(slurp(work + "/w" + k + ".npy") == slurp(work + "/w0.npy"));
    CHECK(slurp(work + "/wl" + k + ".npy") == slurp(work + "/wl0.npy"));
  }
  // Directory mode: --codes DIR, the same files as without it.
  auto r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--policy", "frustum", "--out", work + "/pa", "--quiet"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--policy", "frustum", "--codes", codes, "--out",
                     work + "/pb", "--quiet"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  for (const std::string& n : names) CHECK(slurp(work + "/pa/" + n + ".npy") == slurp(work + "/pb/" + n + ".npy"));

  // Bad codes: one line naming the file, no output.
  auto expect_error = [&](std::vector<std::string> args, const std::string& needle) {
    args.insert(args.begin(), {"--model", model});
    expect_infer_error(std::move(args), work + "/bad-out", needle);
  };
  const FloatVolume good = read_float_volume(codes + "/" + nm + ".npy", kGrid60);
  const size_t last = good.data.size() - 1;
  const auto write_bad = [&](const std::string& file, size_t at, float v) {
    FloatVolume c = good;
    c.data[at] = v;
    write_volume(work + "/" + file, c);
  };
  write_bad("nan.npy", 777, std::nanf(""));
  write_bad("big.npy", 5, 2.5f);
  write_bad("low.npy", 9, -5.5f);
  write_bad("inf.npy", 11, INFINITY);
  write_bad("tail.npy", last, std::nanf(""));  // the vector loop's last voxel
  write_volume(work + "/grid.npy", FloatVolume(GridDims{60, 36, 59}, 1.0f));
  const std::vector<std::string> frame = {"--depth", png, "--bin", bin, "--policy", "frustum", "--codes"};
  auto with = [&](const std::string& file) {
    std::vector<std::string> a = frame;
    a.push_back(file);
    return a;
  };
  expect_error(with(work + "/nan.npy"), "nan.npy: mask code nan at voxel 777");
  expect_error(with(work + "/big.npy"), "big.npy: mask code 2.5 at voxel 5");
  expect_error(with(work + "/low.npy"), "low.npy: mask code -5.5 at voxel 9");
  expect_error(with(work + "/inf.npy"), "inf.npy: mask code inf at voxel 11");
  expect_error(with(work + "/tail.npy"), "tail.npy: mask code nan at voxel " + std::to_string(last));
  expect_error(with(work + "/grid.npy"), "grid.npy: shape is (59, 36, 60), expected (60, 36, 60)");
  expect_error(with(work + "/none.npy"), "none.npy: cannot open");
  expect_error(with(codes), "for one frame, --codes is one .npy file");
  expect_error({"--depth", png, "--bin", bin, "--policy", "dense", "--codes", codes + "/" + nm + ".npy"},
               "--codes is only used with --policy frustum");
  expect_error({"--depth", scenes, "--policy", "frustum", "--codes", codes + "/" + nm + ".npy"}, "is not a directory");
  expect_error({"--depth", scenes, "--policy", "frustum", "--codes", work + "/no-such-dir"}, "no such directory");
  // The outputs must not overwrite the codes.
  {
    const std::string mine = work + "/mine.npy";
    fs::copy_file(codes + "/" + nm + ".npy", mine);
    const auto res = test::run_ssc({"infer", "--model", model, "--depth", png, "--bin", bin, "--policy", "frustum",
                                    "--codes", mine, "--out", mine});
    CHECK(res.exit_code != 0);
    CHECK_MESSAGE(res.err.find("would overwrite the codes") != std::string::npos, res.err);
    CHECK(slurp(mine) == slurp(codes + "/" + nm + ".npy"));
  }
  expect_error({"--depth", scenes, "--policy", "frustum", "--codes", codes, "--logits", codes}, "would overwrite the codes");
  // Directory mode: every codes file is read and checked before any frame,
  // so a bad one leaves no output; the codes, not the .bin rooms, give the
  // regions (codes of the whole grid give every voxel a label).
  {
    const std::string dir = work + "/codes-bad";
    fs::create_directories(dir);
    for (const std::string& n : names) fs::copy_file(codes + "/" + n + ".npy", dir + "/" + n + ".npy");
    FloatVolume c = good;
    c.data[3] = std::nanf("");
    write_volume(dir + "/" + names[1] + ".npy", c);
    expect_error({"--depth", scenes, "--policy", "frustum", "--codes", dir}, names[1] + ".npy: mask code nan at voxel 3");
    write_volume(dir + "/" + names[1] + ".npy", FloatVolume(kGrid60, 0.0f));  // every block scored
    r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--policy", "frustum", "--codes", dir, "--out",
                       work + "/pc", "--logits", work + "/pcl", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    r = test::run_ssc({"infer", "--model", model, "--depth", scenes, "--policy", "frustum", "--out", work + "/pd",
                       "--logits", work + "/pdl", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    CHECK(slurp(work + "/pcl/" + names[0] + ".npy") == slurp(work + "/pdl/" + names[0] + ".npy"));
    r = test::run_ssc({"infer", "--model", model, "--depth", scenes + "/" + names[1] + ".png", "--bin",
                       scenes + "/" + names[1] + ".bin", "--policy", "dense", "--out", work + "/dense1.npy", "--logits",
                       work + "/dense1l.npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    // The whole grid: dense's labels, and logits everywhere (the .bin region's are 0 outside it).
    CHECK(read_label_volume(work + "/pc/" + names[1] + ".npy").data == read_label_volume(work + "/dense1.npy").data);
    const auto whole = floats(read_npy(work + "/pcl/" + names[1] + ".npy")), dense1 = floats(read_npy(work + "/dense1l.npy"));
    const auto room = floats(read_npy(work + "/pdl/" + names[1] + ".npy"));
    REQUIRE(whole.size() == dense1.size());
    float scale = 1.f, diff = 0.f;
    int64_t zeros_whole = 0, zeros_room = 0;
    for (size_t e = 0; e < whole.size(); ++e) {
      scale = std::max(scale, std::abs(dense1[e]));
      diff = std::max(diff, std::abs(whole[e] - dense1[e]));
      zeros_whole += whole[e] == 0.f, zeros_room += room[e] == 0.f;
    }
    CHECK(diff <= 1e-5f * scale);
    CHECK(zeros_room > zeros_whole + int64_t(whole.size()) / 2);
  }
  // --include-free through the CLI: the all-free blocks too, as the engine's region says.
  {
    r = test::run_ssc({"infer", "--model", model, "--depth", png, "--bin", bin, "--policy", "frustum", "--include-free",
                       "--out", work + "/free-bin.npy", "--logits", work + "/free-bin-l.npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    r = test::run_ssc({"infer", "--model", model, "--depth", png, "--bin", bin, "--policy", "frustum", "--include-free",
                       "--codes", codes + "/" + nm + ".npy", "--out", work + "/free-codes.npy", "--logits",
                       work + "/free-codes-l.npy", "--quiet"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    CHECK(slurp(work + "/free-bin.npy") == slurp(work + "/free-codes.npy"));
    CHECK(slurp(work + "/free-bin-l.npy") == slurp(work + "/free-codes-l.npy"));
    CHECK(slurp(work + "/free-bin-l.npy") != slurp(work + "/wl0.npy"));  // more blocks than without --include-free
  }
  fs::remove(codes + "/" + names[1] + ".npy");
  expect_error({"--depth", scenes, "--policy", "frustum", "--codes", codes}, names[1] + ".npy: missing");
}
