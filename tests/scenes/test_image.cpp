#include <doctest/doctest.h>

#include <filesystem>

#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "test_support.h"

using namespace ssc;

TEST_CASE("png_rgb_round_trips_pixels_exactly") {
  RgbImage img(7, 5);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 7; ++x) {
      uint8_t* p = img.px(x, y);
      p[0] = uint8_t(x * 30);
      p[1] = uint8_t(y * 50);
      p[2] = uint8_t(x * y);
    }
  const std::string path = test::temp_dir("png") + "/a.png";
  write_png_rgb(path, img);
  const RgbImage back = read_png_rgb(path);
  CHECK(back.width == 7);
  CHECK(back.height == 5);
  CHECK(back.rgb == img.rgb);
}

TEST_CASE("png_reader_rejects_truncated_and_foreign_files_naming_them") {
  const std::string dir = test::temp_dir("pngbad");
  RgbImage img(16, 16, 10, 20, 30);
  const std::vector<uint8_t> bytes = encode_png_rgb(img);
  const std::string cut = dir + "/cut.png";
  write_file_atomic(cut, std::span<const uint8_t>(bytes.data(), bytes.size() / 2));
  CHECK_THROWS_WITH_AS(read_png_rgb(cut), doctest::Contains("cut.png"), Error);
  const std::string text = dir + "/text.png";
  write_file_atomic(text, std::string_view("hello, not a png"));
  CHECK_THROWS_WITH_AS(read_png_rgb(text), doctest::Contains("text.png"), Error);
  CHECK_THROWS_AS(read_png_rgb(dir + "/missing.png"), Error);
}

TEST_CASE("png_reader_reads_the_16_bit_depth_png_of_the_sample") {
  auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const RgbImage img = read_png_rgb(*dir + "/NYU0001_0000.png");
  CHECK(img.width == 640);
  CHECK(img.height == 480);
}

TEST_CASE("png_writer_rejects_inconsistent_images_and_leaves_no_file") {
  RgbImage img;
  img.width = 4;
  img.height = 4;
  img.rgb.resize(10);
  const std::string path = test::temp_dir("pngw") + "/x.png";
  CHECK_THROWS_AS(write_png_rgb(path, img), Error);
  CHECK_FALSE(std::filesystem::exists(path));
}
