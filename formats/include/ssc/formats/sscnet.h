// SSCNet's dataset files: ground-truth .bin, depth PNG, camera.
// Exactly as ../shared/reference/sscnet-protocol.md sections 1-3 define them.
#pragma once
#include <array>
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

}  // namespace ssc
