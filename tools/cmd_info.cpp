// `ssc info FILE`: what a .bin, depth .png or .npy holds.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <memory>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"

namespace {

struct Options {
  std::string file, depth_format;
};

const char* kRawNames[37] = {"empty", "ceiling", "floor", "wall", "window", "door", "chair", "bed", "sofa", "table",
                             "side_table", "bookshelf", "kitchen_cabinet", "closets", "lamp", "car", "computer",
                             "desk", "music", "gym", "household_appliance", "kitchen_appliance", "pillow", "pets",
                             "plants", "pool", "recreation", "night_stand", "bathtub", "shower", "table_and_chair",
                             "toilet", "trash_can", "tvs", "sink", "mirror", "dont_care"};

bool ends_with(const std::string& s, const char* suffix) {
  const size_t n = std::strlen(suffix);
  return s.size() >= n && s.compare(s.size() - n, n, suffix) == 0;
}

void info_bin(const std::string& path) {
  const auto rle = ssc::read_scene_bin_rle(path);
  const ssc::SceneBin s = ssc::read_scene_bin(path);
  std::printf("%s: SSCNet ground truth, 240x144x240 voxels (x, y, z), %zu RLE pairs\n", path.c_str(), rle.size());
  std::printf("voxel origin: %.6g %.6g %.6g\n", double(s.origin[0]), double(s.origin[1]), double(s.origin[2]));
  std::printf("camera pose:\n");
  for (int r = 0; r < 4; ++r)
    std::printf("  %10.6f %10.6f %10.6f %10.6f\n", double(s.pose[size_t(r * 4)]), double(s.pose[size_t(r * 4 + 1)]),
                double(s.pose[size_t(r * 4 + 2)]), double(s.pose[size_t(r * 4 + 3)]));
  std::array<int64_t, 256> hist{};
  for (uint8_t v : s.labels.data) ++hist[v];
  std::printf("raw label histogram (id name voxels):\n");
  for (int v = 0; v < 256; ++v)
    if (hist[size_t(v)])
      std::printf("  %3d %-20s %lld\n", v, v < 37 ? kRawNames[v] : v == 255 ? "outside_room" : "?",
                  static_cast<long long>(hist[size_t(v)]));
  std::array<int64_t, 256> h12{};
  for (int v = 0; v < 256; ++v) h12[ssc::map36to12(uint8_t(v))] += hist[size_t(v)];
  const auto& t = ssc::Taxonomy::default_taxonomy();
  std::printf("12-class histogram (id name voxels):\n");
  for (int v = 0; v < 256; ++v)
    if (h12[size_t(v)])
      std::printf("  %3d %-20s %lld\n", v, v < 12 ? t.class_names[4][size_t(v)].c_str() : "outside_room",
                  static_cast<long long>(h12[size_t(v)]));
}

void info_depth(const std::string& path, ssc::DepthEncoding enc) {
  const ssc::DepthImage d = ssc::read_depth(path, enc);
  const ssc::DepthStats st = ssc::depth_stats(d);
  std::printf("%s: depth image %dx%d (%s encoding)\n", path.c_str(), d.width, d.height, ssc::depth_encoding_name(enc));
  std::printf("depth range: %.3f .. %.3f m (nonzero pixels %.3f .. %.3f m)\n", st.zero_pixels ? 0.0 : double(st.min_nonzero),
              double(st.max), double(st.min_nonzero), double(st.max));
  std::printf("zero (missing) pixels: %lld of %lld\n", static_cast<long long>(st.zero_pixels),
              static_cast<long long>(d.metres.size()));
}

template <class T>
void numeric_summary(const ssc::NpyArray& a) {
  const int64_t n = a.numel();
  if (n == 0) return;
  const T* p = reinterpret_cast<const T*>(a.bytes.data());
  double lo = INFINITY, hi = -INFINITY, sum = 0;
  int64_t nonfinite = 0;
  for (int64_t i = 0; i < n; ++i) {
    T raw;
    std::memcpy(&raw, p + i, sizeof(T));
    const double v = double(raw);
    if (!std::isfinite(v)) {
      ++nonfinite;
      continue;
    }
    lo = std::min(lo, v);
    hi = std::max(hi, v);
    sum += v;
  }
  std::printf("min %.6g, max %.6g, mean %.6g", lo, hi, n > nonfinite ? sum / double(n - nonfinite) : 0.0);
  if (nonfinite) std::printf(", %lld NaN/inf", static_cast<long long>(nonfinite));
  std::printf("\n");
}

void info_npy(const std::string& path) {
  const ssc::NpyArray a = ssc::read_npy(path);
  std::string shape = "(";
  for (size_t i = 0; i < a.shape.size(); ++i) shape += (i ? ", " : "") + std::to_string(a.shape[i]);
  shape += a.shape.size() == 1 ? ",)" : ")";
  std::printf("%s: .npy %s %s, %lld elements\n", path.c_str(), ssc::dtype_name(a.dtype), shape.c_str(),
              static_cast<long long>(a.numel()));
  if (a.shape.size() == 3) std::printf("as a volume: %lldx%lldx%lld voxels (x, y, z)\n", static_cast<long long>(a.shape[2]),
                                       static_cast<long long>(a.shape[1]), static_cast<long long>(a.shape[0]));
  switch (a.dtype) {
    case ssc::DType::f32: numeric_summary<float>(a); break;
    case ssc::DType::f64: numeric_summary<double>(a); break;
    case ssc::DType::i32: numeric_summary<int32_t>(a); break;
    case ssc::DType::i64: numeric_summary<int64_t>(a); break;
    case ssc::DType::u16: numeric_summary<uint16_t>(a); break;
    case ssc::DType::i16: numeric_summary<int16_t>(a); break;
    case ssc::DType::i8: numeric_summary<int8_t>(a); break;
    case ssc::DType::u8:
    case ssc::DType::boolean: {
      std::array<int64_t, 256> hist{};
      for (uint8_t v : a.bytes) ++hist[v];
      std::printf("value histogram (value count):\n");
      for (int v = 0; v < 256; ++v)
        if (hist[size_t(v)]) std::printf("  %3d %lld\n", v, static_cast<long long>(hist[size_t(v)]));
      break;
    }
    default: break;
  }
}

void run(const Options& o) {
  const std::string head = ssc::read_file(o.file).substr(0, 8);
  const bool png = head.size() == 8 && std::memcmp(head.data(), "\x89PNG\r\n\x1a\n", 8) == 0;
  const bool npy = head.size() >= 6 && std::memcmp(head.data(), "\x93NUMPY", 6) == 0;
  if (png) {
    info_depth(o.file, o.depth_format.empty() ? ssc::DepthEncoding::sscnet_png : ssc::parse_depth_encoding(o.depth_format));
  } else if (npy) {
    info_npy(o.file);
  } else if (ends_with(o.file, ".bin")) {
    info_bin(o.file);
  } else {
    ssc::fail(o.file, "not a PNG or .npy, and not named .bin: cannot tell what it holds");
  }
}

ssc::tools::Command reg("info", "Describe a .bin, depth .png or .npy: dims, origin, pose, histograms, depth range",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("file", o->file, "the file")->required();
                          app.add_option("--depth-format", o->depth_format, "for a PNG: sscnet (default) or mm");
                          return [o] { run(*o); };
                        });

}  // namespace
