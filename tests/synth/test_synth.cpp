#include <doctest/doctest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/synth.h"
#include "test_support.h"

namespace {

using ssc::synth::Style;

// An independent reader of protocol section 1, with plain fread.
struct PlainBin {
  float header[19];
  std::vector<uint8_t> labels;
};
bool read_plain_bin(const std::string& path, PlainBin& out) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return false;
  bool ok = std::fread(out.header, sizeof(float), 19, f) == 19;
  out.labels.clear();
  uint32_t pair[2];
  while (ok && std::fread(pair, sizeof(uint32_t), 2, f) == 2) {
    if (out.labels.size() + pair[1] > 240u * 144u * 240u) ok = false;
    else out.labels.insert(out.labels.end(), pair[1], static_cast<uint8_t>(pair[0]));
  }
  std::fclose(f);
  return ok && out.labels.size() == 240u * 144u * 240u;
}

// Fraction of valid depth pixels whose back-projected voxel (protocol section 4)
// is occupied in the ground truth, or has an occupied 26-neighbour.
double depth_label_agreement(const ssc::SceneBin& bin, const ssc::DepthImage& depth, int64_t* valid_out = nullptr) {
  const ssc::Intrinsics k;
  const auto& P = bin.pose;
  const auto& o = bin.origin;
  int64_t valid = 0, agree = 0;
  auto occupied = [&](int x, int y, int z) {
    if (!ssc::kGrid240.contains(x, y, z)) return false;
    const uint8_t l = bin.labels.at(x, y, z);
    return l > 0 && l < 255;
  };
  for (int v = 0; v < depth.height; ++v)
    for (int u = 0; u < depth.width; ++u) {
      const float d = depth.metres[static_cast<size_t>(v) * depth.width + u];
      if (d <= 0) continue;
      const float pc[3] = {(u - k.cx) * d / k.fx, (v - k.cy) * d / k.fy, d};
      float pw[3];
      for (int i = 0; i < 3; ++i) pw[i] = P[i * 4] * pc[0] + P[i * 4 + 1] * pc[1] + P[i * 4 + 2] * pc[2] + P[i * 4 + 3];
      const int x = static_cast<int>(std::floor((pw[1] - o[1]) / 0.02f));
      const int y = static_cast<int>(std::floor((pw[2] - o[2]) / 0.02f));
      const int z = static_cast<int>(std::floor((pw[0] - o[0]) / 0.02f));
      if (!ssc::kGrid240.contains(x, y, z)) continue;  // outside the volume: no ground truth there
      ++valid;
      bool ok = false;
      for (int dz = -1; dz <= 1 && !ok; ++dz)
        for (int dy = -1; dy <= 1 && !ok; ++dy)
          for (int dx = -1; dx <= 1 && !ok; ++dx) ok = occupied(x + dx, y + dy, z + dz);
      agree += ok;
    }
  if (valid_out) *valid_out = valid;
  return valid ? static_cast<double>(agree) / valid : 0.0;
}

}  // namespace

TEST_CASE("synth_rng_is_the_published_splitmix64_and_scene_seeds_differ") {
  uint64_t s = 0;
  // splitmix64's first two outputs from state 0 (Vigna's reference implementation)
  CHECK(ssc::synth::splitmix64(s) == 0xE220A8397B1DCDAFull);
  CHECK(ssc::synth::splitmix64(s) == 0x6E789E6AA1B965F4ull);
  CHECK(ssc::synth::scene_seed(1, 1) != ssc::synth::scene_seed(1, 2));
  CHECK(ssc::synth::scene_seed(1, 1) != ssc::synth::scene_seed(2, 1));
  ssc::synth::Rng a(7), b(7);
  for (int i = 0; i < 100; ++i) {
    const double x = a.uniform();
    CHECK(x == b.uniform());
    CHECK(x >= 0.0);
    CHECK(x < 1.0);
  }
}

TEST_CASE("synth_same_seed_gives_the_same_bytes_with_one_or_two_threads") {
  const std::string d1 = ssc::test::temp_dir("synth1"), d2 = ssc::test::temp_dir("synth2");
  ssc::synth::DatasetOptions opt;
  opt.count = 2;
  opt.seed = 11;
  opt.style = Style::nyu;
  opt.progress = false;
  opt.out_dir = d1;
  opt.threads = 1;
  ssc::synth::write_dataset(opt);
  opt.out_dir = d2;
  opt.threads = 2;
  ssc::synth::write_dataset(opt);
  for (const char* f : {"SYN00001_0000.bin", "SYN00001_0000.png", "SYN00002_0000.bin", "SYN00002_0000.png",
                        "manifest.json"}) {
    CAPTURE(f);
    const std::string a = ssc::read_file(d1 + "/" + f), b = ssc::read_file(d2 + "/" + f);
    CHECK(a.size() > 0);
    CHECK(a == b);
  }
  // a different seed gives a different scene
  const ssc::synth::Scene other = ssc::synth::generate_scene(12, 1, Style::nyu);
  CHECK(other.bin.labels.data != ssc::read_scene_bin(d1 + "/SYN00001_0000.bin").labels.data);
}

