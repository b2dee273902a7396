// SSCNet's dataset files: ground-truth .bin, depth PNG, camera.
// Exactly as ../shared/reference/sscnet-protocol.md sections 1-3 define them.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc {

struct Intrinsics {
  float fx = 518.8579f, fy = 518.8579f, cx = 320.0f, cy = 240.0f;
  int width = 640, height = 480;
};

// Camera-to-world, row-major [R t; 0 0 0 1]; world is Z-up, floor at z = 0.
using Pose = std::array<float, 16>;

// A ground-truth .bin: voxel origin (world min corner of voxel (0,0,0)), camera
// pose and 240x144x240 labels (raw 0..36 ids, 255 = outside the room).
struct SceneBin {
  std::array<float, 3> origin{};
  Pose pose{};
  LabelVolume labels;
};

// Reads a .bin; accepts MATLAB's single-run [value, N-1] files. Checks every
// count: a truncated header, an odd tail, runs that overflow or fall short of
// the volume, NaN/inf in origin or pose are ssc::Error naming the file.
SceneBin read_scene_bin(const std::string& path);
// Header only (origin and pose), without decoding the labels.
SceneBin read_scene_bin_header(const std::string& path);
void write_scene_bin(const std::string& path, const SceneBin& scene);

// Depth in metres, row-major height x width; 0 = missing.
struct DepthImage {
  int width = 0, height = 0;
  std::vector<float> metres;
};

enum class DepthEncoding {
  sscnet_png,  // 16-bit PNG, millimetres rotated left by 3 bits (SSCNet, NYU, SUNCG)
  mm_png,      // plain 16-bit millimetre PNG
  npy_metres,  // float32 .npy of shape (H, W) in metres
};

// `expect` (if non-zero) is the size the caller requires, e.g. 640x480.
DepthImage read_depth(const std::string& path, DepthEncoding encoding = DepthEncoding::sscnet_png,
                      int expect_width = 0, int expect_height = 0);
void write_depth(const std::string& path, const DepthImage& depth,
                 DepthEncoding encoding = DepthEncoding::sscnet_png);
// Parses "sscnet", "mm", "npy"; anything else is an ssc::Error.
DepthEncoding parse_depth_encoding(const std::string& name);
const char* depth_encoding_name(DepthEncoding e);
// Guesses the encoding from the file name: ".npy" -> npy_metres, else sscnet_png.
DepthEncoding guess_depth_encoding(const std::string& path);

// Statistics of a depth image (for `ssc info` and tests).
struct DepthStats {
  int64_t zero_pixels = 0;
  float min_nonzero = 0, max = 0;  // metres; 0 when every pixel is zero
};
DepthStats depth_stats(const DepthImage& depth);

// Run-length encoding of a .bin file, exposed for `ssc info` and tests.
struct RlePair {
  uint32_t value = 0, run = 0;
};
// Reads the raw (value, run) pairs after the 76-byte header, checking only the
// framing (header present, whole pairs); read_scene_bin checks the runs.
std::vector<RlePair> read_scene_bin_rle(const std::string& path);

// Camera helpers for users' own cameras. Both accept either a comma/space
// separated list or the name of a text file holding the numbers.
//   intrinsics: "fx,fy,cx,cy" (size from the depth image) or "fx,fy,cx,cy,w,h"
//   pose: 16 numbers (4x4 row-major) or 12 (3x4 row-major, last row 0 0 0 1)
// Non-finite values, a wrong count, fx/fy <= 0 or a pose whose last row is not
// 0 0 0 1 are an ssc::Error naming `what` (e.g. "--pose").
Intrinsics parse_intrinsics(const std::string& what, const std::string& text_or_file);
Pose parse_pose(const std::string& what, const std::string& text_or_file);
std::array<float, 3> parse_origin(const std::string& what, const std::string& text_or_file);
// Throws if any pose entry is NaN/inf or the last row is not 0 0 0 1.
void check_pose(const std::string& what, const Pose& pose);

}  // namespace ssc
