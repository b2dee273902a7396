// Scene layout for `ssc synth`: the room, its openings, furniture and camera.
// Every draw comes from synth::Rng in a fixed order, so a scene seed fixes the
// scene exactly (docs/synth.md).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>

#include "ssc/formats/error.h"
#include "ssc/synth.h"

namespace ssc::synth {

// ---------------------------------------------------------------- random numbers

uint64_t splitmix64(uint64_t& state) {
  uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

uint64_t scene_seed(uint64_t seed, int64_t index) {
  uint64_t s = seed ^ 0x5353435359ull;  // "SSCSY": keeps seed 0 from being the all-zero state
  splitmix64(s);
  s ^= static_cast<uint64_t>(index) * 0xD1B54A32D192ED03ull;
  return splitmix64(s);
}

Rng::Rng(uint64_t seed) {
  uint64_t s = seed;
  for (auto& w : s_) w = splitmix64(s);
}

uint64_t Rng::next() {
  auto rotl = [](uint64_t x, int k) { return (x << k) | (x >> (64 - k)); };
  const uint64_t result = rotl(s_[1] * 5, 7) * 9;
  const uint64_t t = s_[1] << 17;
  s_[2] ^= s_[0];
  s_[3] ^= s_[1];
  s_[1] ^= s_[2];
  s_[0] ^= s_[3];
  s_[2] ^= t;
  s_[3] = rotl(s_[3], 45);
  return result;
}

double Rng::uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
double Rng::uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
int64_t Rng::range(int64_t lo, int64_t hi) {
  if (hi <= lo) return lo;
  const uint64_t span = static_cast<uint64_t>(hi - lo) + 1;
  return lo + static_cast<int64_t>(next() % span);  // bias < 2^-40 for our spans
}
bool Rng::chance(double p) { return uniform() < p; }
double Rng::normal() {
  const double u1 = 1.0 - uniform();  // (0, 1]
  const double u2 = uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
}

Style parse_style(const std::string& name) {
  if (name == "nyu") return Style::nyu;
  if (name == "nyucad") return Style::nyucad;
  throw Error("synth: unknown style '" + name + "' (expected nyu or nyucad)");
}
const char* style_name(Style style) { return style == Style::nyu ? "nyu" : "nyucad"; }

// ---------------------------------------------------------------- room geometry

bool Room::inside(float x, float y) const {
  for (const Rect& r : parts)
    if (r.contains(x, y)) return true;
  return false;
}

float Room::outside_distance(float x, float y) const {
  float best = 1e30f;
  for (const Rect& r : parts) {
    const float dx = std::max({r.x0 - x, 0.0f, x - r.x1});
    const float dy = std::max({r.y0 - y, 0.0f, y - r.y1});
    best = std::min(best, std::max(dx, dy));
  }
  return best;
}

namespace {

constexpr float kPi = 3.14159265358979f;

// A wall's inner face: from a along e for len, n points into the room.
struct Wall {
  float ax, ay, ex, ey, nx, ny, len;
};

struct Blocker {
  Rect r;
  float zmin;  // an item conflicts only if it rises above zmin (windows: the sill)
};

bool overlaps(const Rect& a, const Rect& b) { return a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1; }

// An item in its own frame: footprint [-w/2, w/2] x [-d/2, d/2], front = +y.
struct Item {
  float w = 0, d = 0, h = 0;
  std::vector<Primitive> parts;
  void box(uint8_t label, float x0, float x1, float y0, float y1, float z0, float z1) {
    Primitive p;
    p.kind = Primitive::box;
    p.label = label;
    p.cx = 0.5f * (x0 + x1);
    p.cy = 0.5f * (y0 + y1);
    p.hx = 0.5f * (x1 - x0);
    p.hy = 0.5f * (y1 - y0);
    p.z0 = z0;
    p.z1 = z1;
    parts.push_back(p);
    h = std::max(h, z1);
  }
  void cyl(uint8_t label, float x, float y, float r, float z0, float z1) {
    Primitive p;
    p.kind = Primitive::cylinder;
    p.label = label;
    p.cx = x;
    p.cy = y;
    p.hx = p.hy = r;
    p.z0 = z0;
    p.z1 = z1;
    parts.push_back(p);
    h = std::max(h, z1);
  }
};

// Raw SSCNet ids (protocol section 5).
enum : uint8_t {
  kCeiling = 1, kFloor = 2, kWall = 3, kWindow = 4, kDoor = 5, kChair = 6, kBed = 7, kSofa = 8, kTable = 9,
  kSideTable = 10, kBookshelf = 11, kKitchenCabinet = 12, kCabinet = 13, kLamp = 14, kComputer = 16, kDesk = 17,
  kHousehold = 20, kKitchenAppliance = 21, kPillow = 22, kPlant = 24, kNightStand = 27, kBathtub = 28,
  kShower = 29, kToilet = 31, kTrashCan = 32, kTv = 33, kSink = 34, kMirror = 35, kDontCare = 36
};

// Small things scattered on a surface [x0,x1]x[y0,y1] at height z.
void clutter(Item& it, Rng& rng, float x0, float x1, float y0, float y1, float z, int n) {
  for (int i = 0; i < n; ++i) {
    const int kind = static_cast<int>(rng.range(0, 5));
    const float s = static_cast<float>(rng.uniform(0.06, 0.16));
    if (x1 - x0 < 2 * s + 0.02f || y1 - y0 < 2 * s + 0.02f) continue;
    const float x = static_cast<float>(rng.uniform(x0 + s, x1 - s));
    const float y = static_cast<float>(rng.uniform(y0 + s, y1 - s));
    switch (kind) {
      case 0:  // a box or a stack of books
      case 1:
        it.box(kDontCare, x - s, x + s, y - s * 0.7f, y + s * 0.7f, z, z + static_cast<float>(rng.uniform(0.04, 0.25)));
        break;
      case 2:  // table lamp: base and shade
        it.cyl(kLamp, x, y, s * 0.5f, z, z + 0.25f);
        it.cyl(kLamp, x, y, s, z + 0.25f, z + 0.42f);
        break;
      case 3:  // potted plant
        it.cyl(kPlant, x, y, s * 0.6f, z, z + 0.12f);
        it.cyl(kPlant, x, y, s, z + 0.12f, z + static_cast<float>(rng.uniform(0.2, 0.45)));
        break;
      case 4:  // bottle / vase / appliance
        it.cyl(kHousehold, x, y, s * 0.4f, z, z + static_cast<float>(rng.uniform(0.1, 0.3)));
        break;
      default:  // a small appliance
        it.box(kHousehold, x - s, x + s, y - s, y + s, z, z + static_cast<float>(rng.uniform(0.1, 0.3)));
        break;
    }
  }
}

// Four legs under a top of w x d at height z (leg side `leg`).
void legs(Item& it, uint8_t label, float w, float d, float z, float leg) {
  const float x = w / 2 - leg / 2, y = d / 2 - leg / 2;
  for (float sx : {-1.0f, 1.0f})
    for (float sy : {-1.0f, 1.0f}) it.box(label, sx * x - leg / 2, sx * x + leg / 2, sy * y - leg / 2, sy * y + leg / 2, 0, z);
}

Item make_chair(Rng& rng) {
  Item it;
  const float s = static_cast<float>(rng.uniform(0.42, 0.52));
  const float seat = static_cast<float>(rng.uniform(0.42, 0.48));
  it.w = it.d = s;
  legs(it, kChair, s, s, seat - 0.04f, 0.04f);
  it.box(kChair, -s / 2, s / 2, -s / 2, s / 2, seat - 0.04f, seat);
  // backrest at the back (-y)
  it.box(kChair, -s / 2, s / 2, -s / 2, -s / 2 + 0.04f, seat, seat + static_cast<float>(rng.uniform(0.35, 0.5)));
  return it;
}

Item make_table(Rng& rng, uint8_t label, float w, float d, float height) {
  Item it;
  it.w = w;
  it.d = d;
  const float top = static_cast<float>(rng.uniform(0.03, 0.05));
  legs(it, label, w, d, height - top, 0.05f);
  it.box(label, -w / 2, w / 2, -d / 2, d / 2, height - top, height);
  return it;
}

Item make_bed(Rng& rng) {
  Item it;
  const bool dbl = rng.chance(0.6);
  it.w = static_cast<float>(dbl ? rng.uniform(1.4, 1.8) : rng.uniform(0.9, 1.1));
  it.d = static_cast<float>(rng.uniform(1.95, 2.15));
  const float frame = static_cast<float>(rng.uniform(0.25, 0.35));
  const float mattress = frame + static_cast<float>(rng.uniform(0.15, 0.25));
  it.box(kBed, -it.w / 2, it.w / 2, -it.d / 2, it.d / 2, 0, frame);
  it.box(kBed, -it.w / 2 + 0.02f, it.w / 2 - 0.02f, -it.d / 2 + 0.06f, it.d / 2 - 0.02f, frame, mattress);
  it.box(kBed, -it.w / 2, it.w / 2, -it.d / 2, -it.d / 2 + 0.06f, 0, static_cast<float>(rng.uniform(0.8, 1.2)));
  const int pillows = dbl ? 2 : 1;
  const float pw = it.w / pillows;
  for (int i = 0; i < pillows; ++i) {
    const float x0 = -it.w / 2 + i * pw + 0.06f, x1 = x0 + pw - 0.12f;
    it.box(kPillow, x0, x1, -it.d / 2 + 0.08f, -it.d / 2 + 0.42f, mattress, mattress + 0.12f);
  }
  return it;
}

Item make_sofa(Rng& rng) {
  Item it;
  it.w = static_cast<float>(rng.uniform(1.5, 2.4));
  it.d = static_cast<float>(rng.uniform(0.85, 0.98));
  const float seat = static_cast<float>(rng.uniform(0.4, 0.46));
  const float back = static_cast<float>(rng.uniform(0.75, 0.9));
  const float arm = static_cast<float>(rng.uniform(0.12, 0.2));
  const float arm_h = static_cast<float>(rng.uniform(0.55, 0.65));
  it.box(kSofa, -it.w / 2 + arm, it.w / 2 - arm, -it.d / 2 + 0.2f, it.d / 2, 0.05f, seat);
  it.box(kSofa, -it.w / 2, it.w / 2, -it.d / 2, -it.d / 2 + 0.2f, 0.05f, back);
  it.box(kSofa, -it.w / 2, -it.w / 2 + arm, -it.d / 2 + 0.2f, it.d / 2, 0.05f, arm_h);
  it.box(kSofa, it.w / 2 - arm, it.w / 2, -it.d / 2 + 0.2f, it.d / 2, 0.05f, arm_h);
  legs(it, kSofa, it.w, it.d, 0.05f, 0.05f);
  const int pillows = static_cast<int>(rng.range(0, 3));
  for (int i = 0; i < pillows; ++i) {
    const float x = static_cast<float>(rng.uniform(-it.w / 2 + arm + 0.25f, it.w / 2 - arm - 0.25f));
    it.box(kPillow, x - 0.2f, x + 0.2f, -it.d / 2 + 0.2f, -it.d / 2 + 0.33f, seat, seat + 0.38f);
  }
  return it;
}

Item make_cabinet(Rng& rng, uint8_t label, float w, float d, float h, int clutter_n) {
  Item it;
  it.w = w;
  it.d = d;
  it.box(label, -w / 2, w / 2, -d / 2, d / 2, 0, h);
  if (clutter_n > 0) clutter(it, rng, -w / 2, w / 2, -d / 2, d / 2, h, clutter_n);
  return it;
}

Item make_bookshelf(Rng& rng) {
  Item it;
  it.w = static_cast<float>(rng.uniform(0.6, 1.2));
  it.d = static_cast<float>(rng.uniform(0.28, 0.38));
  const float h = static_cast<float>(rng.uniform(1.0, 2.1));
  const float t = 0.02f;
  const float w = it.w, d = it.d;
  it.box(kBookshelf, -w / 2, -w / 2 + t, -d / 2, d / 2, 0, h);
  it.box(kBookshelf, w / 2 - t, w / 2, -d / 2, d / 2, 0, h);
  it.box(kBookshelf, -w / 2 + t, w / 2 - t, -d / 2, -d / 2 + t, 0, h);
  const int shelves = std::max(2, static_cast<int>(h / 0.35f));
  const float step = h / shelves;
  for (int s = 0; s <= shelves; ++s) {
    const float z = std::min(h - t, s * step);
    it.box(kBookshelf, -w / 2 + t, w / 2 - t, -d / 2 + t, d / 2, z, z + t);
    if (s == shelves) break;
    // books: a run from the left and maybe one from the right
    float x = -w / 2 + t;
    const float end = x + static_cast<float>(rng.uniform(0.2, 1.0)) * (w - 2 * t);
    while (x + 0.1f < end) {
      const float bw = static_cast<float>(rng.uniform(0.1, 0.3));
      const float bh = std::min(step - t - 0.02f, static_cast<float>(rng.uniform(0.15, 0.3)));
      if (bh > 0.04f) it.box(kDontCare, x, std::min(x + bw, w / 2 - t), -d / 2 + t, d / 2 - 0.03f, z + t, z + t + bh);
      x += bw + 0.01f;
    }
  }
  return it;
}

Item make_desk(Rng& rng) {
  Item it = make_table(rng, kDesk, static_cast<float>(rng.uniform(1.0, 1.6)), static_cast<float>(rng.uniform(0.6, 0.8)),
                       static_cast<float>(rng.uniform(0.72, 0.77)));
  const float top = it.h;
  // monitor (computer) on a stand near the back, keyboard in front
  const float mw = static_cast<float>(rng.uniform(0.45, 0.65));
  const float mx = static_cast<float>(rng.uniform(-it.w / 2 + mw / 2 + 0.05, it.w / 2 - mw / 2 - 0.05));
  it.box(kComputer, mx - 0.1f, mx + 0.1f, -it.d / 2 + 0.08f, -it.d / 2 + 0.22f, top, top + 0.02f);
  it.box(kComputer, mx - 0.03f, mx + 0.03f, -it.d / 2 + 0.1f, -it.d / 2 + 0.14f, top, top + 0.15f);
  it.box(kComputer, mx - mw / 2, mx + mw / 2, -it.d / 2 + 0.14f, -it.d / 2 + 0.18f, top + 0.1f,
         top + 0.1f + mw * 0.62f);
  it.box(kDontCare, mx - 0.22f, mx + 0.22f, it.d / 2 - 0.3f, it.d / 2 - 0.14f, top, top + 0.02f);
  if (rng.chance(0.6)) clutter(it, rng, it.w / 2 - 0.35f, it.w / 2, -it.d / 2, it.d / 2, top, 1);
  // a tower under the desk now and then
  if (rng.chance(0.4)) it.box(kComputer, -it.w / 2 + 0.1f, -it.w / 2 + 0.3f, -it.d / 2 + 0.1f, -it.d / 2 + 0.55f, 0, 0.45f);
  return it;
}

Item make_tv_on_stand(Rng& rng) {
  Item it = make_cabinet(rng, kCabinet, static_cast<float>(rng.uniform(1.0, 1.8)), static_cast<float>(rng.uniform(0.4, 0.5)),
                         static_cast<float>(rng.uniform(0.4, 0.6)), 0);
  const float z = it.h;
  const float tw = std::min(it.w - 0.1f, static_cast<float>(rng.uniform(0.8, 1.3)));
  it.box(kTv, -0.15f, 0.15f, -0.12f, 0.08f, z, z + 0.03f);
  it.box(kTv, -0.04f, 0.04f, -0.08f, -0.02f, z, z + 0.12f);
  it.box(kTv, -tw / 2, tw / 2, -0.12f, -0.06f, z + 0.08f, z + 0.08f + tw * 0.58f);
  if (rng.chance(0.5)) clutter(it, rng, tw / 2, it.w / 2, -it.d / 2, it.d / 2, z, 1);
  return it;
}

Item make_plant(Rng& rng) {
  Item it;
  const float r = static_cast<float>(rng.uniform(0.12, 0.2));
  const float h = static_cast<float>(rng.uniform(0.5, 1.4));
  it.w = it.d = 2 * r + 0.3f;
  it.cyl(kPlant, 0, 0, r, 0, 0.3f);
  it.cyl(kPlant, 0, 0, r + 0.12f, 0.3f, h);
  return it;
}

Item make_floor_lamp(Rng& rng) {
  Item it;
  const float h = static_cast<float>(rng.uniform(1.3, 1.7));
  it.w = it.d = 0.45f;
  it.cyl(kLamp, 0, 0, 0.15f, 0, 0.03f);
  it.cyl(kLamp, 0, 0, 0.02f, 0.03f, h - 0.25f);
  it.cyl(kLamp, 0, 0, 0.2f, h - 0.25f, h);
  return it;
}

Item make_small_floor_thing(Rng& rng) {
  Item it;
  if (rng.chance(0.4)) {
    const float r = static_cast<float>(rng.uniform(0.12, 0.18));
    it.w = it.d = 2 * r;
    it.cyl(kTrashCan, 0, 0, r, 0, static_cast<float>(rng.uniform(0.3, 0.5)));
  } else {
    it.w = static_cast<float>(rng.uniform(0.3, 0.6));
    it.d = static_cast<float>(rng.uniform(0.3, 0.5));
    it.box(kDontCare, -it.w / 2, it.w / 2, -it.d / 2, it.d / 2, 0, static_cast<float>(rng.uniform(0.2, 0.5)));
    if (rng.chance(0.3)) it.box(kDontCare, -it.w / 3, it.w / 3, -it.d / 3, it.d / 3, it.h, it.h + 0.2f);
  }
  return it;
}

Item make_toilet(Rng&) {
  Item it;
  it.w = 0.4f;
  it.d = 0.7f;
  it.box(kToilet, -0.2f, 0.2f, -0.35f, -0.15f, 0, 0.8f);   // tank
  it.box(kToilet, -0.18f, 0.18f, -0.15f, 0.35f, 0, 0.42f);  // bowl
  return it;
}

Item make_vanity(Rng& rng) {
  Item it = make_cabinet(rng, kCabinet, static_cast<float>(rng.uniform(0.6, 1.0)), 0.5f, 0.8f, 0);
  it.box(kSink, -0.22f, 0.22f, -0.18f, 0.18f, 0.8f, 0.88f);
  it.box(kSink, -0.03f, 0.03f, -0.24f, -0.18f, 0.8f, 1.0f);
  return it;
}

Item make_kitchen_run(Rng& rng, float w) {
  Item it;
  it.w = w;
  it.d = 0.6f;
  it.box(kKitchenCabinet, -w / 2, w / 2, -0.3f, 0.3f, 0, 0.9f);
  const float sx = static_cast<float>(rng.uniform(-w / 2 + 0.35, w / 2 - 0.35));
  it.box(kSink, sx - 0.3f, sx + 0.3f, -0.2f, 0.2f, 0.9f, 0.93f);
  it.box(kSink, sx - 0.02f, sx + 0.02f, -0.28f, -0.22f, 0.9f, 1.15f);
  if (rng.chance(0.7)) {  // microwave or kettle
    const float mx = sx > 0 ? -w / 2 + 0.35f : w / 2 - 0.35f;
    it.box(kKitchenAppliance, mx - 0.25f, mx + 0.25f, -0.28f, 0.08f, 0.9f, 1.2f);
  }
  if (rng.chance(0.8)) it.box(kKitchenCabinet, -w / 2, w / 2, -0.3f, 0.05f, 1.45f, 2.1f);  // upper cabinets
  return it;
}

// ---------------------------------------------------------------- placement

class Placer {
 public:
  Placer(Rng& rng, Layout& layout) : rng_(rng), layout_(layout) {}

  std::vector<Wall> walls;
  std::vector<Blocker> blockers;

  // The item's world AABB and primitives for a placement; false if it clashes.
  // Blockers from index `ignore_from` on are not checked (a table's own chairs).
  bool try_put(const Item& it, float cx, float cy, float yaw, float clearance = 0.02f, bool check = true,
               size_t ignore_from = SIZE_MAX) {
    const float c = std::cos(yaw), s = std::sin(yaw);
    const float ex = std::fabs(c) * it.w / 2 + std::fabs(s) * it.d / 2;
    const float ey = std::fabs(s) * it.w / 2 + std::fabs(c) * it.d / 2;
    const Rect r{cx - ex, cy - ey, cx + ex, cy + ey};
    // the whole footprint inside one part of the room
    bool in_part = false;
    for (const Rect& p : layout_.room.parts)
      in_part |= r.x0 >= p.x0 - 1e-4f && r.y0 >= p.y0 - 1e-4f && r.x1 <= p.x1 + 1e-4f && r.y1 <= p.y1 + 1e-4f;
    if (check && !in_part) return false;
    const Rect grown{r.x0 + clearance, r.y0 + clearance, r.x1 - clearance, r.y1 - clearance};
    if (check)
      for (size_t i = 0; i < blockers.size() && i < ignore_from; ++i)
        if (it.h > blockers[i].zmin && overlaps(grown, blockers[i].r)) return false;
    blockers.push_back({r, 0.0f});
    for (Primitive p : it.parts) {
      const float x = p.cx, y = p.cy;
      p.cx = cx + c * x - s * y;
      p.cy = cy + s * x + c * y;
      p.yaw += yaw;
      layout_.objects.push_back(p);
    }
    return true;
  }

  // Back against a wall, front into the room; `at` in [0,1] along the wall or < 0 for random.
  bool against_wall(const Item& it, int tries = 30, const Wall* only = nullptr, float gap = 0.01f) {
    for (int k = 0; k < tries; ++k) {
      const Wall& w = only ? *only : pick_wall();
      if (w.len < it.w + 0.1f) continue;
      const float t = static_cast<float>(rng_.uniform(it.w / 2 + 0.05f, w.len - it.w / 2 - 0.05f));
      const float cx = w.ax + w.ex * t + w.nx * (it.d / 2 + gap);
      const float cy = w.ay + w.ey * t + w.ny * (it.d / 2 + gap);
      const float yaw = std::atan2(-w.nx, w.ny);
      if (try_put(it, cx, cy, yaw)) {
        last_wall_ = w;
        last_t_ = t;
        return true;
      }
    }
    return false;
  }

  // Anywhere inside with a random orientation (multiples of 90 degrees plus jitter).
  bool free_standing(const Item& it, float margin, int tries = 30, float jitter = 0.15f) {
    for (int k = 0; k < tries; ++k) {
      const Rect& p = layout_.room.parts[static_cast<size_t>(rng_.range(0, static_cast<int64_t>(layout_.room.parts.size()) - 1))];
      const float m = std::max(it.w, it.d) / 2 + margin;
      if (p.x1 - p.x0 < 2 * m || p.y1 - p.y0 < 2 * m) continue;
      const float cx = static_cast<float>(rng_.uniform(p.x0 + m, p.x1 - m));
      const float cy = static_cast<float>(rng_.uniform(p.y0 + m, p.y1 - m));
      const float yaw = static_cast<float>(rng_.range(0, 3)) * kPi / 2 + static_cast<float>(rng_.uniform(-jitter, jitter));
      if (try_put(it, cx, cy, yaw)) {
        last_cx_ = cx;
        last_cy_ = cy;
        last_yaw_ = yaw;
        return true;
      }
    }
    return false;
  }

  const Wall& pick_wall() {
    float total = 0;
    for (const Wall& w : walls) total += w.len;
    float r = static_cast<float>(rng_.uniform(0, total));
    for (const Wall& w : walls) {
      if (r < w.len) return w;
      r -= w.len;
    }
    return walls.back();
  }

  Wall last_wall_{};
  float last_t_ = 0, last_cx_ = 0, last_cy_ = 0, last_yaw_ = 0;

 private:
  Rng& rng_;
  Layout& layout_;
};

std::vector<Wall> room_walls(const Room& room) {
  std::vector<Wall> walls;
  auto add = [&](float ax, float ay, float bx, float by, float nx, float ny) {
    const float len = std::hypot(bx - ax, by - ay);
    if (len < 0.05f) return;
    walls.push_back({ax, ay, (bx - ax) / len, (by - ay) / len, nx, ny, len});
  };
  // Walk the boundary of the union on a grid of the parts' coordinates: a unit
  // edge is a wall where one side is inside and the other is not.
  std::vector<float> xs, ys;
  for (const Rect& r : room.parts) {
    xs.insert(xs.end(), {r.x0, r.x1});
    ys.insert(ys.end(), {r.y0, r.y1});
  }
  std::sort(xs.begin(), xs.end());
  xs.erase(std::unique(xs.begin(), xs.end()), xs.end());
  std::sort(ys.begin(), ys.end());
  ys.erase(std::unique(ys.begin(), ys.end()), ys.end());
  auto in = [&](float x, float y) { return room.inside(x, y); };
  const float e = 1e-3f;
  for (size_t j = 0; j < ys.size(); ++j)
    for (size_t i = 0; i + 1 < xs.size(); ++i) {
      const float mx = 0.5f * (xs[i] + xs[i + 1]);
      const bool below = in(mx, ys[j] - e), above = in(mx, ys[j] + e);
      if (below != above) add(xs[i], ys[j], xs[i + 1], ys[j], 0, above ? 1.0f : -1.0f);
    }
  for (size_t i = 0; i < xs.size(); ++i)
    for (size_t j = 0; j + 1 < ys.size(); ++j) {
      const float my = 0.5f * (ys[j] + ys[j + 1]);
      const bool left = in(xs[i] - e, my), right = in(xs[i] + e, my);
      if (left != right) add(xs[i], ys[j], xs[i], ys[j + 1], right ? 1.0f : -1.0f, 0);
    }
  return walls;
}

// A window or door in wall w at distance t (centre), width wd, z range.
Opening make_opening(const Wall& w, float t, float wd, float z0, float z1, float thickness, uint8_t label) {
  Opening o;
  Primitive& p = o.solid;
  p.kind = Primitive::box;
  p.label = label;
  // from 1 cm inside the room to the outer face of the wall
  const float depth = thickness + 0.01f;
  const float off = 0.01f - depth / 2;  // centre offset along the inward normal
  p.cx = w.ax + w.ex * t + w.nx * off;
  p.cy = w.ay + w.ey * t + w.ny * off;
  p.yaw = std::atan2(-w.nx, w.ny);
  p.hx = wd / 2;
  p.hy = depth / 2;
  p.z0 = z0;
  p.z1 = z1;
  return o;
}

}  // namespace

Layout make_layout(uint64_t seed) {
  Rng rng(seed);
  Layout L;
  L.seed = seed;
  static const char* kTypes[] = {"bedroom", "living", "dining", "office", "kitchen", "bathroom"};
  static const double kTypeP[] = {0.26, 0.22, 0.16, 0.16, 0.12, 0.08};
  {
    double r = rng.uniform();
    int k = 0;
    while (k < 5 && r >= kTypeP[k]) r -= kTypeP[k++];
    L.room_type = kTypes[k];
  }
  const bool bathroom = L.room_type == "bathroom";

  // ---- room
  Room& room = L.room;
  const float W = static_cast<float>(bathroom ? rng.uniform(2.0, 3.2) : rng.uniform(3.0, 6.0));
  const float D = static_cast<float>(bathroom ? rng.uniform(2.0, 3.2) : rng.uniform(3.0, 6.0));
  room.height = static_cast<float>(rng.uniform(2.4, 3.0));
  room.wall_thickness = static_cast<float>(rng.uniform(0.04, 0.1));
  if (!bathroom && rng.chance(0.35)) {
    const float wb = W * static_cast<float>(rng.uniform(0.45, 0.75));
    const float da = D * static_cast<float>(rng.uniform(0.45, 0.75));
    // which corner is cut away
    const bool fx = rng.chance(0.5), fy = rng.chance(0.5);
    auto fxr = [&](Rect r) {
      if (fx) r = {W - r.x1, r.y0, W - r.x0, r.y1};
      if (fy) r = {r.x0, D - r.y1, r.x1, D - r.y0};
      return r;
    };
    room.parts = {fxr({0, 0, W, da}), fxr({0, 0, wb, D})};
  } else {
    room.parts = {{0, 0, W, D}};
  }

  Placer placer(rng, L);
  placer.walls = room_walls(room);

  // ---- camera: near a wall of the first part, looking into the room
  {
    const Rect& p = room.parts[0];
    Camera& cam = L.camera;
    const float cx_room = 0.5f * (p.x0 + p.x1), cy_room = 0.5f * (p.y0 + p.y1);
    const int side = static_cast<int>(rng.range(0, 3));
    const float back = static_cast<float>(rng.uniform(0.3, 1.0));
    const float along = static_cast<float>(rng.uniform(0.2, 0.8));
    switch (side) {
      case 0: cam.x = p.x0 + along * (p.x1 - p.x0); cam.y = p.y0 + back; break;
      case 1: cam.x = p.x0 + along * (p.x1 - p.x0); cam.y = p.y1 - back; break;
      case 2: cam.x = p.x0 + back; cam.y = p.y0 + along * (p.y1 - p.y0); break;
      default: cam.x = p.x1 - back; cam.y = p.y0 + along * (p.y1 - p.y0); break;
    }
    cam.z = static_cast<float>(rng.uniform(0.8, 1.8));
    cam.yaw = std::atan2(cy_room - cam.y, cx_room - cam.x) + static_cast<float>(rng.uniform(-0.5, 0.5));
    cam.pitch = static_cast<float>(rng.uniform(0.05, 0.45));
    cam.roll = static_cast<float>(std::clamp(rng.normal() * 0.03, -0.08, 0.08));
    placer.blockers.push_back({{cam.x - 0.45f, cam.y - 0.45f, cam.x + 0.45f, cam.y + 0.45f}, 0.0f});
  }

  // ---- openings: doors first (with a clear zone in front), then windows
  const float th = room.wall_thickness;
  auto place_opening = [&](bool door) {
    for (int k = 0; k < 20; ++k) {
      const Wall& w = placer.pick_wall();
      const float wd = static_cast<float>(door ? rng.uniform(0.75, 0.95) : rng.uniform(0.7, 1.8));
      if (w.len < wd + 0.3f) continue;
      const float t = static_cast<float>(rng.uniform(wd / 2 + 0.15f, w.len - wd / 2 - 0.15f));
      const float z0 = door ? 0.0f : static_cast<float>(rng.uniform(0.7, 1.0));
      const float z1 = door ? std::min(room.height - 0.1f, static_cast<float>(rng.uniform(2.0, 2.15)))
                            : std::min(room.height - 0.2f, z0 + static_cast<float>(rng.uniform(0.9, 1.5)));
      // Its zone in front: doors keep 0.9 m clear; windows block only what rises above the sill.
      const float depth = door ? 0.9f : 0.35f;
      const float ax = w.ax + w.ex * (t - wd / 2), ay = w.ay + w.ey * (t - wd / 2);
      const float bx = w.ax + w.ex * (t + wd / 2) + w.nx * depth, by = w.ay + w.ey * (t + wd / 2) + w.ny * depth;
      const Rect zone{std::min(ax, bx), std::min(ay, by), std::max(ax, bx), std::max(ay, by)};
      bool clash = false;
      for (const Opening& o : L.openings) {
        const float ox = o.solid.cx, oy = o.solid.cy;
        const float reach = o.solid.hx + wd / 2 + 0.2f;
        if (std::fabs(ox - (w.ax + w.ex * t)) < reach && std::fabs(oy - (w.ay + w.ey * t)) < reach) clash = true;
      }
      if (clash) continue;
      L.openings.push_back(make_opening(w, t, wd, z0, z1, th, door ? kDoor : kWindow));
      placer.blockers.push_back({zone, door ? 0.0f : z0});
      return;
    }
  };
  const int doors = bathroom ? 1 : static_cast<int>(rng.range(1, 2));
  for (int i = 0; i < doors; ++i) place_opening(true);
  const int windows = static_cast<int>(rng.range(bathroom ? 0 : 0, bathroom ? 1 : 2));
  for (int i = 0; i < windows; ++i) place_opening(false);

  // ---- furniture by room type
  auto chairs_around = [&](float tw, float td, size_t table_blocker) {
    // chairs facing the last free-standing table, on its long sides (and ends if big)
    const float c = std::cos(placer.last_yaw_), s = std::sin(placer.last_yaw_);
    const float tx = placer.last_cx_, ty = placer.last_cy_;
    const int per_side = std::max(1, static_cast<int>(tw / 0.6f));
    for (int side = -1; side <= 1; side += 2)
      for (int i = 0; i < per_side; ++i) {
        if (!rng.chance(0.8)) continue;
        Item ch = make_chair(rng);
        const float lx = -tw / 2 + (i + 0.5f) * tw / per_side;
        const float ly = side * (td / 2 + ch.d / 2 - 0.08f);
        const float wx = tx + c * lx - s * ly, wy = ty + s * lx + c * ly;
        // a chair's front (+y) faces the table: its back is away from it
        const float yaw = placer.last_yaw_ + (side > 0 ? kPi : 0.0f) + static_cast<float>(rng.uniform(-0.2, 0.2));
        placer.try_put(ch, wx, wy, yaw, 0.02f, true, table_blocker);
      }
    if (tw > 1.3f)
      for (int side = -1; side <= 1; side += 2) {
        if (!rng.chance(0.4)) continue;
        Item ch = make_chair(rng);
        const float lx = side * (tw / 2 + ch.d / 2 - 0.08f);
        const float wx = tx + c * lx, wy = ty + s * lx;
        const float yaw = placer.last_yaw_ + (side > 0 ? kPi / 2 : -kPi / 2);
        placer.try_put(ch, wx, wy, yaw, 0.02f, true, table_blocker);
      }
  };
  auto dining_set = [&](bool big) {
    const float tw = static_cast<float>(big ? rng.uniform(1.2, 1.9) : rng.uniform(0.7, 1.1));
    const float td = static_cast<float>(big ? rng.uniform(0.8, 1.0) : rng.uniform(0.6, 0.8));
    Item table = make_table(rng, kTable, tw, td, static_cast<float>(rng.uniform(0.72, 0.78)));
    clutter(table, rng, -tw / 2, tw / 2, -td / 2, td / 2, table.h, static_cast<int>(rng.range(0, 4)));
    // chairs need room around the table: reserve it with a margin
    if (placer.free_standing(table, 0.6f)) chairs_around(tw, td, placer.blockers.size() - 1);
  };
  auto desk_set = [&] {
    Item desk = make_desk(rng);
    if (!placer.against_wall(desk)) return;
    const size_t desk_blocker = placer.blockers.size() - 1;
    const Wall& w = placer.last_wall_;
    Item ch = make_chair(rng);
    const float t = placer.last_t_ + static_cast<float>(rng.uniform(-0.15, 0.15));
    const float off = desk.d - 0.1f + ch.d / 2;
    const float yaw = std::atan2(-w.nx, w.ny) + static_cast<float>(rng.uniform(-0.4, 0.4));
    // chair back away from the desk: its front faces the wall
    placer.try_put(ch, w.ax + w.ex * t + w.nx * off, w.ay + w.ey * t + w.ny * off, yaw + kPi, 0.02f, true, desk_blocker);
  };
  auto storage = [&](int n) {
    for (int i = 0; i < n; ++i) {
      const int k = static_cast<int>(rng.range(0, 3));
      if (k == 0) placer.against_wall(make_bookshelf(rng));
      else if (k == 1)
        placer.against_wall(make_cabinet(rng, kCabinet, static_cast<float>(rng.uniform(0.8, 1.6)),
                                         static_cast<float>(rng.uniform(0.55, 0.62)),
                                         static_cast<float>(rng.uniform(1.8, 2.2)), 0));  // wardrobe
      else
        placer.against_wall(make_cabinet(rng, kCabinet, static_cast<float>(rng.uniform(0.5, 1.2)),
                                         static_cast<float>(rng.uniform(0.38, 0.5)),
                                         static_cast<float>(rng.uniform(0.7, 1.1)), static_cast<int>(rng.range(0, 3))));
    }
  };
  auto extras = [&](int n) {
    for (int i = 0; i < n; ++i) {
      const int k = static_cast<int>(rng.range(0, 5));
      if (k == 4) placer.against_wall(make_chair(rng));
      else if (k == 0) placer.against_wall(make_plant(rng));
      else if (k == 1) placer.against_wall(make_floor_lamp(rng));
      else if (k == 2) placer.free_standing(make_small_floor_thing(rng), 0.05f, 10, 0.6f);
      else placer.against_wall(make_small_floor_thing(rng));
    }
  };
  auto wall_thing = [&](uint8_t label, float w, float h, float z0) {
    // a flat thing hung on a wall (mirror, television, picture)
    Item it;
    it.w = w;
    it.d = 0.04f;
    it.box(label, -w / 2, w / 2, -0.02f, 0.02f, z0, z0 + h);
    it.h = z0 + h;
    // only blocks what it overlaps in height: place against a wall ignoring low furniture
    for (int k = 0; k < 20; ++k) {
      const Wall& wl = placer.pick_wall();
      if (wl.len < w + 0.2f) continue;
      const float t = static_cast<float>(rng.uniform(w / 2 + 0.1f, wl.len - w / 2 - 0.1f));
      const float cx = wl.ax + wl.ex * t + wl.nx * 0.02f, cy = wl.ay + wl.ey * t + wl.ny * 0.02f;
      const float yaw = std::atan2(-wl.nx, wl.ny);
      bool clash = false;
      const Rect r{std::min(cx - 0.02f - std::fabs(wl.ex) * w / 2, cx + 0.02f + std::fabs(wl.ex) * w / 2),
                   std::min(cy - 0.02f - std::fabs(wl.ey) * w / 2, cy + 0.02f + std::fabs(wl.ey) * w / 2),
                   std::max(cx - 0.02f - std::fabs(wl.ex) * w / 2, cx + 0.02f + std::fabs(wl.ex) * w / 2),
                   std::max(cy - 0.02f - std::fabs(wl.ey) * w / 2, cy + 0.02f + std::fabs(wl.ey) * w / 2)};
      for (const Blocker& b : placer.blockers)
        if (overlaps(r, b.r)) clash = true;  // keep clear of everything below as well
      if (clash) continue;
      placer.try_put(it, cx, cy, yaw, 0.0f);
      return;
    }
  };

  const std::string& type = L.room_type;
  if (type == "bedroom") {
    Item bed = make_bed(rng);
    if (placer.against_wall(bed)) {
      const Wall w = placer.last_wall_;
      const float t = placer.last_t_;
      for (int side = -1; side <= 1; side += 2) {
        if (!rng.chance(0.7)) continue;
        Item ns = make_cabinet(rng, kNightStand, 0.45f, 0.4f, static_cast<float>(rng.uniform(0.5, 0.62)),
                               0);
        clutter(ns, rng, -0.2f, 0.2f, -0.18f, 0.18f, ns.h, 1);
        const float tt = t + side * (bed.w / 2 + 0.25f);
        if (tt < 0.25f || tt > w.len - 0.25f) continue;
        placer.try_put(ns, w.ax + w.ex * tt + w.nx * 0.21f, w.ay + w.ey * tt + w.ny * 0.21f, std::atan2(-w.nx, w.ny));
      }
    }
    if (rng.chance(0.5)) storage(1);
    if (rng.chance(0.4)) desk_set();
    if (rng.chance(0.3)) placer.against_wall(make_tv_on_stand(rng));
    storage(static_cast<int>(rng.range(0, 1)));
    extras(static_cast<int>(rng.range(1, 3)));
  } else if (type == "living") {
    Item sofa = make_sofa(rng);
    if (placer.against_wall(sofa)) {
      const Wall w = placer.last_wall_;
      const float t = placer.last_t_;
      Item ct = make_table(rng, kSideTable, std::min(sofa.w - 0.3f, static_cast<float>(rng.uniform(0.9, 1.3))),
                           static_cast<float>(rng.uniform(0.5, 0.65)), static_cast<float>(rng.uniform(0.38, 0.46)));
      clutter(ct, rng, -ct.w / 2, ct.w / 2, -ct.d / 2, ct.d / 2, ct.h, static_cast<int>(rng.range(0, 3)));
      const float off = sofa.d + 0.45f + ct.d / 2;
      placer.try_put(ct, w.ax + w.ex * t + w.nx * off, w.ay + w.ey * t + w.ny * off, std::atan2(-w.nx, w.ny));
    }
    if (rng.chance(0.8)) placer.against_wall(make_tv_on_stand(rng));
    if (rng.chance(0.5)) {  // an armchair (a chair) or a second sofa
      if (rng.chance(0.5)) placer.free_standing(make_chair(rng), 0.1f);
      else placer.against_wall(make_sofa(rng));
    }
    if (rng.chance(0.5)) {
      Item st = make_cabinet(rng, kSideTable, 0.45f, 0.45f, static_cast<float>(rng.uniform(0.45, 0.6)), 1);
      placer.against_wall(st);
    }
    if (rng.chance(0.3)) dining_set(false);
    storage(static_cast<int>(rng.range(0, 2)));
    extras(static_cast<int>(rng.range(1, 4)));
  } else if (type == "dining") {
    dining_set(true);
    storage(static_cast<int>(rng.range(1, 2)));
    if (rng.chance(0.3)) placer.against_wall(make_kitchen_run(rng, static_cast<float>(rng.uniform(1.2, 2.4))));
    extras(static_cast<int>(rng.range(1, 3)));
  } else if (type == "office") {
    const int desks = static_cast<int>(rng.range(1, 3));
    for (int i = 0; i < desks; ++i) desk_set();
    storage(static_cast<int>(rng.range(1, 3)));
    if (rng.chance(0.3)) dining_set(false);
    extras(static_cast<int>(rng.range(1, 3)));
  } else if (type == "kitchen") {
    // the longest counter that fits: shorter walls and openings may refuse the first
    for (float w = static_cast<float>(rng.uniform(1.6, 3.2)); w >= 0.9f; w -= 0.5f)
      if (placer.against_wall(make_kitchen_run(rng, w), 15)) break;
    if (rng.chance(0.5)) placer.against_wall(make_kitchen_run(rng, static_cast<float>(rng.uniform(1.2, 2.4))));
    Item fridge;
    fridge.w = static_cast<float>(rng.uniform(0.6, 0.8));
    fridge.d = 0.65f;
    fridge.box(kKitchenAppliance, -fridge.w / 2, fridge.w / 2, -0.325f, 0.325f, 0, static_cast<float>(rng.uniform(1.5, 1.9)));
    placer.against_wall(fridge);
    if (rng.chance(0.6)) dining_set(false);
    extras(static_cast<int>(rng.range(0, 2)));
  } else {  // bathroom
    placer.against_wall(make_toilet(rng));
    Item vanity = make_vanity(rng);
    if (placer.against_wall(vanity)) {
      const Wall w = placer.last_wall_;
      Item mirror;
      mirror.w = vanity.w * 0.9f;
      mirror.d = 0.03f;
      mirror.box(kMirror, -mirror.w / 2, mirror.w / 2, -0.015f, 0.015f, 1.15f, 1.85f);
      const float t = placer.last_t_;
      placer.try_put(mirror, w.ax + w.ex * t + w.nx * 0.025f, w.ay + w.ey * t + w.ny * 0.025f, std::atan2(-w.nx, w.ny),
                     0.0f, false);  // hangs above the vanity
    }
    Item tub;
    const bool shower = rng.chance(0.3);
    tub.w = shower ? 0.9f : static_cast<float>(rng.uniform(1.5, 1.75));
    tub.d = shower ? 0.9f : 0.72f;
    if (shower) {
      tub.box(kShower, -0.45f, 0.45f, -0.45f, 0.45f, 0, 0.08f);
      tub.box(kShower, -0.45f, 0.45f, 0.42f, 0.45f, 0.08f, 2.0f);
    } else {
      tub.box(kBathtub, -tub.w / 2, tub.w / 2, -0.36f, 0.36f, 0, 0.2f);
      tub.box(kBathtub, -tub.w / 2, tub.w / 2, -0.36f, -0.3f, 0.2f, 0.55f);
      tub.box(kBathtub, -tub.w / 2, tub.w / 2, 0.3f, 0.36f, 0.2f, 0.55f);
      tub.box(kBathtub, -tub.w / 2, -tub.w / 2 + 0.06f, -0.3f, 0.3f, 0.2f, 0.55f);
      tub.box(kBathtub, tub.w / 2 - 0.06f, tub.w / 2, -0.3f, 0.3f, 0.2f, 0.55f);
    }
    if (!placer.against_wall(tub, 40) && !shower) {
      // a small bathroom has no wall free for a tub: a shower tray instead
      Item tray;
      tray.w = tray.d = 0.8f;
      tray.box(kShower, -0.4f, 0.4f, -0.4f, 0.4f, 0, 0.08f);
      tray.box(kShower, -0.4f, 0.4f, 0.37f, 0.4f, 0.08f, 2.0f);
      placer.against_wall(tray, 40);
    }
    extras(1);
  }
  // Now and then a wall-mounted television or a picture/mirror.
  if (rng.chance(0.15)) {
    const float w = static_cast<float>(rng.uniform(0.8, 1.3));
    wall_thing(kTv, w, w * 0.58f, static_cast<float>(rng.uniform(1.0, 1.3)));
  }
  if (rng.chance(0.3)) wall_thing(kDontCare, static_cast<float>(rng.uniform(0.4, 1.0)), static_cast<float>(rng.uniform(0.3, 0.7)), 1.3f);
  return L;
}

Pose camera_pose(const Camera& cam) {
  const float cp = std::cos(cam.pitch), sp = std::sin(cam.pitch);
  const float f[3] = {cp * std::cos(cam.yaw), cp * std::sin(cam.yaw), -sp};
  // right = forward x up, down = forward x right (so right x down = forward)
  float r[3] = {f[1], -f[0], 0};
  const float rl = std::hypot(r[0], r[1]);
  r[0] /= rl;
  r[1] /= rl;
  float d[3] = {f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]};
  // roll about the forward axis
  const float cr = std::cos(cam.roll), sr = std::sin(cam.roll);
  float rr[3], dd[3];
  for (int i = 0; i < 3; ++i) {
    rr[i] = cr * r[i] + sr * d[i];
    dd[i] = -sr * r[i] + cr * d[i];
  }
  Pose p{};
  for (int i = 0; i < 3; ++i) {
    p[static_cast<size_t>(i * 4 + 0)] = rr[i];
    p[static_cast<size_t>(i * 4 + 1)] = dd[i];
    p[static_cast<size_t>(i * 4 + 2)] = f[i];
  }
  p[3] = cam.x;
  p[7] = cam.y;
  p[11] = cam.z;
  p[15] = 1;
  return p;
}

std::array<float, 3> volume_origin(const Pose& pose) {
  // forward = third column of R; its horizontal projection, normalised
  const float fx = pose[2], fy = pose[6];
  const float len = std::hypot(fx, fy);
  const float ux = len > 1e-6f ? fx / len : 1.0f, uy = len > 1e-6f ? fy / len : 0.0f;
  const float cx = pose[3] + 3.4f * ux, cy = pose[7] + 3.4f * uy;
  // world X spans grid z (240 cells), world Y grid x (240 cells), both 4.8 m
  return {cx - 2.4f, cy - 2.4f, -0.05f};
}

}  // namespace ssc::synth
