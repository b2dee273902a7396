// Pictures and PLY export: sizes, palette colours, parseable files, bad input.
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "ssc/formats/npy.h"
#include "ssc/render.h"
#include "test_support.h"

using namespace ssc;
namespace fs = std::filesystem;

namespace {

// A floor slab (2), a wall (3) and a bed block (6) in a 12x9x12 grid.
LabelVolume toy_room() {
  LabelVolume v(GridDims{12, 9, 12}, 0);
  for (int z = 0; z < 12; ++z)
    for (int x = 0; x < 12; ++x) v.at(x, 0, z) = 2;
  for (int y = 1; y < 9; ++y)
    for (int x = 0; x < 12; ++x) v.at(x, y, 11) = 3;
  for (int z = 3; z < 7; ++z)
    for (int y = 1; y < 3; ++y)
      for (int x = 2; x < 8; ++x) v.at(x, y, z) = 6;
  return v;
}

// Does some pixel show palette colour c under some shading factor?
bool colour_present(const RgbImage& img, const std::array<uint8_t, 3>& c) {
  const double cc = double(c[0]) * c[0] + double(c[1]) * c[1] + double(c[2]) * c[2];
  for (int i = 0; i < img.width * img.height; ++i) {
    const uint8_t* p = img.rgb.data() + size_t(i) * 3;
    const double r = (p[0] * double(c[0]) + p[1] * double(c[1]) + p[2] * double(c[2])) / cc;
    if (r < 0.3) continue;
    double err = 0;
    for (int k = 0; k < 3; ++k) err = std::max(err, std::fabs(p[k] - r * c[size_t(k)]));
    if (err < 3.0) return true;
  }
  return false;
}

}  // namespace

TEST_CASE("voxel_faces_keep_only_exposed_faces") {
  LabelVolume one(GridDims{3, 3, 3}, 0);
  one.at(1, 1, 1) = 5;
  const VoxelMesh m1 = voxel_faces(one, {0, 0, 0}, 1.0f);
  CHECK(m1.triangles.size() == 6 * 2 * 3);
  CHECK(m1.lo[0] == 1.0f);
  CHECK(m1.hi[2] == 2.0f);
  one.at(2, 1, 1) = 5;  // two touching cubes: 10 faces
  CHECK(voxel_faces(one, {0, 0, 0}, 1.0f).triangles.size() == 10 * 2 * 3);
  one.at(0, 0, 0) = 255;  // outside the room: never drawn
  CHECK(voxel_faces(one, {0, 0, 0}, 1.0f).triangles.size() == 10 * 2 * 3);
  std::vector<bool> hidden(256, false);
  hidden[5] = true;
  CHECK(voxel_faces(one, {0, 0, 0}, 1.0f, hidden).triangles.empty());
}

TEST_CASE("rendered_voxels_have_the_requested_size_and_show_the_palette_colours") {
  const VoxelMesh m = voxel_faces(toy_room(), {0, 0, 0}, 0.08f);
  const RgbImage img = render_voxels(m, sscnet_palette(), overview_view(m, nullptr, 160, 120));
  CHECK(img.width == 160);
  CHECK(img.height == 120);
  for (int c : {2, 3, 6}) CHECK_MESSAGE(colour_present(img, sscnet_palette()[size_t(c)]), "class ", c);
  CHECK_FALSE(colour_present(img, sscnet_palette()[7]));  // sofa is not in the scene
  const uint8_t* corner = img.px(0, 0);
  CHECK((corner[0] == 255 && corner[1] == 255 && corner[2] == 255));  // background
  // Same picture whatever the thread count is guaranteed by construction; the
  // same call twice must give the same bytes.
  CHECK(render_voxels(m, sscnet_palette(), overview_view(m, nullptr, 160, 120)).rgb == img.rgb);
}

TEST_CASE("depth_colour_map_is_black_where_depth_is_missing_and_blue_to_red_with_distance") {
  DepthImage d;
  d.width = 3;
  d.height = 1;
  d.metres = {0.0f, 1.5f, 4.0f};
  const RgbImage img = render_depth(d, 1.0f, 4.0f);
  CHECK(img.px(0, 0)[0] == 0);
  CHECK(img.px(0, 0)[2] == 0);
  CHECK(img.px(1, 0)[2] > img.px(1, 0)[0]);  // near: blue-ish
  CHECK(img.px(2, 0)[0] > img.px(2, 0)[2]);  // far: red-ish
}

TEST_CASE("captions_are_drawn_above_each_panel") {
  RgbImage a(100, 50, 255, 255, 255), b(100, 50, 255, 255, 255);
  const RgbImage out = compose_panels({a, b}, {"GT", "SSCNET"});
  CHECK(out.width == 204);
  CHECK(out.height > 50);
  int dark = 0;
  for (int y = 0; y < out.height - 50; ++y)
    for (int x = 0; x < out.width; ++x) dark += out.px(x, y)[0] < 100;
  CHECK(dark > 20);
  CHECK(text_width("AB", 2) == 22);
}

