// `ssc synth`: scenes, the manifest and the dataset writer (docs/synth.md).
#include "ssc/synth.h"

#include <omp.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <filesystem>
#include <map>

#include "ssc/formats/error.h"
#include "ssc/formats/progress.h"

namespace ssc::synth {

std::string scene_name(int64_t index) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "SYN%05lld_0000", static_cast<long long>(index));
  return buf;
}

Scene generate_scene(uint64_t dataset_seed, int64_t index, Style style) {
  Scene s;
  s.index = index;
  s.name = scene_name(index);
  s.seed = scene_seed(dataset_seed, index);
  s.style = style;
  s.layout = make_layout(s.seed);
  s.bin.pose = camera_pose(s.layout.camera);
  s.bin.origin = volume_origin(s.bin.pose);
  s.bin.labels = voxelise(s.layout, s.bin.origin);
  const Intrinsics intr;
  Render r = render_depth(s.layout, s.bin.pose, intr);
  if (style == Style::nyu) add_kinect_noise(r, intr, s.seed ^ 0x4B494E454354ull);
  s.depth = std::move(r.depth);
  return s;
}

namespace {

const char* raw_class_name(uint8_t id) {
  static const char* kNames[37] = {"empty", "ceiling", "floor", "wall", "window", "door", "chair", "bed", "sofa",
                                   "table", "side_table", "bookshelf", "kitchen_cabinet", "closets_cabinets", "lamp",
                                   "car", "computer", "desk", "music", "gym", "household_appliance",
                                   "kitchen_appliance", "pillow", "pets", "plants", "pool", "recreation",
                                   "night_stand", "bathtub", "shower", "table_and_chair", "toilet", "trash_can",
                                   "tvs", "sink", "mirror", "dont_care"};
  return id <= 36 ? kNames[id] : "unknown";
}

std::string num(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.4f", v);
  // trim trailing zeros for readability
  std::string s = buf;
  while (s.size() > 1 && s.back() == '0') s.pop_back();
  if (!s.empty() && s.back() == '.') s.pop_back();
  if (s == "-0") s = "0";
  return s;
}

}  // namespace

std::string manifest_entry_json(const Scene& s) {
  const Layout& L = s.layout;
  constexpr double kDeg = 57.29577951308232;
  std::string j = "{";
  j += "\"name\": \"" + s.name + "\", \"index\": " + std::to_string(s.index);
  // 64-bit seeds as strings: JSON numbers lose precision past 2^53 in many readers.
  j += ", \"scene_seed\": \"" + std::to_string(s.seed) + "\"";
  j += ", \"style\": \"" + std::string(style_name(s.style)) + "\"";
  j += ", \"room_type\": \"" + L.room_type + "\"";
  j += ", \"room\": {\"shape\": \"" + std::string(L.room.l_shaped() ? "L" : "rectangle") + "\", \"parts\": [";
  for (size_t i = 0; i < L.room.parts.size(); ++i) {
    const Rect& r = L.room.parts[i];
    j += (i ? ", [" : "[") + num(r.x0) + ", " + num(r.y0) + ", " + num(r.x1) + ", " + num(r.y1) + "]";
  }
  j += "], \"height\": " + num(L.room.height) + ", \"wall_thickness\": " + num(L.room.wall_thickness) + "}";
  const Camera& c = L.camera;
  j += ", \"camera\": {\"position\": [" + num(c.x) + ", " + num(c.y) + ", " + num(c.z) + "], \"yaw_deg\": " +
       num(c.yaw * kDeg) + ", \"pitch_deg\": " + num(c.pitch * kDeg) + ", \"roll_deg\": " + num(c.roll * kDeg) + "}";
  j += ", \"vox_origin\": [" + num(s.bin.origin[0]) + ", " + num(s.bin.origin[1]) + ", " + num(s.bin.origin[2]) + "]";
  int windows = 0, doors = 0;
  for (const Opening& o : L.openings) (o.solid.label == 4 ? windows : doors)++;
  j += ", \"windows\": " + std::to_string(windows) + ", \"doors\": " + std::to_string(doors);
  std::map<uint8_t, int> parts;
  for (const Primitive& p : L.objects) parts[p.label]++;
  j += ", \"primitives\": " + std::to_string(L.objects.size()) + ", \"primitives_by_class\": {";
  bool first = true;
  for (auto [label, n] : parts) {
    j += (first ? "\"" : ", \"") + std::string(raw_class_name(label)) + "\": " + std::to_string(n);
    first = false;
  }
  j += "}";
  int64_t valid = 0;
  for (float v : s.depth.metres) valid += v > 0;
  j += ", \"valid_depth_pixels\": " + std::to_string(valid);
  j += "}";
  return j;
}

