// SSCNet ground-truth .bin files (protocol section 1) and camera parameters.
#include <cmath>
#include <cstring>
#include <filesystem>
#include <sstream>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"

namespace ssc {

namespace {

constexpr size_t kHeaderBytes = 19 * sizeof(float);  // origin[3] + pose[16]

uint32_t load_u32(const char* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);  // the file is little-endian, like every machine ssc runs on
  return v;
}

void parse_header(const std::string& path, const std::string& bytes, SceneBin& out) {
  if (bytes.size() < kHeaderBytes)
    fail(path, "truncated header: " + std::to_string(bytes.size()) + " bytes, a .bin needs at least 76 (origin + pose)");
  std::memcpy(out.origin.data(), bytes.data(), 12);
  std::memcpy(out.pose.data(), bytes.data() + 12, 64);
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(out.origin[i])) fail(path, "voxel origin holds a NaN or infinite value");
  check_pose(path, out.pose);
}

void check_framing(const std::string& path, size_t size) {
  const size_t tail = size - kHeaderBytes;
  if (tail % 4 != 0)
    fail(path, "odd tail: " + std::to_string(tail) + " bytes after the header is not a whole number of uint32 values");
  if (tail % 8 != 0) fail(path, "odd tail: the RLE has an unpaired value (" + std::to_string(tail / 4) + " uint32s)");
  if (tail == 0) fail(path, "no RLE data after the header");
}

std::vector<float> parse_numbers(const std::string& what, const std::string& text_or_file) {
  std::string text = text_or_file;
  std::error_code ec;
  bool from_file = false;
  if (!text.empty() && std::filesystem::is_regular_file(text, ec)) {
    text = read_file(text_or_file);
    from_file = true;
  }
  for (char& c : text)
    if (c == ',' || c == ';' || c == '\n' || c == '\r' || c == '\t' || c == '[' || c == ']') c = ' ';
  std::istringstream in(text);
  std::vector<float> v;
  std::string tok;
  while (in >> tok) {
    char* end = nullptr;
    const float f = std::strtof(tok.c_str(), &end);
    if (end == tok.c_str() || *end != '\0')
      fail(what, std::string(from_file ? "file " + text_or_file + " holds " : "") + "'" + tok + "', not a number");
    if (!std::isfinite(f)) fail(what, "holds a NaN or infinite value");
    v.push_back(f);
    if (v.size() > 64) fail(what, "holds too many numbers");
  }
  return v;
}

}  // namespace

void check_pose(const std::string& what, const Pose& pose) {
  for (float v : pose)
    if (!std::isfinite(v)) fail(what, "camera pose holds a NaN or infinite value");
  if (pose[12] != 0.0f || pose[13] != 0.0f || pose[14] != 0.0f || pose[15] != 1.0f)
    fail(what, "camera pose's last row is not 0 0 0 1");
}

SceneBin read_scene_bin_header(const std::string& path) {
  const std::string bytes = read_file(path);
  SceneBin s;
  parse_header(path, bytes, s);
  check_framing(path, bytes.size());
  return s;
}

std::vector<RlePair> read_scene_bin_rle(const std::string& path) {
  const std::string bytes = read_file(path);
  SceneBin s;
  parse_header(path, bytes, s);
  check_framing(path, bytes.size());
  const size_t n = (bytes.size() - kHeaderBytes) / 8;
  std::vector<RlePair> pairs(n);
  for (size_t i = 0; i < n; ++i) {
    const char* p = bytes.data() + kHeaderBytes + i * 8;
    pairs[i] = {load_u32(p), load_u32(p + 4)};
  }
  return pairs;
}

