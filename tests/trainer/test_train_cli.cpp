// ssc train end to end on a tiny synthetic set: kill -9 and --resume ends with
// the same bytes as an uninterrupted run (also with another thread count), a
// corrupt scene is skipped and named, a diverging run stops naming the step.
#include <doctest/doctest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"
#include "test_support.h"

namespace fs = std::filesystem;
using ssc::test::run_shell;
using ssc::test::run_ssc;

namespace {

// Two synthetic scenes, made once per test binary.
const std::string& tiny_data() {
  static const std::string dir = [] {
    const std::string d = ssc::test::temp_dir("train_data");
    const auto r = run_ssc({"synth", "--out", d, "--count", "2", "--seed", "5", "--style", "nyucad"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    return d;
  }();
  return dir;
}

std::vector<std::string> train_args(const std::string& out, const std::string& ckpt, int threads) {
  return {"train", "--arch", "realtime", "--data", tiny_data(), "--epochs", "1", "--batch", "1", "--lr", "0.02",
          "--lr-policy", "onecycle", "--out", out, "--checkpoint-dir", ckpt, "--checkpoint-every", "1",
          "--threads", std::to_string(threads), "--seed", "9", "--no-progress"};
}

std::string quoted(const std::vector<std::string>& args) {
  std::string s = std::string(SSC_BIN);
  for (const auto& a : args) s += " '" + a + "'";
  return s;
}

}  // namespace

TEST_CASE("train_killed_with_sigkill_and_resumed_ends_bit_identical_to_an_uninterrupted_run") {
  const std::string dir = ssc::test::temp_dir("train_resume");
  const auto full = run_ssc(train_args(dir + "/a.sscm", dir + "/ca", 2));
  REQUIRE_MESSAGE(full.exit_code == 0, full.err);
  CHECK(fs::exists(dir + "/ca/train.csv"));

  // Start a second run in the background, SIGKILL it once its first
  // checkpoint exists, then resume with one thread.
  const std::string ckpt = dir + "/cb/checkpoint.bin";
  const auto bg = run_shell(quoted(train_args(dir + "/b.sscm", dir + "/cb", 2)) + " >/dev/null 2>&1 & echo $!");
  REQUIRE(bg.exit_code == 0);
  const std::string pid = bg.out.substr(0, bg.out.find_first_not_of("0123456789"));
  bool killed = false;
  for (int i = 0; i < 6000 && !killed; ++i) {
    if (fs::exists(ckpt)) {
      run_shell("kill -9 " + pid);
      killed = true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  REQUIRE(killed);
  run_shell("while kill -0 " + pid + " 2>/dev/null; do sleep 0.05; done");
  CHECK_FALSE(fs::exists(dir + "/b.sscm"));
  auto args = train_args(dir + "/b.sscm", dir + "/cb", 1);
  args.push_back("--resume");
  const auto resumed = run_ssc(args);
  REQUIRE_MESSAGE(resumed.exit_code == 0, resumed.err);
  CHECK(ssc::read_file(dir + "/a.sscm") == ssc::read_file(dir + "/b.sscm"));
  const auto meta = ssc::read_sscm(dir + "/a.sscm").meta;
  CHECK(meta.writer.starts_with("ssc train"));
  CHECK(meta.epochs == 1);
  CHECK(meta.seed == 9);

  // Without --resume an existing checkpoint is never clobbered.
  const auto again = run_ssc(train_args(dir + "/c.sscm", dir + "/ca", 2));
  CHECK(again.exit_code != 0);
  CHECK(again.err.find("--resume") != std::string::npos);
}

TEST_CASE("train_skips_a_corrupt_scene_and_names_it") {
  const std::string dir = ssc::test::temp_dir("train_corrupt");
  const std::string data = dir + "/data";
  fs::create_directories(data);
  for (const auto& e : fs::directory_iterator(tiny_data())) fs::copy(e.path(), data + "/" + e.path().filename().string());
  std::string bin;
  for (const auto& e : fs::directory_iterator(data))
    if (e.path().extension() == ".bin") bin = e.path().string();
  const std::string bytes = ssc::read_file(bin);
  std::ofstream(bin, std::ios::binary | std::ios::trunc).write(bytes.data(), 100);
  auto args = train_args(dir + "/m.sscm", dir + "/ck", 2);
  args[4] = data;
  args[6] = "1";  // one epoch
  const auto r = run_ssc(args);
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(r.err.find(fs::path(bin).filename().string()) != std::string::npos);
  CHECK(fs::exists(dir + "/m.sscm"));
}

TEST_CASE("train_stops_with_a_message_naming_the_step_when_the_loss_diverges") {
  const std::string dir = ssc::test::temp_dir("train_nan");
  auto args = train_args(dir + "/m.sscm", dir + "/ck", 2);
  args[10] = "1e38";
  args[12] = "constant";
  const auto r = run_ssc(args);
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("loss is not finite") != std::string::npos);
  CHECK(r.err.find("step ") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/m.sscm"));
}

TEST_CASE("train_rejects_bad_options_and_data") {
  const std::string dir = ssc::test::temp_dir("train_bad");
  auto args = train_args(dir + "/m.sscm", dir + "/ck", 1);
  args[8] = "0";  // --batch 0
  CHECK(run_ssc(args).exit_code != 0);
  auto a2 = train_args(dir + "/m.sscm", dir + "/ck2", 1);
  a2[4] = dir + "/none";
  const auto r = run_ssc(a2);
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("none") != std::string::npos);
  auto a3 = train_args(dir + "/m.sscm", dir + "/ck3", 1);
  a3[2] = "resnet";
  CHECK(run_ssc(a3).exit_code != 0);
}
