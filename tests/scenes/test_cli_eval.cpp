// `ssc masks` and `ssc eval` end to end on the real sample and SSCNet's own
// released prediction for it, against the independent numpy reference
// (eval_reference.py), plus the bad inputs of issue 3 section 5.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "test_support.h"

namespace fs = std::filesystem;
using namespace ssc;

namespace {

// SSCNet's released prediction (sample README): grid indices and a palette
// colour per occupied voxel -> a 60x36x60 label volume. The file's x and z are
// MATLAB's ndgrid order, i.e. grid z and grid x: read that way, 4,935 of its
// 7,298 voxels lie on occupied ground truth, read as (x, y, z) only 759.
LabelVolume sscnet_prediction(const std::string& ply) {
  static const int palette[12][3] = {{22, 191, 206}, {214, 38, 40},   {43, 160, 43},  {158, 216, 229},
                                     {114, 158, 206}, {204, 204, 91}, {255, 186, 119}, {147, 102, 188},
                                     {30, 119, 181},  {188, 188, 33}, {255, 127, 12},  {196, 175, 214}};
  std::ifstream in(ply);
  std::string line;
  while (std::getline(in, line) && line.rfind("end_header", 0) != 0) {
  }
  LabelVolume v(kGrid60, 0);
  float x, y, z;
  int r, g, b;
  while (in >> x >> y >> z >> r >> g >> b) {
    int cls = -1;
    for (int c = 0; c < 12; ++c)
      if (palette[c][0] == r && palette[c][1] == g && palette[c][2] == b) cls = c;
    REQUIRE(cls >= 0);
    v.at(int(z), int(y), int(x)) = uint8_t(cls);
  }
  return v;
}

std::string slurp(const std::string& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// A number after "key": in a small JSON text (enough for our own outputs).
double json_value(const std::string& text, const std::string& key, size_t from = 0) {
  const size_t k = text.find("\"" + key + "\":", from);
  REQUIRE(k != std::string::npos);
  const size_t start = k + key.size() + 3;
  if (text.compare(start, 5, " null") == 0 || text.compare(start, 4, "null") == 0) return std::nan("");
  return std::stod(text.substr(start));
}

struct Fixture {
  std::string root, gt, pred, codes;
  bool ok = false;
  Fixture() {
    auto dir = test::nyu_sample_dir();
    if (!dir) return;
    root = test::temp_dir("eval");
    gt = root + "/gt";
    pred = root + "/pred";
    codes = root + "/codes";
    fs::create_directories(gt);
    fs::create_directories(pred);
    fs::create_directories(codes);
    // Two scenes from the one frame: SSCNet's prediction, and a copy of it
    // with every predicted wall turned into furniture (different per-scene
    // numbers, so averaging and summing differ).
    for (const char* name : {"NYU0001_0000", "NYU9001_0000"}) {
      fs::create_symlink(*dir + "/NYU0001_0000.bin", gt + "/" + name + ".bin");
      fs::create_symlink(*dir + "/NYU0001_0000.png", gt + "/" + name + ".png");
    }
    LabelVolume p = sscnet_prediction(*dir + "/sscnet-prediction.ply");
    write_volume(pred + "/NYU0001_0000.npy", p);
    for (auto& l : p.data)
      if (l == 3) l = 10;
    write_volume(pred + "/NYU9001_0000.npy", p);
    ok = true;
  }
};

}  // namespace

TEST_CASE("eval_on_the_sample_matches_the_numpy_reference_and_computed_codes_match_ssc_masks") {
  Fixture f;
  if (!f.ok) return;
  // Both scenes are the same frame: one `ssc masks` run gives both code files.
  const auto r = test::run_ssc({"masks", "--depth", f.gt + "/NYU0001_0000.png", "--bin", f.gt + "/NYU0001_0000.bin",
                                "--res", "60", "--out", f.codes + "/NYU0001_0000.npy", "--quiet"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  fs::copy(f.codes + "/NYU0001_0000.npy", f.codes + "/NYU9001_0000.npy");
  // Codes computed by `ssc eval` itself equal those of `ssc masks` (one scene, to
  // keep the test fast: the function is the same for every scene).
  const std::string gt1 = f.root + "/gt1", pred1 = f.root + "/pred1";
  fs::create_directories(gt1);
  fs::create_directories(pred1);
  fs::copy(f.gt + "/NYU0001_0000.bin", gt1 + "/NYU0001_0000.bin");
  fs::copy(f.gt + "/NYU0001_0000.png", gt1 + "/NYU0001_0000.png");
  fs::copy(f.pred + "/NYU0001_0000.npy", pred1 + "/NYU0001_0000.npy");
  const auto a1 = test::run_ssc({"eval", "--pred", pred1, "--gt", gt1, "--json", f.root + "/a1.json", "--quiet"});
  REQUIRE_MESSAGE(a1.exit_code == 0, a1.err);
  const auto b1 = test::run_ssc({"eval", "--pred", pred1, "--gt", gt1, "--codes", f.codes, "--json", f.root + "/b1.json", "--quiet"});
  REQUIRE_MESSAGE(b1.exit_code == 0, b1.err);
  CHECK(slurp(f.root + "/a1.json") == slurp(f.root + "/b1.json"));  // one mask function for both commands

  const auto a = test::run_ssc({"eval", "--pred", f.pred, "--gt", f.gt, "--codes", f.codes, "--json", f.root + "/a.json",
                                "--csv", f.root + "/a.csv", "--md", f.root + "/a.md", "--quiet"});
  REQUIRE_MESSAGE(a.exit_code == 0, a.err);
  const std::string ja = slurp(f.root + "/a.json");
  CHECK(a.out.find("| pred |") != std::string::npos);
  CHECK(slurp(f.root + "/a.md") == a.out);
  CHECK(slurp(f.root + "/a.csv").find("NYU9001_0000") != std::string::npos);

  const auto py = test::run_shell("/usr/bin/python3 -c 'import numpy' 2>/dev/null");
  if (py.exit_code != 0) {
    const char* ci = std::getenv("CI");
    if (ci && std::string(ci) == "true") FAIL("numpy is missing for /usr/bin/python3");
    test::skip("numpy not importable by /usr/bin/python3");
    return;
  }
  const auto ref = test::run_shell("/usr/bin/python3 '" + test::source_dir() + "/tests/scenes/eval_reference.py' '" + f.gt +
                                   "' '" + f.pred + "' '" + f.codes + "' '" + f.root + "/ref.json'");
  REQUIRE_MESSAGE(ref.exit_code == 0, ref.err);
  const std::string jr = slurp(f.root + "/ref.json");
  const size_t sc = ja.find("\"scene_completion\"");
  CHECK(json_value(ja, "precision", sc) == doctest::Approx(json_value(jr, "precision")).epsilon(1e-9));
  CHECK(json_value(ja, "recall", sc) == doctest::Approx(json_value(jr, "recall")).epsilon(1e-9));
  CHECK(json_value(ja, "iou", sc) == doctest::Approx(json_value(jr, "iou")).epsilon(1e-9));
  CHECK(json_value(ja, "miou") == doctest::Approx(json_value(jr, "miou")).epsilon(1e-9));
  // Per-class counts: the reference lists tp/fp/fn for classes 1..11.
  const size_t cls = ja.find("\"classes\"");
  size_t pos = cls;
  const size_t tp_list = jr.find("\"tp\": [") + 7;
  std::istringstream tps(jr.substr(tp_list, jr.find(']', tp_list) - tp_list));
  for (int c = 1; c <= 11; ++c) {
    pos = ja.find("\"id\": " + std::to_string(c) + ",", pos);
    REQUIRE(pos != std::string::npos);
    long long want = 0;
    char comma;
    tps >> want;
    tps >> comma;
    CHECK(json_value(ja, "tp", pos) == double(want));
  }
  std::printf("eval on NYU0001_0000 with SSCNet's released prediction:\n%s", a.out.c_str());

  // Coarse ranks are scored with their own classes (rank 2: 3 classes).
  const auto r2 = test::run_ssc({"eval", "--pred", f.pred, "--gt", f.gt, "--codes", f.codes, "--rank", "2", "--pred-fine",
                                 "--json", f.root + "/r2.json", "--quiet"});
  REQUIRE_MESSAGE(r2.exit_code == 0, r2.err);
  const std::string j2 = slurp(f.root + "/r2.json");
  CHECK(json_value(j2, "num_classes") == 3.0);
  CHECK(j2.find("\"id\": 2,") != std::string::npos);
  CHECK(j2.find("\"id\": 3,") == std::string::npos);
  // Scene completion does not depend on the rank (empty stays empty).
  CHECK(json_value(j2, "iou", j2.find("\"scene_completion\"")) == doctest::Approx(json_value(ja, "iou", sc)));
}

TEST_CASE("eval_refuses_bad_inputs_with_one_line_naming_the_file_and_writes_nothing") {
  Fixture f;
  if (!f.ok) return;
  const std::string out = f.root + "/out.json";
  const auto fails = [&](std::vector<std::string> args, const std::string& must_name) {
    args.insert(args.end(), {"--json", out, "--quiet"});
    const auto r = test::run_ssc(args);
    CHECK(r.exit_code != 0);
    CHECK_MESSAGE(r.err.find(must_name) != std::string::npos, r.err);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK_FALSE(fs::exists(out));
  };
  const std::string empty = f.root + "/empty";
  fs::create_directories(empty);
  fails({"eval", "--pred", empty, "--gt", f.gt}, "empty");
  fails({"eval", "--pred", f.pred, "--gt", empty}, "empty");
  // A missing partner: a prediction without ground truth, and the reverse.
  const std::string extra = f.root + "/extra";
  fs::create_directories(extra);
  fs::copy(f.pred + "/NYU0001_0000.npy", extra + "/NYU0001_0000.npy");
  fs::copy(f.pred + "/NYU0001_0000.npy", extra + "/NYU0002_0000.npy");
  fails({"eval", "--pred", extra, "--gt", f.gt}, "NYU0002_0000.npy");
  fs::remove(extra + "/NYU0002_0000.npy");
  fails({"eval", "--pred", extra, "--gt", f.gt}, "NYU9001_0000.bin");
  // Wrong shape, out-of-range class.
  const std::string bad = f.root + "/bad";
  fs::create_directories(bad);
  fs::copy(f.pred + "/NYU0001_0000.npy", bad + "/NYU0001_0000.npy");
  write_volume(bad + "/NYU9001_0000.npy", LabelVolume(GridDims{60, 36, 59}, 0));
  fails({"eval", "--pred", bad, "--gt", f.gt}, "NYU9001_0000.npy");
  LabelVolume high(kGrid60, 0);
  high.data[123] = 12;
  write_volume(bad + "/NYU9001_0000.npy", high);
  fails({"eval", "--pred", bad, "--gt", f.gt}, "NYU9001_0000.npy");
  // Fine ids given as rank-1 predictions (without --pred-fine) are out of range too.
  fails({"eval", "--pred", bad, "--gt", f.gt, "--rank", "1"}, "NYU0001_0000.npy");
  // A depth frame that does not belong to the ground truth (a wall 7.5 m away).
  const std::string gt2 = f.root + "/gt2";
  fs::create_directories(gt2);
  fs::copy(f.gt + "/NYU9001_0000.bin", gt2 + "/NYU9001_0000.bin");
  DepthImage far;
  far.width = 640;
  far.height = 480;
  far.metres.assign(640 * 480, 7.5f);
  write_depth(gt2 + "/NYU9001_0000.png", far);
  const std::string one = f.root + "/one";
  fs::create_directories(one);
  fs::copy(f.pred + "/NYU9001_0000.npy", one + "/NYU9001_0000.npy");
  fails({"eval", "--pred", one, "--gt", gt2}, "NYU9001_0000.png");
  // A ground truth without its depth frame, or without its given codes.
  fs::remove(gt2 + "/NYU9001_0000.png");
  fails({"eval", "--pred", one, "--gt", gt2}, "NYU9001_0000");
  fails({"eval", "--pred", one, "--gt", gt2, "--codes", empty}, "NYU9001_0000.npy");
  // ssc masks: the same mismatched frame.
  write_depth(f.root + "/far.png", far);
  const auto m = test::run_ssc({"masks", "--depth", f.root + "/far.png", "--bin", f.gt + "/NYU0001_0000.bin", "--out", out});
  CHECK(m.exit_code != 0);
  CHECK(m.err.find("far.png") != std::string::npos);
  CHECK_FALSE(fs::exists(out));
}