SceneBin read_scene_bin(const std::string& path) {
  const std::string bytes = read_file(path);
  SceneBin s;
  parse_header(path, bytes, s);
  check_framing(path, bytes.size());
  const size_t npairs = (bytes.size() - kHeaderBytes) / 8;
  const int64_t total = kGrid240.count();
  s.labels = LabelVolume(kGrid240, 0);
  uint8_t* out = s.labels.data.data();
  int64_t filled = 0;
  for (size_t i = 0; i < npairs; ++i) {
    const char* p = bytes.data() + kHeaderBytes + i * 8;
    const uint32_t value = load_u32(p), run = load_u32(p + 4);
    if (value > 36 && value != 255)
      fail(path, "RLE pair " + std::to_string(i) + " has label " + std::to_string(value) +
                     ", expected 0..36 or 255");
    if (int64_t(run) > total - filled)
      fail(path, "RLE runs sum to " + std::to_string(filled + int64_t(run)) + " voxels at pair " + std::to_string(i) +
                     ", past the volume (" + std::to_string(total) + ")");
    std::memset(out + filled, static_cast<int>(value), run);
    filled += run;
  }
  if (filled != total) {
    // SSCNet's MATLAB wrote a volume of one value as [value, N-1].
    if (npairs == 1 && filled == total - 1) {
      out[total - 1] = out[0];
    } else {
      fail(path, "RLE runs sum to " + std::to_string(filled) + " voxels, short of the volume (" +
                     std::to_string(total) + ")");
    }
  }
  return s;
}

void write_scene_bin(const std::string& path, const SceneBin& scene) {
  if (!(scene.labels.dims == kGrid240) || scene.labels.data.size() != size_t(kGrid240.count()))
    fail(path, "a .bin holds a 240x144x240 label volume");
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(scene.origin[i])) fail(path, "voxel origin holds a NaN or infinite value");
  check_pose(path, scene.pose);
  std::string bytes(kHeaderBytes, '\0');
  std::memcpy(bytes.data(), scene.origin.data(), 12);
  std::memcpy(bytes.data() + 12, scene.pose.data(), 64);
  const auto& d = scene.labels.data;
  size_t i = 0;
  while (i < d.size()) {
    size_t j = i + 1;
    while (j < d.size() && d[j] == d[i]) ++j;
    const uint32_t pair[2] = {d[i], static_cast<uint32_t>(j - i)};
    bytes.append(reinterpret_cast<const char*>(pair), 8);
    i = j;
  }
  write_file_atomic(path, bytes);
}

Intrinsics parse_intrinsics(const std::string& what, const std::string& text_or_file) {
  const std::vector<float> v = parse_numbers(what, text_or_file);
  if (v.size() != 4 && v.size() != 6)
    fail(what, "intrinsics need 4 numbers fx,fy,cx,cy (or 6 with width,height), got " + std::to_string(v.size()));
  Intrinsics k;
  k.fx = v[0];
  k.fy = v[1];
  k.cx = v[2];
  k.cy = v[3];
  if (!(k.fx > 0) || !(k.fy > 0)) fail(what, "focal lengths must be positive");
  if (v.size() == 6) {
    if (v[4] != std::floor(v[4]) || v[5] != std::floor(v[5]) || v[4] < 1 || v[5] < 1 || v[4] > 16384 || v[5] > 16384)
      fail(what, "image width and height must be whole numbers in 1..16384");
    k.width = static_cast<int>(v[4]);
    k.height = static_cast<int>(v[5]);
  } else {
    k.width = k.height = 0;  // taken from the depth image
  }
  return k;
}

Pose parse_pose(const std::string& what, const std::string& text_or_file) {
  const std::vector<float> v = parse_numbers(what, text_or_file);
  Pose p{};
  if (v.size() == 16) {
    std::copy(v.begin(), v.end(), p.begin());
  } else if (v.size() == 12) {
    std::copy(v.begin(), v.end(), p.begin());
    p[12] = p[13] = p[14] = 0.0f;
    p[15] = 1.0f;
  } else {
    fail(what, "a pose needs 16 numbers (4x4 row-major) or 12 (3x4), got " + std::to_string(v.size()));
  }
  check_pose(what, p);
  return p;
}

std::array<float, 3> parse_origin(const std::string& what, const std::string& text_or_file) {
  const std::vector<float> v = parse_numbers(what, text_or_file);
  if (v.size() != 3) fail(what, "an origin needs 3 numbers x,y,z, got " + std::to_string(v.size()));
  return {v[0], v[1], v[2]};
}

}  // namespace ssc
