// Depth images: SSCNet's bit-rotated 16-bit PNG, plain millimetre PNG, float32 .npy metres.
#include <png.h>

#include <cmath>
#include <csetjmp>
#include <cstring>
#include <memory>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"

namespace ssc {

namespace {

constexpr int kMaxSide = 16384;

struct PngErrorState {
  std::jmp_buf jmp;
  char message[256] = {0};
};

void png_error_fn(png_structp png, png_const_charp msg) {
  auto* st = static_cast<PngErrorState*>(png_get_error_ptr(png));
  std::snprintf(st->message, sizeof(st->message), "%s", msg ? msg : "unknown libpng error");
  std::longjmp(st->jmp, 1);
}
void png_warning_fn(png_structp, png_const_charp) {}

struct MemReader {
  const uint8_t* data;
  size_t size, pos;
};

void png_read_fn(png_structp png, png_bytep out, png_size_t n) {
  auto* r = static_cast<MemReader*>(png_get_io_ptr(png));
  if (n > r->size - r->pos) png_error(png, "truncated PNG data");
  std::memcpy(out, r->data + r->pos, n);
  r->pos += n;
}

void png_write_fn(png_structp png, png_bytep in, png_size_t n) {
  auto* out = static_cast<std::vector<uint8_t>*>(png_get_io_ptr(png));
  out->insert(out->end(), in, in + n);
}
void png_flush_fn(png_structp) {}

// Decodes a 16-bit single-channel PNG into its raw sample values.
// Everything libpng touches lives in plain C storage so that longjmp is safe.
void decode_png16(const std::string& path, const std::string& bytes, int& width, int& height,
                  std::vector<uint16_t>& samples) {
  if (bytes.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(bytes.data()), 0, 8) != 0)
    fail(path, "not a PNG file");
  PngErrorState st;
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &st, png_error_fn, png_warning_fn);
  if (!png) fail(path, "cannot initialise libpng");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    fail(path, "cannot initialise libpng");
  }
  MemReader reader{reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), 0};
  // Storage touched after setjmp lives on the heap behind a pointer that is
  // never modified after setjmp, so a longjmp leaves it well defined.
  struct Storage {
    std::vector<png_bytep> rows;
    std::vector<uint8_t> buffer;
    char why[320] = {0};
  };
  const auto storage = std::make_unique<Storage>();
  auto& rows = storage->rows;
  auto& buffer = storage->buffer;
  auto& why = storage->why;
  if (setjmp(st.jmp)) {
    png_destroy_read_struct(&png, &info, nullptr);
    fail(path, std::string("corrupt PNG: ") + st.message);
  }
  png_set_read_fn(png, &reader, png_read_fn);
  png_set_user_limits(png, kMaxSide, kMaxSide);
  png_read_info(png, info);
  const png_uint_32 w = png_get_image_width(png, info), h = png_get_image_height(png, info);
  const int bit_depth = png_get_bit_depth(png, info), color = png_get_color_type(png, info);
  if (bit_depth != 16 || color != PNG_COLOR_TYPE_GRAY) {
    std::snprintf(why, sizeof(why), "PNG is %d-bit %s, expected a 16-bit single-channel depth image", bit_depth,
                  color == PNG_COLOR_TYPE_GRAY         ? "grayscale"
                  : color == PNG_COLOR_TYPE_RGB        ? "RGB"
                  : color == PNG_COLOR_TYPE_RGB_ALPHA  ? "RGBA"
                  : color == PNG_COLOR_TYPE_PALETTE    ? "palette"
                  : color == PNG_COLOR_TYPE_GRAY_ALPHA ? "gray+alpha"
                                                       : "unknown colour type");
    png_destroy_read_struct(&png, &info, nullptr);
    fail(path, why);
  }
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  buffer.resize(size_t(w) * h * 2);
  rows.resize(h);
  for (png_uint_32 y = 0; y < h; ++y) rows[y] = buffer.data() + size_t(y) * w * 2;
  png_read_image(png, rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  width = static_cast<int>(w);
  height = static_cast<int>(h);
  samples.resize(size_t(w) * h);
  for (size_t i = 0; i < samples.size(); ++i)  // PNG samples are big-endian
    samples[i] = static_cast<uint16_t>(buffer[2 * i] << 8 | buffer[2 * i + 1]);
}

std::vector<uint8_t> encode_png16(const std::string& path, int width, int height, const std::vector<uint16_t>& samples) {
  std::vector<uint8_t> out;
  std::vector<uint8_t> buffer(samples.size() * 2);
  for (size_t i = 0; i < samples.size(); ++i) {
    buffer[2 * i] = static_cast<uint8_t>(samples[i] >> 8);
    buffer[2 * i + 1] = static_cast<uint8_t>(samples[i] & 0xFF);
  }
  std::vector<png_bytep> rows(static_cast<size_t>(height));
  for (int y = 0; y < height; ++y) rows[size_t(y)] = buffer.data() + size_t(y) * size_t(width) * 2;
  PngErrorState st;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &st, png_error_fn, png_warning_fn);
  if (!png) fail(path, "cannot initialise libpng");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    fail(path, "cannot initialise libpng");
  }
  if (setjmp(st.jmp)) {
    png_destroy_write_struct(&png, &info);
    fail(path, std::string("PNG encoding failed: ") + st.message);
  }
  png_set_write_fn(png, &out, png_write_fn, png_flush_fn);
  png_set_IHDR(png, info, static_cast<png_uint_32>(width), static_cast<png_uint_32>(height), 16, PNG_COLOR_TYPE_GRAY,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  png_write_image(png, rows.data());
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return out;
}