void write_dataset(const DatasetOptions& opt) {
  namespace fs = std::filesystem;
  const std::string& dir = opt.out_dir;
  if (dir.empty()) throw Error("synth: --out is empty");
  if (opt.count < 1) fail(dir, "--count must be at least 1, got " + std::to_string(opt.count));
  if (opt.count > 99999) fail(dir, "--count " + std::to_string(opt.count) + " is more than the 99999 five-digit names allow");
  if (opt.start < 0 || opt.start + opt.count - 1 > 99999)
    fail(dir, "scene indices " + std::to_string(opt.start) + ".." + std::to_string(opt.start + opt.count - 1) +
                  " do not fit five-digit names (0..99999)");
  if (opt.threads < 0 || opt.threads > 4096) fail(dir, "--threads must be 0 (default) or 1..4096");
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec)) fail(dir, "exists and is not a directory");
  fs::create_directories(dir, ec);
  if (ec) fail(dir, "cannot create the output directory: " + ec.message());
  if (::access(dir.c_str(), W_OK) != 0) fail(dir, std::string("output directory is not writable: ") + std::strerror(errno));

  const int64_t n = opt.count;
  std::vector<std::string> entries(static_cast<size_t>(n));
  std::vector<std::string> errors(static_cast<size_t>(n));
  Progress progress("synth", n, opt.progress);
  const int threads = opt.threads > 0 ? opt.threads : omp_get_max_threads();
  // Scenes are independent and each owns its random stream, so the files do not
  // depend on the thread count or on which thread made which scene.
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
  for (int64_t i = 0; i < n; ++i) {
    try {
      const Scene s = generate_scene(opt.seed, opt.start + i, opt.style);
      const std::string base = dir + "/" + s.name;
      write_scene_bin(base + ".bin", s.bin);
      write_depth(base + ".png", s.depth, DepthEncoding::sscnet_png);
      entries[static_cast<size_t>(i)] = manifest_entry_json(s);
    } catch (const std::exception& e) {
      errors[static_cast<size_t>(i)] = e.what();
    }
    progress.tick();
  }
  progress.finish();
  for (const std::string& e : errors)
    if (!e.empty()) throw Error(e);

  std::string m = "{\n  \"generator\": \"ssc synth\",\n  \"format\": 1,\n";
  m += "  \"seed\": " + std::to_string(opt.seed) + ",\n";
  m += "  \"style\": \"" + std::string(style_name(opt.style)) + "\",\n";
  m += "  \"start\": " + std::to_string(opt.start) + ",\n  \"count\": " + std::to_string(opt.count) + ",\n";
  m += "  \"voxel_size\": 0.02, \"grid\": [240, 144, 240],\n";
  m += "  \"intrinsics\": {\"fx\": 518.8579, \"fy\": 518.8579, \"cx\": 320, \"cy\": 240, \"width\": 640, \"height\": 480},\n";
  m += "  \"scenes\": [\n";
  for (size_t i = 0; i < entries.size(); ++i) m += "    " + entries[i] + (i + 1 < entries.size() ? ",\n" : "\n");
  m += "  ]\n}\n";
  write_file_atomic(dir + "/manifest.json", m);
}

}  // namespace ssc::synth
