#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "test_support.h"

namespace fs = std::filesystem;

namespace {

bool one_line_error(const ssc::test::RunResult& r) {
  return r.exit_code != 0 && !r.err.empty() && r.err.find('\n') == r.err.size() - 1 && r.err.rfind("ssc: ", 0) == 0;
}

std::string write_bytes(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string p = dir + "/" + name;
  std::ofstream(p, std::ios::binary) << bytes;
  return p;
}

}  // namespace

TEST_CASE("cli_labels_tsdf_info_have_help") {
  for (const char* cmd : {"labels", "tsdf", "info"}) {
    const auto r = ssc::test::run_ssc({cmd, "--help"});
    CHECK(r.exit_code == 0);
    CHECK(r.out.find("--") != std::string::npos);
  }
}

TEST_CASE("cli_labels_at_60_and_240_match_the_library_on_the_sample") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const std::string tmp = ssc::test::temp_dir("cli-labels");
  const std::string bin = *dir + "/NYU0001_0000.bin";
  auto r = ssc::test::run_ssc({"labels", "--bin", bin, "--res", "60", "--out", tmp + "/l60.npy"});
  REQUIRE(r.exit_code == 0);
  const auto scene = ssc::read_scene_bin(bin);
  CHECK(ssc::read_label_volume(tmp + "/l60.npy", ssc::kGrid60).data == ssc::scene_labels(scene.labels, 4, 4).data);
  r = ssc::test::run_ssc({"labels", "--bin", bin, "--res", "60", "--rank", "2", "--out", tmp + "/l60r2.npy"});
  REQUIRE(r.exit_code == 0);
  CHECK(ssc::read_label_volume(tmp + "/l60r2.npy", ssc::kGrid60).data == ssc::scene_labels(scene.labels, 4, 2).data);
  r = ssc::test::run_ssc({"labels", "--bin", bin, "--res", "240", "--raw", "--out", tmp + "/raw.npy"});
  REQUIRE(r.exit_code == 0);
  CHECK(ssc::read_label_volume(tmp + "/raw.npy", ssc::kGrid240).data == scene.labels.data);
}

TEST_CASE("cli_tsdf_matches_the_library_on_the_sample") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const std::string tmp = ssc::test::temp_dir("cli-tsdf");
  const auto r = ssc::test::run_ssc({"tsdf", "--depth", *dir + "/NYU0001_0000.png", "--bin", *dir + "/NYU0001_0000.bin",
                                     "--out", tmp + "/t.npy"});
  REQUIRE(r.exit_code == 0);
  const auto scene = ssc::read_scene_bin_header(*dir + "/NYU0001_0000.bin");
  const auto depth = ssc::read_depth(*dir + "/NYU0001_0000.png");
  const auto want = ssc::compute_tsdf(depth, ssc::Intrinsics{}, scene.pose, scene.origin);
  CHECK(ssc::read_float_volume(tmp + "/t.npy", ssc::kGrid240).data == want.tsdf.data);
  // The same through --pose/--origin lists.
  std::string pose, origin;
  for (float v : scene.pose) pose += (pose.empty() ? "" : ",") + std::to_string(v);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.9g,%.9g,%.9g", double(scene.origin[0]), double(scene.origin[1]),
                double(scene.origin[2]));
  origin = buf;
  pose.clear();
  for (float v : scene.pose) {
    std::snprintf(buf, sizeof buf, "%.9g", double(v));
    pose += (pose.empty() ? "" : ",") + std::string(buf);
  }
  const auto r2 = ssc::test::run_ssc({"tsdf", "--depth", *dir + "/NYU0001_0000.png", "--pose", pose, "--origin", origin,
                                      "--out", tmp + "/t2.npy"});
  REQUIRE(r2.exit_code == 0);
  CHECK(ssc::read_file(tmp + "/t2.npy") == ssc::read_file(tmp + "/t.npy"));
}

TEST_CASE("cli_info_reports_the_sample_facts") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  auto r = ssc::test::run_ssc({"info", *dir + "/NYU0001_0000.bin"});
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("86494 RLE pairs") != std::string::npos);
  CHECK(r.out.find("1558348") != std::string::npos);
  CHECK(r.out.find("6470381") != std::string::npos);
  r = ssc::test::run_ssc({"info", *dir + "/NYU0001_0000.png"});
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("640x480") != std::string::npos);
  CHECK(r.out.find("3.703 m") != std::string::npos);
  CHECK(r.out.find("42011") != std::string::npos);
  const std::string tmp = ssc::test::temp_dir("cli-info");
  ssc::write_volume(tmp + "/v.npy", ssc::LabelVolume({4, 3, 2}, 7));
  r = ssc::test::run_ssc({"info", tmp + "/v.npy"});
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("uint8 (2, 3, 4)") != std::string::npos);
}

