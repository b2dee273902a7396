#include <doctest/doctest.h>

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "sscm_test_util.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"
#include "test_support.h"

namespace fs = std::filesystem;
using namespace ssc;

namespace {

// Same fixture directory as test_checkpoint.cpp (make_checkpoints.py, cached in the build tree).
std::optional<std::string> cli_fixtures() {
  static std::optional<std::string> dir;
  static bool tried = false;
  if (!tried) {
    tried = true;
    const std::string script = ssc::test::source_dir() + "/tests/convert/make_checkpoints.py";
    const fs::path root = fs::path(SSC_BIN).parent_path().parent_path() / "test-fixtures";
    const fs::path final_dir = root / ("convert-" + sha256_hex(read_file(script)).substr(0, 16));
    if (fs::exists(final_dir / "done")) {
      dir = final_dir.string();
    } else if (ssc::test::have_torch()) {
      const fs::path tmp = root / ("tmp-" + std::to_string(::getpid()));
      fs::create_directories(tmp);
      auto r = ssc::test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + script + "' '" + tmp.string() + "'");
      if (r.exit_code != 0) FAIL("make_checkpoints.py failed: " << r.err);
      std::ofstream(tmp / "done") << "ok\n";
      std::error_code ec;
      fs::rename(tmp, final_dir, ec);
      if (ec) fs::remove_all(tmp, ec);
      dir = final_dir.string();
    }
  }
  if (!dir) {
    const char* ci = std::getenv("CI");
    if (ci && std::string(ci) == "true") FAIL("torch is required under CI");
    ssc::test::skip("torch not available to /usr/bin/python3");
  }
  return dir;
}

bool one_line(const std::string& s) { return !s.empty() && s.find('\n') == s.size() - 1; }

// The failing command exits 1 with one line naming `what` and leaves no output.
void check_refused(const std::vector<std::string>& args, const std::string& out, const std::string& what) {
  auto r = ssc::test::run_ssc(args);
  INFO("stderr: " << r.err);
  CHECK(r.exit_code == 1);
  CHECK(one_line(r.err));
  CHECK(r.err.find(what) != std::string::npos);
  CHECK_FALSE(fs::exists(out));
}

}  // namespace

TEST_CASE("convert_realtime_from_pt_npz_and_safetensors_gives_the_same_weights") {
  auto dir = cli_fixtures();
  if (!dir) return;
  const std::string tmp = ssc::test::temp_dir("cli");
  std::vector<SscmModel> models;
  for (const char* src : {"realtime.pt", "realtime.npz", "realtime.safetensors"}) {
    INFO(src);
    const std::string out = tmp + "/" + src + ".sscm";
    auto r = ssc::test::run_ssc({"convert", "--arch", "realtime", "--in", *dir + "/" + src, "--out", out, "--dataset",
                                 "nyu", "--epochs", "12", "--seed", "42"});
    INFO("stderr: " << r.err);
    REQUIRE(r.exit_code == 0);
    models.push_back(read_sscm(out));
    const ModelMetadata& m = models.back().meta;
    CHECK(m.arch == "realtime");
    CHECK(m.dataset == "nyu");
    CHECK(m.epochs == 12);
    CHECK(m.seed == 42);
    CHECK(m.source_checkpoint == src);
    CHECK(m.source_sha256 == sha256_hex(read_file(*dir + "/" + src)));
    CHECK(m.writer.rfind("ssc convert", 0) == 0);
    CHECK(m.taxonomy.num_classes[4] == 12);
    for (const auto& n : models.back().graph.nodes) CHECK(n.op != "batchnorm");  // folded
  }
  for (size_t i = 1; i < models.size(); ++i) {
    REQUIRE(models[i].weights.size() == models[0].weights.size());
    for (const auto& [name, t] : models[0].weights) CHECK(models[i].weights.at(name).values == t.values);
  }
}

TEST_CASE("inspect_prints_header_metadata_graph_tensors_and_writes_json") {
  const std::string tmp = ssc::test::temp_dir("cli");
  write_sscm(tmp + "/tiny.sscm", ssc::test::small_model());
  auto r = ssc::test::run_ssc({"inspect", tmp + "/tiny.sscm", "--json", tmp + "/tiny.json"});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  for (const char* s : {".sscm version 1.0", "arch tiny-test (version 3)", "input grid 20x12x16", "CGS ranks 1,3",
                        "conv1", "conv3d", "fc12.weight", "[12,2,1,1,1]", "parameters: 96"})
    CHECK_MESSAGE(r.out.find(s) != std::string::npos, std::string(s));
  const std::string json = read_file(tmp + "/tiny.json");
  CHECK(json.find("\"parameter_count\": 96") != std::string::npos);
  CHECK(json.find("\"arch\": \"tiny-test\"") != std::string::npos);
  // Valid JSON for an independent parser (Python's json; no torch needed).
  auto py = ssc::test::run_shell(std::string(SSC_TEST_PYTHON) + " -c 'import json,sys; json.load(open(sys.argv[1]))' '" +
                                 tmp + "/tiny.json'");
  CHECK(py.exit_code == 0);
}