void check_size(const std::string& path, int w, int h, int expect_w, int expect_h) {
  if ((expect_w > 0 && w != expect_w) || (expect_h > 0 && h != expect_h))
    fail(path, "depth image is " + std::to_string(w) + "x" + std::to_string(h) + ", expected " +
                   std::to_string(expect_w) + "x" + std::to_string(expect_h));
}

}  // namespace

DepthEncoding parse_depth_encoding(const std::string& name) {
  if (name == "sscnet") return DepthEncoding::sscnet_png;
  if (name == "mm") return DepthEncoding::mm_png;
  if (name == "npy") return DepthEncoding::npy_metres;
  throw Error("unknown depth format '" + name + "' (expected sscnet, mm or npy)");
}

const char* depth_encoding_name(DepthEncoding e) {
  switch (e) {
    case DepthEncoding::sscnet_png: return "sscnet";
    case DepthEncoding::mm_png: return "mm";
    case DepthEncoding::npy_metres: return "npy";
  }
  return "?";
}

DepthEncoding guess_depth_encoding(const std::string& path) {
  if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".npy") == 0) return DepthEncoding::npy_metres;
  return DepthEncoding::sscnet_png;
}

DepthImage read_depth(const std::string& path, DepthEncoding encoding, int expect_width, int expect_height) {
  DepthImage d;
  if (encoding == DepthEncoding::npy_metres) {
    const NpyArray a = read_npy(path);
    if (a.dtype != DType::f32) fail(path, std::string("depth .npy is ") + dtype_name(a.dtype) + ", expected float32 metres");
    if (a.shape.size() != 2 || a.shape[0] < 1 || a.shape[1] < 1 || a.shape[0] > kMaxSide || a.shape[1] > kMaxSide)
      fail(path, "depth .npy must have shape (height, width) with sides in 1..16384");
    d.height = static_cast<int>(a.shape[0]);
    d.width = static_cast<int>(a.shape[1]);
    check_size(path, d.width, d.height, expect_width, expect_height);
    d.metres.resize(size_t(d.width) * size_t(d.height));
    std::memcpy(d.metres.data(), a.bytes.data(), a.bytes.size());
    for (size_t i = 0; i < d.metres.size(); ++i) {
      const float v = d.metres[i];
      if (!std::isfinite(v) || v < 0.0f)
        fail(path, "pixel " + std::to_string(i % size_t(d.width)) + "," + std::to_string(i / size_t(d.width)) +
                       " holds " + (std::isfinite(v) ? "a negative depth" : "NaN/inf") + " (use 0 for missing depth)");
    }
    return d;
  }
  const std::string bytes = read_file(path);
  std::vector<uint16_t> samples;
  decode_png16(path, bytes, d.width, d.height, samples);
  check_size(path, d.width, d.height, expect_width, expect_height);
  d.metres.resize(samples.size());
  const bool rotated = encoding == DepthEncoding::sscnet_png;
  for (size_t i = 0; i < samples.size(); ++i) {
    uint16_t v = samples[i];
    if (rotated) v = static_cast<uint16_t>((v << 13 | v >> 3) & 0xFFFF);
    d.metres[i] = static_cast<float>(v) / 1000.0f;  // SSCNet: (float)raw / 1000.0f
  }
  return d;
}

void write_depth(const std::string& path, const DepthImage& depth, DepthEncoding encoding) {
  if (depth.width < 1 || depth.height < 1 || depth.width > kMaxSide || depth.height > kMaxSide ||
      depth.metres.size() != size_t(depth.width) * size_t(depth.height))
    fail(path, "depth image size does not match its pixel count");
  for (float v : depth.metres)
    if (!std::isfinite(v) || v < 0.0f) fail(path, "depth holds NaN, inf or a negative value");
  if (encoding == DepthEncoding::npy_metres) {
    NpyArray a;
    a.dtype = DType::f32;
    a.shape = {depth.height, depth.width};
    a.bytes.resize(depth.metres.size() * 4);
    std::memcpy(a.bytes.data(), depth.metres.data(), a.bytes.size());
    write_npy(path, a);
    return;
  }
  std::vector<uint16_t> samples(depth.metres.size());
  for (size_t i = 0; i < samples.size(); ++i) {
    const float mm = std::round(depth.metres[i] * 1000.0f);
    if (mm > 65535.0f) fail(path, "depth " + std::to_string(depth.metres[i]) + " m does not fit a 16-bit millimetre PNG");
    uint16_t v = static_cast<uint16_t>(mm);
    if (encoding == DepthEncoding::sscnet_png) v = static_cast<uint16_t>((v >> 13 | v << 3) & 0xFFFF);
    samples[i] = v;
  }
  write_file_atomic(path, encode_png16(path, depth.width, depth.height, samples));
}

DepthStats depth_stats(const DepthImage& depth) {
  DepthStats s;
  bool any = false;
  for (float v : depth.metres) {
    if (v == 0.0f) {
      ++s.zero_pixels;
      continue;
    }
    if (!any) {
      s.min_nonzero = s.max = v;
      any = true;
    } else {
      s.min_nonzero = std::min(s.min_nonzero, v);
      s.max = std::max(s.max, v);
    }
  }
  return s;
}

}  // namespace ssc
