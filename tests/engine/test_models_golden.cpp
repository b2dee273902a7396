// Golden tests: each architecture (and CGS variants) with PyTorch random
// weights and a random input, computed by tools/pytorch/ssc_models.py, must be
// reproduced by the graph ssc builds (dense reference evaluator), before and
// after freeze_graph, and by the engine (ssc::Model) on the frozen graph; the
// .pt, .safetensors and .npz files must read back as the same tensors. Small grids keep the plain evaluator fast; full-size runs
// are scripts/benchmarks (docs/models.md).
#include <doctest/doctest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "ssc/engine.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/models.h"
#include "test_models_eval.h"
#include "test_support.h"

using namespace ssc;
namespace fs = std::filesystem;

namespace {

struct GoldenCase {
  std::string arch, ranks;  // ranks "1,2,3" ("-" for base models)
  int seed;
  std::string grid;  // z,y,x
  std::string name() const { return ranks == "-" ? arch : arch + "-r" + ranks; }
};

// Grids: multiples of 16 for edgenet-d (four poolings), 4 for sscnet, 2 for realtime.
const std::vector<GoldenCase> kCases = {
    {"sscnet", "-", 1, "24,16,20"},          {"edgenet-d", "-", 2, "16,16,32"},
    {"realtime", "-", 3, "16,12,14"},        {"cgs-sscnet", "1,2,3", 4, "16,12,20"},
    {"cgs-edgenet-d", "2,3", 5, "16,16,32"}, {"cgs-realtime", "1,2,3", 6, "12,10,14"},
    {"cgs-realtime", "1", 7, "10,8,12"},
};

bool under_ci() {
  const char* ci = std::getenv("CI");
  return ci && std::string(ci) == "true";
}

// Generates every case once per build tree (one interpreter: torch's import
// is the slow part) under <build>/test-cache/golden-<hash of the scripts and cases>.
// Empty when torch is missing (the caller skips, or fails under CI).
std::string golden_root() {
  static std::string root;
  if (!root.empty()) return root;
  const std::string py = test::source_dir() + "/tools/pytorch/";
  std::string key = read_file(py + "make_golden.py") + read_file(py + "ssc_models.py");
  for (const auto& c : kCases) key += c.name() + c.grid + std::to_string(c.seed) + "\n";
  char hex[32];
  std::snprintf(hex, sizeof hex, "%016zx", std::hash<std::string>{}(key));
  const fs::path cache = fs::path(SSC_BIN).parent_path().parent_path() / "test-cache";
  const fs::path dir = cache / (std::string("golden-") + hex);
  if (fs::exists(dir / "done")) return root = dir.string();
  if (!test::have_torch()) return {};

  const fs::path tmp = cache / (std::string("golden-") + hex + ".tmp." + std::to_string(::getpid()));
  fs::create_directories(tmp);
  std::string batch;
  for (const auto& c : kCases) {
    batch += "--arch " + c.arch + " --seed " + std::to_string(c.seed) + " --grid " + c.grid + " --out " +
             (tmp / c.name()).string();
    if (c.ranks != "-") batch += " --ranks " + c.ranks;
    batch += "\n";
  }
  write_file_atomic((tmp / "batch.txt").string(), batch);
  const auto r = test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + py + "make_golden.py' --batch '" +
                                 (tmp / "batch.txt").string() + "'");
  if (r.exit_code != 0) {
    fs::remove_all(tmp);
    FAIL("make_golden.py failed: " << r.err);
  }
  write_file_atomic((tmp / "done").string(), "ok\n");
  std::error_code ec;
  fs::rename(tmp, dir, ec);  // a concurrent test process may have won the race: use its copy
  if (ec) fs::remove_all(tmp);
  REQUIRE(fs::exists(dir / "done"));
  return root = dir.string();
}

struct Golden {
  std::map<std::string, std::vector<int64_t>> out_shapes;
  int64_t params = -1;
  test::DenseTensor input;
  WeightMap weights;
};

std::vector<float> as_floats(const NpyArray& a, const std::string& what) {
  REQUIRE_MESSAGE(a.dtype == DType::f32, what);
  std::vector<float> v(size_t(a.numel()));
  std::memcpy(v.data(), a.bytes.data(), v.size() * sizeof(float));
  return v;
}

Golden load(const std::string& dir, const GraphDef& g) {
  Golden gd;
  std::ifstream meta(dir + "/meta.txt");
  REQUIRE(meta.good());
  for (std::string line; std::getline(meta, line);) {
    std::istringstream ls(line);
    std::string kind;
    ls >> kind;
    if (kind == "params") ls >> gd.params;
    if (kind == "output") {
      std::string role, dims;
      ls >> role >> dims;
      std::vector<int64_t> s;
      std::istringstream ds(dims);
      for (std::string t; std::getline(ds, t, ',');) s.push_back(std::stoll(t));
      gd.out_shapes[role] = s;
    }
  }
  const NpyArray in = read_npy(dir + "/input.npy");
  REQUIRE(in.shape.size() == 3);
  gd.input = test::DenseTensor(1, {int(in.shape[2]), int(in.shape[1]), int(in.shape[0])});
  gd.input.v = as_floats(in, "input");
  for (const auto& p : g.params) {
    const NpyArray a = read_npy(dir + "/tensors/" + p.name + ".npy");
    gd.weights[p.name] = HostTensor{a.shape, as_floats(a, p.name)};
  }
  return gd;
}

