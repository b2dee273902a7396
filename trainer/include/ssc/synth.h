// SUNCG-style synthetic indoor scenes in SSCNet's format (docs/synth.md).
//
// A scene is a room (rectangular or L-shaped, walls with thickness, floor and
// ceiling slabs, windows and doors) furnished with solid primitives (yaw-rotated
// boxes and vertical cylinders) labelled with SSCNet's 36 raw class ids. The same
// primitives are meshed for Embree (depth) and voxelised (labels), so depth and
// ground truth agree. Every random number comes from ssc::synth::Rng, a fixed
// generator seeded from (dataset seed, scene index): the bytes depend on neither
// the thread count nor the standard library.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/sscnet.h"

namespace ssc::synth {

// splitmix64 to seed, xoshiro256** to draw; all helpers are defined in code.
class Rng {
 public:
  explicit Rng(uint64_t seed);
  uint64_t next();
  double uniform();                           // [0, 1)
  double uniform(double lo, double hi);       // [lo, hi)
  int64_t range(int64_t lo, int64_t hi);      // integer in [lo, hi]
  bool chance(double p);
  double normal();                            // N(0, 1), Box-Muller

 private:
  uint64_t s_[4];
};
uint64_t splitmix64(uint64_t& state);
// The seed of scene `index` of a dataset with seed `seed`.
uint64_t scene_seed(uint64_t seed, int64_t index);

enum class Style { nyu, nyucad };
Style parse_style(const std::string& name);  // "nyu" | "nyucad", else ssc::Error
const char* style_name(Style style);

// A solid: box = rectangle of half sizes (hx, hy) rotated by yaw about +Z;
// cylinder = vertical disc of radius hx. Spans z0..z1 (metres, floor at 0).
struct Primitive {
  enum Kind : uint8_t { box, cylinder } kind = box;
  uint8_t label = 0;  // raw SSCNet id 1..36
  float cx = 0, cy = 0, yaw = 0, hx = 0, hy = 0, z0 = 0, z1 = 0;
};

// Axis-aligned rectangle in world x, y.
struct Rect {
  float x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  bool contains(float x, float y) const { return x >= x0 && x <= x1 && y >= y0 && y <= y1; }
};

// An opening in a wall (window or door), stored as the solid that fills it.
struct Opening {
  Primitive solid;
};

struct Room {
  std::vector<Rect> parts;  // 1 (rectangular) or 2 (L-shaped) overlapping rectangles
  float height = 2.6f;
  float wall_thickness = 0.08f;
  bool l_shaped() const { return parts.size() > 1; }
  // Inside the footprint (the union of the parts).
  bool inside(float x, float y) const;
  // Chebyshev distance outside the footprint (0 inside).
  float outside_distance(float x, float y) const;
};

struct Camera {
  float x = 0, y = 0, z = 1.2f;      // position, metres
  float yaw = 0, pitch = 0, roll = 0;  // radians; pitch > 0 looks down
};

struct Layout {
  uint64_t seed = 0;
  std::string room_type;  // bedroom, living, dining, office, kitchen, bathroom
  Room room;
  std::vector<Opening> openings;
  std::vector<Primitive> objects;
  Camera camera;
};

// Builds the room, openings, furniture and camera from one seed.
Layout make_layout(uint64_t scene_seed);

// The camera-to-world pose: columns are right, down, forward (y_cam down).
Pose camera_pose(const Camera& camera);
// SSCNet's volume placement: centre 3.4 m ahead of the camera along the
// horizontal projection of the viewing axis, z origin 0.05 m below the floor.
std::array<float, 3> volume_origin(const Pose& pose);

// Ground truth at 240x144x240 (raw ids, 255 outside the room, 0 empty).
LabelVolume voxelise(const Layout& layout, const std::array<float, 3>& origin);

// Clean depth (z_cam, metres) rendered with Embree; also the raw label and the
// cosine between ray and surface normal per pixel, for the noise model.
struct Render {
  DepthImage depth;
  std::vector<uint8_t> label;    // raw id hit, 0 = nothing
  std::vector<float> cos_angle;  // |cos| between view ray and normal
};
Render render_depth(const Layout& layout, const Pose& pose, const Intrinsics& intr = {});

// Kinect-like degradation in place (docs/synth.md): depth-dependent noise,
// disparity quantisation, holes at grazing angles, object edges, glass and dark
// screens, random dropouts, range limits. Deterministic in `seed`.
void add_kinect_noise(Render& render, const Intrinsics& intr, uint64_t seed);

struct Scene {
  std::string name;  // SYN00001_0000
  int64_t index = 0;
  uint64_t seed = 0;  // scene seed
  Style style = Style::nyucad;
  Layout layout;
  SceneBin bin;
  DepthImage depth;
};
std::string scene_name(int64_t index);
Scene generate_scene(uint64_t dataset_seed, int64_t index, Style style);

// One manifest entry (a JSON object) describing the scene and its parameters.
std::string manifest_entry_json(const Scene& scene);

struct DatasetOptions {
  std::string out_dir;
  int64_t count = 0;
  uint64_t seed = 0;
  int64_t start = 1;
  Style style = Style::nyu;
  int threads = 0;  // 0 = OpenMP default
  bool progress = true;
};
// Writes <out>/SYNxxxxx_0000.bin/.png for indices start..start+count-1 and
// <out>/manifest.json. Limits: 1 <= count <= 1,000,000, start >= 0,
// start + count - 1 <= 99,999 (five-digit names).
void write_dataset(const DatasetOptions& options);

}  // namespace ssc::synth