TEST_CASE("synth_files_read_back_with_the_formats_api_and_an_independent_fread_parser") {
  const std::string dir = ssc::test::temp_dir("synthread");
  ssc::synth::DatasetOptions opt;
  opt.count = 1;
  opt.seed = 5;
  opt.start = 7;
  opt.style = Style::nyucad;
  opt.progress = false;
  opt.out_dir = dir;
  ssc::synth::write_dataset(opt);
  const ssc::synth::Scene mem = ssc::synth::generate_scene(5, 7, Style::nyucad);
  const std::string base = dir + "/SYN00007_0000";
  const ssc::SceneBin bin = ssc::read_scene_bin(base + ".bin");
  CHECK(bin.labels.data == mem.bin.labels.data);
  CHECK(bin.origin == mem.bin.origin);
  CHECK(bin.pose == mem.bin.pose);
  const ssc::DepthImage depth = ssc::read_depth(base + ".png", ssc::DepthEncoding::sscnet_png, 640, 480);
  REQUIRE(depth.metres.size() == mem.depth.metres.size());
  for (size_t i = 0; i < depth.metres.size(); i += 97) CHECK(depth.metres[i] == doctest::Approx(mem.depth.metres[i]).epsilon(1e-6));

  PlainBin plain;
  REQUIRE(read_plain_bin(base + ".bin", plain));
  for (int i = 0; i < 3; ++i) CHECK(plain.header[i] == bin.origin[static_cast<size_t>(i)]);
  for (int i = 0; i < 16; ++i) CHECK(plain.header[3 + i] == bin.pose[static_cast<size_t>(i)]);
  CHECK(plain.labels == bin.labels.data);
  CHECK(plain.header[2] == doctest::Approx(-0.05f));
  CHECK(std::filesystem::exists(dir + "/manifest.json"));
  const std::string manifest = ssc::read_file(dir + "/manifest.json");
  CHECK(manifest.find("\"SYN00007_0000\"") != std::string::npos);
  CHECK(manifest.find("\"scene_seed\": \"" + std::to_string(mem.seed) + "\"") != std::string::npos);
}

TEST_CASE("synth_clean_depth_lands_on_occupied_ground_truth_voxels") {
  for (int64_t index : {1, 2}) {
    const ssc::synth::Scene s = ssc::synth::generate_scene(3, index, Style::nyucad);
    int64_t valid = 0;
    const double agree = depth_label_agreement(s.bin, s.depth, &valid);
    CAPTURE(index);
    CHECK(valid > 100000);
    CHECK(agree >= 0.95);
  }
  const ssc::synth::Scene noisy = ssc::synth::generate_scene(3, 1, Style::nyu);
  CHECK(depth_label_agreement(noisy.bin, noisy.depth) >= 0.85);
}

TEST_CASE("synth_kinect_noise_drops_some_pixels_and_perturbs_the_rest") {
  const ssc::synth::Scene clean = ssc::synth::generate_scene(9, 1, Style::nyucad);
  const ssc::synth::Scene noisy = ssc::synth::generate_scene(9, 1, Style::nyu);
  CHECK(clean.bin.labels.data == noisy.bin.labels.data);  // style changes the depth only
  int64_t clean_valid = 0, noisy_valid = 0, changed = 0, both = 0;
  double sum_abs_err = 0;
  for (size_t i = 0; i < clean.depth.metres.size(); ++i) {
    const float a = clean.depth.metres[i], b = noisy.depth.metres[i];
    clean_valid += a > 0;
    noisy_valid += b > 0;
    if (a > 0 && b > 0) {
      ++both;
      changed += a != b;
      sum_abs_err += std::fabs(a - b);
    }
    CHECK((b == 0 || (b >= 0.45f && b <= 8.0f)));
  }
  const double holes = 1.0 - static_cast<double>(noisy_valid) / clean_valid;
  CHECK(holes > 0.005);
  CHECK(holes < 0.4);
  CHECK(changed > both / 2);
  CHECK(sum_abs_err / both < 0.05);  // centimetres, not metres
}

TEST_CASE("synth_class_statistics_cover_every_class_with_walls_and_floor_large") {
  std::array<int64_t, 256> hist{};
  // ten rooms (about a quarter are bedrooms, a tenth bathrooms)
  for (int64_t index = 1; index <= 10; ++index) {
    const ssc::synth::Layout L = ssc::synth::make_layout(ssc::synth::scene_seed(1, index));
    const ssc::Pose pose = ssc::synth::camera_pose(L.camera);
    const ssc::LabelVolume v = ssc::synth::voxelise(L, ssc::synth::volume_origin(pose));
    for (uint8_t l : v.data) hist[ssc::map36to12(l)]++;
  }
  int64_t occupied = 0;
  for (int c = 1; c <= 11; ++c) occupied += hist[static_cast<size_t>(c)];
  for (int c = 1; c <= 11; ++c) {
    CAPTURE(c);
    CHECK(hist[static_cast<size_t>(c)] > 0);
  }
  CHECK(hist[0] > occupied);    // more empty space than stuff inside a room
  CHECK(hist[255] > 0);         // outside the room exists in the volume
  CHECK(hist[3] > hist[9]);     // walls outnumber televisions
  CHECK(hist[2] > hist[4]);     // floor outnumbers windows
  CHECK(hist[3] + hist[2] > occupied / 5);
  CHECK(hist[10] > hist[9]);    // furniture outnumbers tvs
}

