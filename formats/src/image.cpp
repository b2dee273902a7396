#include "ssc/formats/image.h"

#include <png.h>

#include <csetjmp>
#include <cstring>

#include "ssc/formats/error.h"

namespace ssc {

RgbImage::RgbImage(int w, int h, uint8_t r, uint8_t g, uint8_t b) : width(w), height(h) {
  if (w <= 0 || h <= 0 || w > 65535 || h > 65535) fail("", "image size must be 1..65535 on a side");
  rgb.resize(size_t(w) * size_t(h) * 3);
  for (size_t i = 0; i < rgb.size(); i += 3) {
    rgb[i] = r;
    rgb[i + 1] = g;
    rgb[i + 2] = b;
  }
}

namespace {

// libpng reports errors through longjmp; these handlers keep its message so the
// C++ side can throw once control is back in a frame with no libpng state.
struct PngErr {
  char message[256] = {0};
};

void on_png_error(png_structp png, png_const_charp msg) {
  auto* err = static_cast<PngErr*>(png_get_error_ptr(png));
  if (err) std::snprintf(err->message, sizeof err->message, "%s", msg ? msg : "libpng error");
  png_longjmp(png, 1);
}
void on_png_warning(png_structp, png_const_charp) {}

struct WriteSink {
  std::vector<uint8_t>* out;
};
void write_cb(png_structp png, png_bytep data, png_size_t n) {
  auto* sink = static_cast<WriteSink*>(png_get_io_ptr(png));
  sink->out->insert(sink->out->end(), data, data + n);
}
void flush_cb(png_structp) {}

struct ReadSource {
  const uint8_t* data;
  size_t size, pos;
};
void read_cb(png_structp png, png_bytep out, png_size_t n) {
  auto* src = static_cast<ReadSource*>(png_get_io_ptr(png));
  if (n > src->size - src->pos) png_error(png, "file is truncated");
  std::memcpy(out, src->data + src->pos, n);
  src->pos += n;
}

// Returns false with err filled on failure. All C++ objects live in the caller.
bool encode_impl(const RgbImage& img, std::vector<uint8_t>& out, std::vector<png_bytep>& rows, PngErr& err) {
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &err, on_png_error, on_png_warning);
  if (!png) {
    std::snprintf(err.message, sizeof err.message, "cannot create the PNG writer");
    return false;
  }
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    std::snprintf(err.message, sizeof err.message, "cannot create the PNG writer");
    return false;
  }
  WriteSink sink{&out};
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_set_write_fn(png, &sink, write_cb, flush_cb);
  png_set_IHDR(png, info, png_uint_32(img.width), png_uint_32(img.height), 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level(png, 6);
  png_write_info(png, info);
  png_write_image(png, rows.data());
  png_write_end(png, info);
  png_destroy_write_struct(&png, &info);
  return true;
}

bool decode_impl(const std::string& bytes, RgbImage& img, std::vector<png_bytep>& rows, PngErr& err) {
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &err, on_png_error, on_png_warning);
  if (!png) {
    std::snprintf(err.message, sizeof err.message, "cannot create the PNG reader");
    return false;
  }
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    std::snprintf(err.message, sizeof err.message, "cannot create the PNG reader");
    return false;
  }
  ReadSource src{reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), 0};
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return false;
  }
  png_set_read_fn(png, &src, read_cb);
  png_set_user_limits(png, 65535, 65535);
  png_read_info(png, info);
  const png_uint_32 w = png_get_image_width(png, info), h = png_get_image_height(png, info);
  const int color = png_get_color_type(png, info), depth = png_get_bit_depth(png, info);
  if (depth == 16) png_set_strip_16(png);
  if (color == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if ((color == PNG_COLOR_TYPE_GRAY || color == PNG_COLOR_TYPE_GRAY_ALPHA) && depth < 8) png_set_expand_gray_1_2_4_to_8(png);
  if (color == PNG_COLOR_TYPE_GRAY || color == PNG_COLOR_TYPE_GRAY_ALPHA) png_set_gray_to_rgb(png);
  png_set_strip_alpha(png);
  if (png_get_valid(png, info, PNG_INFO_tRNS)) png_set_tRNS_to_alpha(png), png_set_strip_alpha(png);
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  if (png_get_rowbytes(png, info) != size_t(w) * 3) png_error(png, "unexpected row layout after conversion to RGB");
  img.width = int(w);
  img.height = int(h);
  img.rgb.assign(size_t(w) * size_t(h) * 3, 0);
  rows.resize(h);
  for (png_uint_32 y = 0; y < h; ++y) rows[y] = img.rgb.data() + size_t(y) * size_t(w) * 3;
  png_read_image(png, rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return true;
}

}  // namespace

std::vector<uint8_t> encode_png_rgb(const RgbImage& image) {
  if (image.width <= 0 || image.height <= 0 || image.width > 65535 || image.height > 65535)
    fail("", "PNG: image size " + std::to_string(image.width) + "x" + std::to_string(image.height) + " is not 1..65535 on a side");
  if (image.rgb.size() != size_t(image.width) * size_t(image.height) * 3)
    fail("", "PNG: pixel buffer does not match the image size");
  std::vector<uint8_t> out;
  out.reserve(image.rgb.size() / 4 + 1024);
  std::vector<png_bytep> rows(size_t(image.height));
  for (int y = 0; y < image.height; ++y)
    rows[size_t(y)] = const_cast<png_bytep>(image.rgb.data() + size_t(y) * size_t(image.width) * 3);
  PngErr err;
  if (!encode_impl(image, out, rows, err)) fail("", std::string("PNG encoding failed: ") + err.message);
  return out;
}

void write_png_rgb(const std::string& path, const RgbImage& image) {
  std::vector<uint8_t> bytes;
  try {
    bytes = encode_png_rgb(image);
  } catch (const Error& e) {
    fail(path, e.what());
  }
  write_file_atomic(path, bytes);
}

RgbImage read_png_rgb(const std::string& path) {
  const std::string bytes = read_file(path);
  if (bytes.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(bytes.data()), 0, 8) != 0)
    fail(path, "not a PNG file (bad signature)");
  RgbImage img;
  std::vector<png_bytep> rows;
  PngErr err;
  if (!decode_impl(bytes, img, rows, err)) fail(path, std::string("corrupt PNG: ") + err.message);
  return img;
}

}  // namespace ssc
