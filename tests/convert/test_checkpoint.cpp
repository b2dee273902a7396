#include <doctest/doctest.h>

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <cstring>
#include <limits>
#include <fstream>
#include <optional>
#include <sstream>

#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "test_support.h"

using namespace ssc;

namespace {

// The fixtures, written by make_checkpoints.py with real torch into the build
// tree, once per version of the script (ctest runs each case in its own process,
// and importing torch takes seconds); nullopt (test skipped) when torch is
// missing outside CI.
std::optional<std::string> fixtures() {
  static std::optional<std::string> dir;
  static bool tried = false;
  if (!tried) {
    tried = true;
    namespace fs = std::filesystem;
    const std::string script = ssc::test::source_dir() + "/tests/convert/make_checkpoints.py";
    const fs::path root = fs::path(SSC_BIN).parent_path().parent_path() / "test-fixtures";
    const fs::path final_dir = root / ("convert-" + sha256_hex(read_file(script)).substr(0, 16));
    if (fs::exists(final_dir / "done")) {
      dir = final_dir.string();
    } else if (ssc::test::have_torch()) {
      {
        const fs::path tmp = root / ("tmp-" + std::to_string(::getpid()));
        fs::create_directories(tmp);
        auto r = ssc::test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + script + "' '" + tmp.string() + "'");
        if (r.exit_code != 0) FAIL("make_checkpoints.py failed: " << r.err);
        std::ofstream(tmp / "done") << "ok\n";
        std::error_code ec;
        fs::rename(tmp, final_dir, ec);  // another process may have won the race: use theirs
        if (ec) fs::remove_all(tmp, ec);
      }
      dir = final_dir.string();
    }
  }
  if (!dir) {
    const char* ci = std::getenv("CI");
    if (ci && std::string(ci) == "true") FAIL("torch is required under CI (/usr/bin/python3 -c 'import torch')");
    ssc::test::skip("torch not available to /usr/bin/python3");
  }
  return dir;
}

WeightMap read_expected(const std::string& path) {
  std::ifstream in(path);
  REQUIRE(in.good());
  WeightMap m;
  std::string line;
  while (std::getline(in, line)) {
    const size_t a = line.find('|'), b = line.find('|', a + 1);
    HostTensor t;
    std::stringstream dims(line.substr(a + 1, b - a - 1));
    for (std::string d; std::getline(dims, d, ',');) t.shape.push_back(std::stoll(d));
    std::stringstream vals(line.substr(b + 1));
    for (std::string v; vals >> v;) t.values.push_back(std::strtof(v.c_str(), nullptr));
    m[line.substr(0, a)] = t;
  }
  return m;
}

void check_same(const WeightMap& got, const WeightMap& want) {
  CHECK(got.size() == want.size());
  for (const auto& [name, t] : want) {
    INFO("tensor " << name);
    REQUIRE(got.count(name) == 1);
    CHECK(got.at(name).shape == t.shape);
    CHECK(got.at(name).values == t.values);  // conversions are exact: same rounding as torch's .float()
  }
}