TEST_CASE("inspect_refuses_a_corrupt_model_with_one_line") {
  const std::string tmp = ssc::test::temp_dir("cli");
  std::vector<uint8_t> b = serialize_sscm(ssc::test::small_model());
  b[b.size() - 3] ^= 0x10;  // inside the last tensor
  std::ofstream(tmp + "/bad.sscm", std::ios::binary).write(reinterpret_cast<const char*>(b.data()), static_cast<long>(b.size()));
  auto r = ssc::test::run_ssc({"inspect", tmp + "/bad.sscm", "--json", tmp + "/bad.json"});
  CHECK(r.exit_code == 1);
  CHECK(one_line(r.err));
  CHECK(r.err.find("bad.sscm: tensor 'fc12.bias' checksum mismatch") != std::string::npos);
  CHECK_FALSE(fs::exists(tmp + "/bad.json"));
}

TEST_CASE("convert_refuses_missing_extra_misshaped_and_nan_tensors_naming_them") {
  auto dir = cli_fixtures();
  if (!dir) return;
  const std::string tmp = ssc::test::temp_dir("cli");
  std::ifstream in(*dir + "/realtime.first");
  std::string first_line;
  std::getline(in, first_line);
  const std::string first = first_line.substr(0, first_line.find('|'));
  const std::string shape = "[" + first_line.substr(first_line.find('|') + 1) + "]";
  const std::string out = tmp + "/m.sscm";
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/realtime_misshaped.pt", "--out", out},
                out, "'" + first + "' has shape [");
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/realtime_misshaped.pt", "--out", out}, out,
                "expected " + shape);
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/realtime_missing_extra.pt", "--out", out}, out,
                "missing '" + first + "' " + shape);
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/realtime_missing_extra.pt", "--out", out}, out,
                "unexpected 'stray.weight' [3]");
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/realtime_nan.pt", "--out", out}, out,
                "tensor '" + first + "' contains NaN");
  // A checkpoint of another architecture is refused as a mismatch.
  check_refused({"convert", "--arch", "sscnet", "--in", *dir + "/realtime.pt", "--out", out}, out,
                "does not match architecture 'sscnet'");
}

TEST_CASE("convert_refuses_legacy_torchscript_and_hostile_checkpoints_without_output") {
  auto dir = cli_fixtures();
  if (!dir) return;
  const std::string out = ssc::test::temp_dir("cli") + "/m.sscm";
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/legacy.pt", "--out", out}, out, "legacy (pre-1.6)");
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/script.pt", "--out", out}, out, "TorchScript");
  check_refused({"convert", "--arch", "realtime", "--in", *dir + "/os_system.pt", "--out", out}, out,
                "pickle names global 'os.system', which is not allowed");
}

TEST_CASE("convert_refuses_bad_arguments_and_keeps_an_existing_output") {
  const std::string tmp = ssc::test::temp_dir("cli");
  const std::string out = tmp + "/m.sscm";
  check_refused({"convert", "--arch", "no-such-net", "--in", tmp + "/x.pt", "--out", out}, out, "no-such-net");
  check_refused({"convert", "--arch", "sscnet", "--ranks", "1", "--in", tmp + "/x.pt", "--out", out}, out,
                "--ranks applies only to the cgs-*");
  check_refused({"convert", "--arch", "cgs-sscnet", "--ranks", "1,4", "--in", tmp + "/x.pt", "--out", out}, out, "'4'");
  check_refused({"convert", "--arch", "sscnet", "--in", tmp + "/missing.pt", "--out", out}, out, "missing.pt: cannot open");
  std::ofstream(tmp + "/junk.pt") << "not a checkpoint";
  std::ofstream(out) << "old";
  auto r = ssc::test::run_ssc({"convert", "--arch", "sscnet", "--in", tmp + "/junk.pt", "--out", out});
  CHECK(r.exit_code == 1);
  CHECK(one_line(r.err));
  CHECK(read_file(out) == "old");
}
