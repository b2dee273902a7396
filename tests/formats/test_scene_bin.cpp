#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "test_support.h"

namespace {

const int64_t kN = ssc::kGrid240.count();

std::string header(float nan_at = -1) {
  float h[19] = {0.5f, -1.0f, -0.05f, 1, 0, 0, 0.1f, 0, 1, 0, 0.2f, 0, 0, 1, 1.5f, 0, 0, 0, 1};
  if (nan_at >= 0) h[int(nan_at)] = std::nanf("");
  return std::string(reinterpret_cast<const char*>(h), sizeof(h));
}

std::string pairs(std::initializer_list<std::pair<uint32_t, uint32_t>> p) {
  std::string s;
  for (auto [v, r] : p) {
    s.append(reinterpret_cast<const char*>(&v), 4);
    s.append(reinterpret_cast<const char*>(&r), 4);
  }
  return s;
}

std::string write_tmp(const std::string& bytes) {
  static int k = 0;
  const std::string p = ssc::test::temp_dir("bin") + "/s" + std::to_string(k++) + ".bin";
  std::ofstream(p, std::ios::binary) << bytes;
  return p;
}

std::string error_of(const std::string& bytes) {
  try {
    ssc::read_scene_bin(write_tmp(bytes));
  } catch (const ssc::Error& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST_CASE("scene_bin_reads_origin_pose_and_runs") {
  const auto s = ssc::read_scene_bin(write_tmp(header() + pairs({{255, 100}, {3, 50}, {0, uint32_t(kN - 150)}})));
  CHECK(s.origin[0] == 0.5f);
  CHECK(s.origin[2] == -0.05f);
  CHECK(s.pose[3] == 0.1f);
  CHECK(s.pose[11] == 1.5f);
  CHECK(s.labels.dims == ssc::kGrid240);
  CHECK(s.labels.data[99] == 255);
  CHECK(s.labels.data[100] == 3);
  CHECK(s.labels.data[149] == 3);
  CHECK(s.labels.data[150] == 0);
}

TEST_CASE("scene_bin_accepts_matlab_single_run_one_short") {
  const auto s = ssc::read_scene_bin(write_tmp(header() + pairs({{255, uint32_t(kN - 1)}})));
  CHECK(std::all_of(s.labels.data.begin(), s.labels.data.end(), [](uint8_t v) { return v == 255; }));
  // Only a single run may be one short.
  CHECK(error_of(header() + pairs({{0, 10}, {255, uint32_t(kN - 11)}})).find("short of the volume") != std::string::npos);
}

TEST_CASE("scene_bin_rejects_runs_that_overflow_or_fall_short") {
  CHECK(error_of(header() + pairs({{0, uint32_t(kN)}, {1, 1}})).find("past the volume") != std::string::npos);
  CHECK(error_of(header() + pairs({{0, 0xFFFFFFFFu}})).find("past the volume") != std::string::npos);
  CHECK(error_of(header() + pairs({{0, 1000}, {1, 1000}})).find("short of the volume (8294400)") != std::string::npos);
}

TEST_CASE("scene_bin_rejects_truncated_header_odd_tail_bad_labels_and_nan_pose") {
  CHECK(error_of(header().substr(0, 50)).find("truncated header") != std::string::npos);
  CHECK(error_of(header()).find("no RLE data") != std::string::npos);
  CHECK(error_of(header() + pairs({{0, uint32_t(kN)}}) + "ab").find("odd tail") != std::string::npos);
  CHECK(error_of(header() + pairs({{0, uint32_t(kN)}}) + "abcd").find("unpaired") != std::string::npos);
  CHECK(error_of(header() + pairs({{40, uint32_t(kN)}})).find("label 40") != std::string::npos);
  CHECK(error_of(header(5) + pairs({{0, uint32_t(kN)}})).find("NaN") != std::string::npos);
  CHECK(error_of(header(1) + pairs({{0, uint32_t(kN)}})).find("origin") != std::string::npos);
  const std::string msg = error_of(header().substr(0, 50));
  CHECK(msg.find(".bin: ") != std::string::npos);  // names the file
  CHECK(msg.find('\n') == std::string::npos);      // one line
}

TEST_CASE("scene_bin_write_read_round_trip") {
  ssc::SceneBin s;
  s.origin = {-1.5f, 0.25f, -0.05f};
  s.pose = {0, 0, 1, 2, -1, 0, 0, 3, 0, -1, 0, 1.4f, 0, 0, 0, 1};
  s.labels = ssc::LabelVolume(ssc::kGrid240, 255);
  for (int i = 1000; i < 5000; ++i) s.labels.data[size_t(i)] = uint8_t(i % 37);
  const std::string p = write_tmp("");
  ssc::write_scene_bin(p, s);
  const auto r = ssc::read_scene_bin(p);
  CHECK(r.origin == s.origin);
  CHECK(r.pose == s.pose);
  CHECK(r.labels.data == s.labels.data);
}

TEST_CASE("nyu_sample_bin_has_the_protocol_histogram_and_round_trips_byte_identical") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const std::string path = *dir + "/NYU0001_0000.bin";
  CHECK(ssc::read_scene_bin_rle(path).size() == 86494);
  const auto s = ssc::read_scene_bin(path);
  std::map<int, int64_t> hist;
  for (uint8_t v : s.labels.data) ++hist[v];
  CHECK(hist[0] == 1558348);
  CHECK(hist[255] == 6470381);
  CHECK(std::isfinite(s.origin[0]));
  CHECK(s.origin[2] == doctest::Approx(-0.05f).epsilon(1e-3));
  const std::string out = ssc::test::temp_dir("binrt") + "/copy.bin";
  ssc::write_scene_bin(out, s);
  CHECK(ssc::read_file(out) == ssc::read_file(path));
  const auto h = ssc::read_scene_bin_header(path);
  CHECK(h.pose == s.pose);
}

TEST_CASE("pose_intrinsics_and_origin_parse_lists_and_reject_nan") {
  const auto p = ssc::parse_pose("--pose", "1,0,0,0, 0,1,0,0, 0,0,1,1.5");
  CHECK(p[11] == 1.5f);
  CHECK(p[15] == 1.0f);
  CHECK_THROWS_WITH_AS(ssc::parse_pose("--pose", "1,0,0,0,0,1,0,0,0,0,1,nan"), doctest::Contains("--pose"), ssc::Error);
  CHECK_THROWS_AS(ssc::parse_pose("--pose", "1,0,0"), ssc::Error);
  CHECK_THROWS_WITH_AS(ssc::parse_pose("--pose", "1,0,0,0,0,1,0,0,0,0,1,0,0,0,1,1"), doctest::Contains("last row"),
                       ssc::Error);
  const auto k = ssc::parse_intrinsics("--intrinsics", "500,501,319.5,239.5");
  CHECK(k.fx == 500.0f);
  CHECK(k.cy == 239.5f);
  CHECK_THROWS_AS(ssc::parse_intrinsics("--intrinsics", "0,1,2,3"), ssc::Error);
  const std::string f = write_tmp("");
  std::ofstream(f) << "1 0 0 0\n0 1 0 0\n0 0 1 2\n0 0 0 1\n";
  CHECK(ssc::parse_pose("--pose", f)[11] == 2.0f);
  CHECK(ssc::parse_origin("--origin", "-1,2,-0.05")[2] == -0.05f);
  CHECK_THROWS_AS(ssc::parse_origin("--origin", "1,2"), ssc::Error);
}
