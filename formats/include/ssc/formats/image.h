// 8-bit RGB images and their PNG files (libpng).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace ssc {

struct RgbImage {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // row-major, 3 bytes per pixel, top row first

  RgbImage() = default;
  RgbImage(int w, int h, uint8_t r = 0, uint8_t g = 0, uint8_t b = 0);
  uint8_t* px(int x, int y) { return rgb.data() + (size_t(y) * size_t(width) + size_t(x)) * 3; }
  const uint8_t* px(int x, int y) const { return rgb.data() + (size_t(y) * size_t(width) + size_t(x)) * 3; }
};

// Encodes an 8-bit RGB PNG in memory; a size that does not match the pixels,
// or 0 / more than 65535 pixels on a side, is an ssc::Error.
std::vector<uint8_t> encode_png_rgb(const RgbImage& image);
// Writes it atomically (ssc::write_file_atomic).
void write_png_rgb(const std::string& path, const RgbImage& image);
// Reads any 8- or 16-bit PNG (grey, grey+alpha, palette, RGB, RGBA) as 8-bit
// RGB (alpha dropped, 16-bit reduced to its high byte). A truncated or corrupt
// file is an ssc::Error naming the file.
RgbImage read_png_rgb(const std::string& path);

}  // namespace ssc