std::string error_of(WeightMap (*reader)(const std::string&), const std::string& path) {
  try {
    reader(path);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

std::string slurp(const std::string& p) { return read_file(p); }
void spit(const std::string& p, const std::string& bytes) { std::ofstream(p, std::ios::binary) << bytes; }

// Every prefix (in steps) and a flipped bit in every byte (in steps) must give
// an ssc::Error or a successful read, never a crash or hang.
void fuzz(WeightMap (*reader)(const std::string&), const std::string& good) {
  const std::string bytes = slurp(good);
  const size_t step = std::max<size_t>(1, bytes.size() / 200);  // ~400 cases: fast, also under ASan
  const std::string p = ssc::test::temp_dir("fuzz") + "/" + std::filesystem::path(good).filename().string();
  for (size_t len = 0; len < bytes.size(); len += step) {
    spit(p, bytes.substr(0, len));
    INFO("prefix " << len);
    CHECK_THROWS_AS(reader(p), Error);
  }
  for (size_t i = 0; i < bytes.size(); i += step) {
    std::string b = bytes;
    b[i] = static_cast<char>(b[i] ^ (1 << (i % 8)));
    spit(p, b);
    try {
      reader(p);
    } catch (const Error& e) {
      CHECK(std::string(e.what()).rfind(p + ": ", 0) == 0);
    }
  }
}

}  // namespace

TEST_CASE("sha256_matches_fips_180_test_vectors") {
  CHECK(sha256_hex("") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  CHECK(sha256_hex("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  CHECK(sha256_hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq") ==
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  CHECK(sha256_hex(std::string(1000000, 'a')) == "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TEST_CASE("pt_reader_converts_every_float_dtype_and_strided_views_from_real_torch") {
  auto dir = fixtures();
  if (!dir) return;
  const WeightMap w = read_pytorch_checkpoint(*dir + "/mixed.pt");
  check_same(w, read_expected(*dir + "/mixed.pt.expected"));
  CHECK(w.count("bn.num_batches_tracked") == 0);  // int64 counter dropped
  CHECK(w.at("transposed").shape == std::vector<int64_t>{6, 4});
  CHECK(w.at("scalar").shape.empty());
  CHECK(detect_checkpoint_format(*dir + "/mixed.pt") == CheckpointFormat::pytorch);
}

TEST_CASE("pt_reader_accepts_parameters_inside_a_training_checkpoint") {
  auto dir = fixtures();
  if (!dir) return;
  check_same(read_checkpoint(*dir + "/training.pt"), read_expected(*dir + "/training.pt.expected"));
}

TEST_CASE("pt_reader_refuses_integer_weights_naming_the_tensor") {
  auto dir = fixtures();
  if (!dir) return;
  const std::string e = error_of(read_pytorch_checkpoint, *dir + "/int.pt");
  CHECK(e.find("int.pt: tensor 'index' has dtype int64") != std::string::npos);
}

TEST_CASE("pt_reader_refuses_pickles_that_name_other_globals") {
  auto dir = fixtures();
  if (!dir) return;
  CHECK(error_of(read_pytorch_checkpoint, *dir + "/os_system.pt") ==
        *dir + "/os_system.pt: pickle names global 'os.system', which is not allowed");
  CHECK(error_of(read_pytorch_checkpoint, *dir + "/eval.pt").find("pickle names global '__builtin__.eval', which is not allowed") !=
        std::string::npos);
  CHECK(error_of(read_pytorch_checkpoint, *dir + "/proto4.pt").find("'builtins.eval', which is not allowed") !=
        std::string::npos);
}

TEST_CASE("pt_reader_refuses_legacy_and_torchscript_files_saying_how_to_resave") {
  auto dir = fixtures();
  if (!dir) return;
  const std::string legacy = error_of(read_checkpoint, *dir + "/legacy.pt");
  CHECK(legacy.find("legacy (pre-1.6)") != std::string::npos);
  CHECK(legacy.find("torch.save(model.state_dict(), path)") != std::string::npos);
  const std::string script = error_of(read_checkpoint, *dir + "/script.pt");
  CHECK(script.find("TorchScript") != std::string::npos);
  CHECK(script.find("torch.save(model.state_dict(), path)") != std::string::npos);
}

TEST_CASE("pt_reader_survives_truncation_and_bit_flips") {
  auto dir = fixtures();
  if (!dir) return;
  fuzz(read_pytorch_checkpoint, *dir + "/mixed.pt");
}

TEST_CASE("npz_reader_reads_stored_and_deflated_archives_from_numpy") {
  auto dir = fixtures();
  if (!dir) return;
  for (const char* f : {"stored.npz", "deflated.npz"}) {
    INFO(f);
    CHECK(detect_checkpoint_format(*dir + "/" + f) == CheckpointFormat::npz);
    check_same(read_checkpoint(*dir + "/" + f), read_expected(*dir + "/" + f + ".expected"));
  }
  CHECK(error_of(read_npz_weights, *dir + "/int.npz").find("tensor 'idx' has dtype int64") != std::string::npos);
}

TEST_CASE("npz_reader_survives_truncation_and_bit_flips") {
  auto dir = fixtures();
  if (!dir) return;
  fuzz(read_npz_weights, *dir + "/deflated.npz");
  fuzz(read_npz_weights, *dir + "/stored.npz");
}

TEST_CASE("safetensors_reader_converts_f16_bf16_f64_and_drops_num_batches_tracked") {
  auto dir = fixtures();
  if (!dir) return;
  CHECK(detect_checkpoint_format(*dir + "/model.safetensors") == CheckpointFormat::safetensors);
  check_same(read_checkpoint(*dir + "/model.safetensors"), read_expected(*dir + "/model.safetensors.expected"));
  CHECK(error_of(read_safetensors, *dir + "/int.safetensors").find("tensor 'i' has dtype int64") != std::string::npos);
}

TEST_CASE("safetensors_reader_validates_header_offsets_and_dtypes") {
  const std::string dir = ssc::test::temp_dir("st");
  auto make = [&](const std::string& json, const std::string& data) {
    std::string b(8, '\0');
    const uint64_t n = json.size();
    std::memcpy(b.data(), &n, 8);
    b += json + data;
    spit(dir + "/x.safetensors", b);
    return error_of(read_safetensors, dir + "/x.safetensors");
  };
  const std::string eight(8, '\0');
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", eight).empty());
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", eight + "x").find("cover 8 of the 9") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})", eight).find("need 12") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", eight)
            .find("overlap") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", eight).find("gap") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"C64","shape":[1],"data_offsets":[0,8]}})", eight).find("unknown dtype 'C64'") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,80]}})", eight).find("outside") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]})", eight).find("header JSON") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", eight).find("non-negative") != std::string::npos);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"a":{}})", eight).find("appears twice") != std::string::npos);
  std::string nan(8, '\0');
  const float q = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(nan.data(), &q, 4);
  CHECK(make(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", nan).empty());  // NaN is refused later, by convert
  // A header length past the end of the file.
  std::string b(8, '\0');
  b[0] = 100;
  spit(dir + "/short.safetensors", b + "{}");
  CHECK(error_of(read_safetensors, dir + "/short.safetensors").find("runs past the end") != std::string::npos);
}

TEST_CASE("safetensors_reader_survives_truncation_and_bit_flips") {
  auto dir = fixtures();
  if (!dir) return;
  fuzz(read_safetensors, *dir + "/model.safetensors");
}

TEST_CASE("checkpoint_detection_refuses_unknown_files") {
  const std::string dir = ssc::test::temp_dir("ck");
  spit(dir + "/junk.bin", "hello world, not a checkpoint");
  CHECK(error_of(read_checkpoint, dir + "/junk.bin").find("junk.bin: is not a recognised checkpoint") != std::string::npos);
  CHECK(error_of(read_checkpoint, dir + "/missing.pt").find("missing.pt: cannot open") != std::string::npos);
  spit(dir + "/empty.pt", "");
  CHECK_THROWS_AS(read_checkpoint(dir + "/empty.pt"), Error);
}