TEST_CASE("exported_ply_parses_with_matching_counts_in_binary_and_ascii") {
  const VoxelMesh m = voxel_faces(toy_room(), {0, 0, 0}, 0.08f);
  const size_t nv = m.vertices.size() / 3, nf = m.triangles.size() / 3;
  const std::string bin = voxel_ply(m, sscnet_palette(), true);
  const size_t end = bin.find("end_header\n");
  REQUIRE(end != std::string::npos);
  const std::string header = bin.substr(0, end);
  CHECK(header.find("format binary_little_endian 1.0") != std::string::npos);
  CHECK(header.find("element vertex " + std::to_string(nv) + "\n") != std::string::npos);
  CHECK(header.find("element face " + std::to_string(nf) + "\n") != std::string::npos);
  CHECK(bin.size() == end + 11 + nv * 15 + nf * 13);
  // First face: count byte 3 and indices in range.
  const char* face = bin.data() + end + 11 + nv * 15;
  CHECK(face[0] == 3);
  int32_t idx[3];
  std::memcpy(idx, face + 1, 12);
  for (int32_t i : idx) CHECK((i >= 0 && size_t(i) < nv));
  const std::string ascii = voxel_ply(m, sscnet_palette(), false);
  std::istringstream in(ascii.substr(ascii.find("end_header\n") + 11));
  std::string line;
  size_t lines = 0;
  while (std::getline(in, line)) ++lines;
  CHECK(lines == nv + nf);
}

TEST_CASE("render_and_export_commands_write_pictures_and_meshes_and_refuse_bad_input") {
  const std::string dir = test::temp_dir("render");
  write_volume(dir + "/a.npy", toy_room());
  LabelVolume b = toy_room();
  b.at(5, 5, 5) = 9;
  write_volume(dir + "/b.npy", b);
  auto r = test::run_ssc({"render", "--labels", dir + "/a.npy", "--compare", dir + "/b.npy", "--captions", "gt,pred",
                          "--width", "120", "--height", "90", "--out", dir + "/cmp.png"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  const RgbImage cmp = read_png_rgb(dir + "/cmp.png");
  CHECK(cmp.width == 244);
  CHECK(cmp.height > 90);
  CHECK(colour_present(cmp, sscnet_palette()[9]));
  r = test::run_ssc({"export", "--labels", dir + "/a.npy", "--out", dir + "/a.ply"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(fs::file_size(dir + "/a.ply") > 1000);
  // Bad input: unknown class ids, mismatched grids, camera view without a pose.
  LabelVolume bad = toy_room();
  bad.at(0, 0, 0) = 40;
  write_volume(dir + "/bad.npy", bad);
  write_volume(dir + "/small.npy", LabelVolume(GridDims{4, 4, 4}, 2));
  for (const auto& args : std::vector<std::vector<std::string>>{
           {"render", "--labels", dir + "/bad.npy", "--out", dir + "/x.png"},
           {"render", "--labels", dir + "/a.npy", "--compare", dir + "/small.npy", "--out", dir + "/x.png"},
           {"render", "--labels", dir + "/a.npy", "--view", "camera", "--out", dir + "/x.png"},
           {"render", "--labels", dir + "/missing.npy", "--out", dir + "/x.png"},
           {"export", "--labels", dir + "/bad.npy", "--out", dir + "/x.ply"}}) {
    const auto e = test::run_ssc(args);
    CHECK(e.exit_code != 0);
    CHECK(e.err.rfind("ssc: ", 0) == 0);
  }
  CHECK_FALSE(fs::exists(dir + "/x.png"));
  CHECK_FALSE(fs::exists(dir + "/x.ply"));
}

TEST_CASE("render_of_the_sample_in_the_camera_view_and_its_depth_map") {
  auto s = test::nyu_sample_dir();
  if (!s) return;
  const std::string dir = test::temp_dir("render-nyu");
  const auto r = test::run_ssc({"render", "--labels", *s + "/NYU0001_0000.bin", "--view", "camera", "--width", "160", "--height",
                                "120", "--depth", *s + "/NYU0001_0000.png", "--out", dir + "/nyu.png"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  const RgbImage img = read_png_rgb(dir + "/nyu.png");
  CHECK(img.width == 324);
  // The camera sees wall, floor and furniture of the ground truth.
  for (int c : {2, 3, 10}) CHECK_MESSAGE(colour_present(img, sscnet_palette()[size_t(c)]), "class ", c);
}
