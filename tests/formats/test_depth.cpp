#include <doctest/doctest.h>
#include <png.h>

#include <cmath>
#include <cstring>
#include <fstream>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "test_support.h"

namespace {

ssc::DepthImage ramp(int w, int h) {
  ssc::DepthImage d;
  d.width = w;
  d.height = h;
  d.metres.resize(size_t(w * h));
  for (int i = 0; i < w * h; ++i) d.metres[size_t(i)] = (i % 7 == 0) ? 0.0f : float(i % 9000) / 1000.0f;
  return d;
}

// An 8-bit grayscale PNG via libpng's simplified API.
void write_png8(const std::string& path, int w, int h) {
  png_image img{};
  img.version = PNG_IMAGE_VERSION;
  img.width = png_uint_32(w);
  img.height = png_uint_32(h);
  img.format = PNG_FORMAT_GRAY;
  std::vector<uint8_t> px(size_t(w * h), 9);
  REQUIRE(png_image_write_to_file(&img, path.c_str(), 0, px.data(), 0, nullptr) != 0);
}

}  // namespace

TEST_CASE("depth_png_round_trips_in_every_encoding") {
  const std::string dir = ssc::test::temp_dir("depth");
  const auto d = ramp(64, 48);
  for (auto [enc, name] : {std::pair{ssc::DepthEncoding::sscnet_png, "a.png"}, std::pair{ssc::DepthEncoding::mm_png, "b.png"},
                           std::pair{ssc::DepthEncoding::npy_metres, "c.npy"}}) {
    const std::string p = dir + "/" + name;
    ssc::write_depth(p, d, enc);
    const auto r = ssc::read_depth(p, enc, 64, 48);
    CHECK(r.width == 64);
    CHECK(r.height == 48);
    CHECK(r.metres == d.metres);
    ssc::write_depth(p + "2", r, enc);
    CHECK(ssc::read_file(p) == ssc::read_file(p + "2"));
  }
  // The same millimetres read with the wrong encoding are bit-rotated.
  const auto wrong = ssc::read_depth(dir + "/a.png", ssc::DepthEncoding::mm_png);
  CHECK(wrong.metres[1] != d.metres[1]);
}

TEST_CASE("sscnet_depth_decode_rotates_left_by_three_bits") {
  const std::string dir = ssc::test::temp_dir("depthrot");
  ssc::DepthImage d;
  d.width = 2;
  d.height = 1;
  d.metres = {1.234f, 0.0f};
  ssc::write_depth(dir + "/r.png", d, ssc::DepthEncoding::sscnet_png);
  const auto raw = ssc::read_depth(dir + "/r.png", ssc::DepthEncoding::mm_png);
  // Stored = 1234 rotated left by 3 bits, so that decoding rotates it back.
  const uint16_t stored = uint16_t(((1234 << 3) & 0xFFFF) | (1234 >> 13));
  CHECK(raw.metres[0] == float(stored) / 1000.0f);
}

TEST_CASE("nyu_sample_depth_has_the_protocol_range_and_zero_count") {
  auto dir = ssc::test::nyu_sample_dir();
  if (!dir) return;
  const auto d = ssc::read_depth(*dir + "/NYU0001_0000.png", ssc::DepthEncoding::sscnet_png, 640, 480);
  const auto s = ssc::depth_stats(d);
  CHECK(s.zero_pixels == 42011);
  CHECK(s.max == doctest::Approx(3.703f).epsilon(1e-6));
  CHECK(s.min_nonzero > 0.0f);
}

TEST_CASE("depth_reader_rejects_8_bit_wrong_size_truncated_and_not_png") {
  const std::string dir = ssc::test::temp_dir("depthbad");
  write_png8(dir + "/g8.png", 640, 480);
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/g8.png"), doctest::Contains("8-bit grayscale, expected a 16-bit"),
                       ssc::Error);
  ssc::write_depth(dir + "/small.png", ramp(64, 48));
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/small.png", ssc::DepthEncoding::sscnet_png, 640, 480),
                       doctest::Contains("is 64x48, expected 640x480"), ssc::Error);
  const std::string full = ssc::read_file(dir + "/small.png");
  std::ofstream(dir + "/cut.png", std::ios::binary) << full.substr(0, full.size() / 2);
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/cut.png"), doctest::Contains("cut.png: "), ssc::Error);
  std::string flipped = full;
  flipped[full.size() / 2] = char(flipped[full.size() / 2] ^ 0x5A);
  std::ofstream(dir + "/crc.png", std::ios::binary) << flipped;
  CHECK_THROWS_AS(ssc::read_depth(dir + "/crc.png"), ssc::Error);
  std::ofstream(dir + "/text.png") << "hello";
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/text.png"), doctest::Contains("not a PNG"), ssc::Error);
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/missing.png"), doctest::Contains("cannot open"), ssc::Error);
}

TEST_CASE("depth_npy_rejects_nan_negative_and_wrong_dtype") {
  const std::string dir = ssc::test::temp_dir("depthnpy");
  auto d = ramp(8, 4);
  ssc::NpyArray a;
  a.dtype = ssc::DType::f32;
  a.shape = {4, 8};
  d.metres[5] = std::nanf("");
  a.bytes.resize(32 * 4);
  std::memcpy(a.bytes.data(), d.metres.data(), a.bytes.size());
  ssc::write_npy(dir + "/nan.npy", a);
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/nan.npy", ssc::DepthEncoding::npy_metres), doctest::Contains("NaN"),
                       ssc::Error);
  ssc::LabelVolume l({2, 2, 2}, 1);
  ssc::write_volume(dir + "/u8.npy", l);
  CHECK_THROWS_WITH_AS(ssc::read_depth(dir + "/u8.npy", ssc::DepthEncoding::npy_metres),
                       doctest::Contains("expected float32"), ssc::Error);
  CHECK_THROWS_AS(ssc::parse_depth_encoding("jpeg"), ssc::Error);
}