TEST_CASE("cli_bad_inputs_give_one_line_errors_and_no_output_file") {
  const std::string tmp = ssc::test::temp_dir("cli-bad");
  const std::string out = tmp + "/out.npy";
  // A .bin whose single run overflows the volume; a truncated header; a short RLE.
  std::string header(76, '\0');
  reinterpret_cast<float*>(header.data())[3 + 15] = 1.0f;  // pose[15] = 1
  std::string overflow = header;
  const uint32_t pair[2] = {0, 9000000};
  overflow.append(reinterpret_cast<const char*>(pair), 8);
  const std::string bad_bins[] = {write_bytes(tmp, "overflow.bin", overflow),
                                  write_bytes(tmp, "trunc.bin", header.substr(0, 40)),
                                  write_bytes(tmp, "odd.bin", header + "xyz")};
  for (const auto& b : bad_bins) {
    auto r = ssc::test::run_ssc({"labels", "--bin", b, "--out", out});
    CHECK(one_line_error(r));
    CHECK(r.err.find(b) != std::string::npos);
    CHECK(!fs::exists(out));
    r = ssc::test::run_ssc({"info", b});
    CHECK(one_line_error(r));
  }
  // A depth image that is not 16-bit / not a PNG.
  const std::string notpng = write_bytes(tmp, "d.png", "definitely not a png");
  auto r = ssc::test::run_ssc({"tsdf", "--depth", notpng, "--pose", "1,0,0,0,0,1,0,0,0,0,1,0", "--origin", "0,0,0",
                               "--out", out});
  CHECK(one_line_error(r));
  CHECK(!fs::exists(out));
  // A small 16-bit PNG where 640x480 is required.
  ssc::DepthImage small;
  small.width = 8;
  small.height = 6;
  small.metres.assign(48, 1.0f);
  ssc::write_depth(tmp + "/small.png", small);
  r = ssc::test::run_ssc({"tsdf", "--depth", tmp + "/small.png", "--pose", "1,0,0,0,0,1,0,0,0,0,1,0", "--origin",
                          "0,0,0", "--out", out});
  CHECK(one_line_error(r));
  CHECK(r.err.find("expected 640x480") != std::string::npos);
  CHECK(!fs::exists(out));
  // NaN in the pose.
  r = ssc::test::run_ssc({"tsdf", "--depth", tmp + "/small.png", "--intrinsics", "5,5,4,3", "--pose",
                          "1,0,0,0,0,nan,0,0,0,0,1,0", "--origin", "0,0,0", "--out", out});
  CHECK(one_line_error(r));
  CHECK(!fs::exists(out));
  // A taxonomy that is not a hierarchy; a wrong rank.
  const std::string tax =
      write_bytes(tmp, "t.txt", "fine: empty a b\nrank 3: empty = empty | x = a b | y = b\n");
  r = ssc::test::run_ssc({"labels", "--bin", bad_bins[0], "--taxonomy", tax, "--out", out});
  CHECK(one_line_error(r));
  CHECK(r.err.find("t.txt") != std::string::npos);
  // A corrupt .npy.
  const std::string npy = write_bytes(tmp, "x.npy", std::string("\x93NUMPY\x01\x00\x40\x00", 10) + "{'descr': '<f4'");
  r = ssc::test::run_ssc({"info", npy});
  CHECK(one_line_error(r));
  r = ssc::test::run_ssc({"info", tmp + "/missing.bin"});
  CHECK(one_line_error(r));
  CHECK(!fs::exists(out));
}

TEST_CASE("cli_labels_rejects_bad_options") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const std::string tmp = ssc::test::temp_dir("cli-opts");
  const std::string bin = *dir + "/NYU0001_0000.bin";
  for (const std::vector<std::string>& extra :
       {std::vector<std::string>{"--res", "120"}, {"--rank", "5"}, {"--raw", "--res", "60"}}) {
    std::vector<std::string> args = {"labels", "--bin", bin, "--out", tmp + "/o.npy"};
    args.insert(args.end(), extra.begin(), extra.end());
    const auto r = ssc::test::run_ssc(args);
    CHECK(one_line_error(r));
    CHECK(!fs::exists(tmp + "/o.npy"));
  }
}