TEST_CASE("synth_camera_is_inside_the_room_and_placed_like_nyu") {
  for (int64_t index = 1; index <= 40; ++index) {
    const ssc::synth::Layout L = ssc::synth::make_layout(ssc::synth::scene_seed(4, index));
    const ssc::synth::Camera& c = L.camera;
    CAPTURE(index);
    CHECK(L.room.inside(c.x, c.y));
    CHECK(c.z >= 0.8f);
    CHECK(c.z <= 1.8f);
    CHECK(c.z < L.room.height);
    CHECK(L.room.height >= 2.4f);
    CHECK(L.room.height <= 3.0f);
    const ssc::Pose P = ssc::synth::camera_pose(c);
    // R orthonormal, y_cam points down-ish, looks horizontally-ish
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) {
        double dot = 0;
        for (int i = 0; i < 3; ++i) dot += P[static_cast<size_t>(i * 4 + a)] * P[static_cast<size_t>(i * 4 + b)];
        CHECK(dot == doctest::Approx(a == b ? 1.0 : 0.0).epsilon(1e-5));
      }
    CHECK(P[9] < -0.8f);
    CHECK(P[15] == 1.0f);
    const auto o = ssc::synth::volume_origin(P);
    CHECK(o[2] == doctest::Approx(-0.05f));
    const float cx = o[0] + 2.4f - c.x, cy = o[1] + 2.4f - c.y;
    CHECK(std::hypot(cx, cy) == doctest::Approx(3.4f).epsilon(1e-4));
  }
}

TEST_CASE("synth_volume_placement_matches_the_real_nyu_sample") {
  const auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  PlainBin plain;
  REQUIRE(read_plain_bin(*dir + "/NYU0001_0000.bin", plain));
  ssc::Pose pose;
  for (int i = 0; i < 16; ++i) pose[static_cast<size_t>(i)] = plain.header[3 + i];
  const auto o = ssc::synth::volume_origin(pose);
  for (int i = 0; i < 3; ++i) CHECK(o[static_cast<size_t>(i)] == doctest::Approx(plain.header[i]).epsilon(1e-3));
  // the sample's camera also points y_cam down and z_cam forward
  CHECK(pose[9] < -0.9f);
  CHECK(std::fabs(pose[10]) < 0.5f);
}

TEST_CASE("synth_rejects_bad_arguments_with_one_line_errors") {
  const std::string dir = ssc::test::temp_dir("synthbad");
  auto r = ssc::test::run_ssc({"synth", "--out", dir + "/a", "--count", "0"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("--count") != std::string::npos);
  r = ssc::test::run_ssc({"synth", "--out", dir + "/a", "--count", "1000000000"});
  CHECK(r.exit_code != 0);
  r = ssc::test::run_ssc({"synth", "--out", dir + "/a", "--count", "-3"});
  CHECK(r.exit_code != 0);
  r = ssc::test::run_ssc({"synth", "--out", dir + "/a", "--count", "2", "--start", "99999"});
  CHECK(r.exit_code != 0);
  r = ssc::test::run_ssc({"synth", "--out", dir + "/a", "--count", "1", "--style", "suncg"});
  CHECK(r.exit_code != 0);
  ssc::write_file_atomic(dir + "/file", std::string_view("x"));
  r = ssc::test::run_ssc({"synth", "--out", dir + "/file", "--count", "1"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("not a directory") != std::string::npos);
  r = ssc::test::run_ssc({"synth", "--out", "/proc/ssc-synth-cannot-exist", "--count", "1"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("/proc/ssc-synth-cannot-exist") != std::string::npos);
  CHECK_FALSE(std::filesystem::exists(dir + "/a/manifest.json"));
}

TEST_CASE("synth_cli_writes_the_pairs_and_the_manifest_into_an_existing_directory") {
  const std::string dir = ssc::test::temp_dir("synthcli");
  ssc::write_file_atomic(dir + "/unrelated.txt", std::string_view("keep"));
  const auto r = ssc::test::run_ssc({"synth", "--out", dir, "--count", "1", "--seed", "3", "--style", "nyucad"});
  REQUIRE(r.exit_code == 0);
  CHECK(std::filesystem::exists(dir + "/SYN00001_0000.bin"));
  CHECK(std::filesystem::exists(dir + "/SYN00001_0000.png"));
  CHECK(std::filesystem::exists(dir + "/manifest.json"));
  CHECK(ssc::read_file(dir + "/unrelated.txt") == "keep");
  const ssc::synth::Scene mem = ssc::synth::generate_scene(3, 1, Style::nyucad);
  CHECK(ssc::read_scene_bin(dir + "/SYN00001_0000.bin").labels.data == mem.bin.labels.data);
}