// PyTorch's outputs vs ours: max abs error within 1e-4 of the output's scale,
// argmax over channels equal on >= 99.99% of voxels.
void compare(const std::string& dir, const std::map<std::string, test::DenseTensor>& got, const Golden& gd) {
  CHECK(got.size() == gd.out_shapes.size());
  for (const auto& [role, shape] : gd.out_shapes) {
    CAPTURE(role);
    REQUIRE(got.count(role));
    const test::DenseTensor& t = got.at(role);
    REQUIRE(shape == std::vector<int64_t>{t.c, t.g.z, t.g.y, t.g.x});
    const std::vector<float> ref = as_floats(read_npy(dir + "/" + role + ".npy"), role);
    float scale = 0, err = 0;
    for (size_t i = 0; i < ref.size(); ++i) {
      scale = std::max(scale, std::fabs(ref[i]));
      err = std::max(err, std::fabs(ref[i] - t.v[i]));
    }
    CHECK(scale > 0.1f);  // not a degenerate golden
    CHECK(err <= 1e-4f * scale);
    const int64_t vox = t.g.count();
    int64_t agree = 0;
    for (int64_t i = 0; i < vox; ++i) {
      int64_t a = 0, b = 0;
      for (int64_t c = 1; c < t.c; ++c) {
        if (ref[size_t(c * vox + i)] > ref[size_t(a * vox + i)]) a = c;
        if (t.v[size_t(c * vox + i)] > t.v[size_t(b * vox + i)]) b = c;
      }
      agree += a == b;
    }
    CHECK(double(agree) >= 0.9999 * double(vox));
  }
}

void run_case(const GoldenCase& c) {
  CAPTURE(c.name());
  const std::string root = golden_root();
  if (root.empty()) {
    if (under_ci()) FAIL("/usr/bin/python3 cannot import torch under CI");
    test::skip("/usr/bin/python3 cannot import torch");
    return;
  }
  const std::string dir = root + "/" + c.name();
  ModelOptions o;
  if (c.ranks != "-") o.cgs_ranks.clear();
  if (c.ranks != "-")
    for (char ch : c.ranks)
      if (ch != ',') o.cgs_ranks.push_back(ch - '0');
  const ModelSpec spec = build_model(c.arch, o);
  Golden gd = load(dir, spec.graph);
  CHECK(gd.params == model_cost(spec.graph, spec.input_grid).params);

  compare(dir, test::ref_run(spec.graph, gd.weights, gd.input), gd);

  GraphDef frozen = spec.graph;
  WeightMap fw = gd.weights;
  freeze_graph(frozen, fw);
  compare(dir, test::ref_run(frozen, fw, gd.input), gd);

  // The engine, on the frozen graph.
  const Model model = Model::compile(frozen, fw);
  Workspace ws;
  RunOptions ro;
  ro.labels = false;
  model.run(gd.input.v, {gd.input.g.z, gd.input.g.y, gd.input.g.x}, ws, ro);
  std::map<std::string, test::DenseTensor> got;
  for (const auto& role : model.output_roles()) {
    const OutputView v = ws.output(role);
    REQUIRE(v.shape.size() == 4);
    test::DenseTensor t(v.shape[0], {int(v.shape[3]), int(v.shape[2]), int(v.shape[1])});
    t.v.assign(v.values.begin(), v.values.end());
    got[role] = std::move(t);
  }
  compare(dir, got, gd);

  // The checkpoint files make_golden wrote hold the same tensors, in every format.
  // Explicit readers: read_checkpoint's content sniffing is the formats tests' business.
  const std::pair<const char*, WeightMap (*)(const std::string&)> readers[] = {
      {"model.pt", read_pytorch_checkpoint}, {"model.safetensors", read_safetensors}, {"model.npz", read_npz_weights}};
  for (const auto& [f, reader] : readers) {
    CAPTURE(f);
    const WeightMap w = reader(dir + "/" + f);
    for (const auto& p : spec.graph.params) {
      REQUIRE(w.count(p.name));
      CHECK(w.at(p.name).shape == p.shape);
      CHECK(w.at(p.name).values == gd.weights.at(p.name).values);
    }
  }
}

}  // namespace

TEST_CASE("golden_sscnet_matches_pytorch") { run_case(kCases[0]); }
TEST_CASE("golden_edgenet_d_matches_pytorch") { run_case(kCases[1]); }
TEST_CASE("golden_realtime_matches_pytorch") { run_case(kCases[2]); }
TEST_CASE("golden_cgs_sscnet_matches_pytorch") { run_case(kCases[3]); }
TEST_CASE("golden_cgs_edgenet_d_with_ranks_2_3_matches_pytorch") { run_case(kCases[4]); }
TEST_CASE("golden_cgs_realtime_matches_pytorch") { run_case(kCases[5]); }
TEST_CASE("golden_cgs_realtime_with_rank_1_only_matches_pytorch") { run_case(kCases[6]); }
