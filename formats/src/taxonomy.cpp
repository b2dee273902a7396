// SSCNet's 36 -> 12 class map and the CGS taxonomy 12 -> 6 -> 3 -> 2.
#include "ssc/formats/taxonomy.h"

#include <algorithm>
#include <map>
#include <set>
#include <sstream>

#include "ssc/formats/error.h"

namespace ssc {

namespace {

constexpr uint8_t kMap36to12[37] = {0, 1, 2,  3,  4,  11, 5,  6,  7,  8,  8, 10, 10, 10, 11, 11, 9,  8, 11,
                                    11, 11, 11, 11, 11, 11, 11, 11, 10, 10, 11, 8, 10, 11, 9,  11, 11, 11};

const std::array<uint8_t, 256>& lut36to12() {
  static const std::array<uint8_t, 256> lut = [] {
    std::array<uint8_t, 256> t{};
    t.fill(255);  // ids 37..254 are not SSCNet classes: they become "outside" rather than a wrong class
    for (int i = 0; i < 37; ++i) t[size_t(i)] = kMap36to12[i];
    return t;
  }();
  return lut;
}

const std::array<std::array<uint8_t, 3>, 12> kSscnetPalette = {{{22, 191, 206},
                                                                 {214, 38, 40},
                                                                 {43, 160, 43},
                                                                 {158, 216, 229},
                                                                 {114, 158, 206},
                                                                 {204, 204, 91},
                                                                 {255, 186, 119},
                                                                 {147, 102, 188},
                                                                 {30, 119, 181},
                                                                 {188, 188, 33},
                                                                 {255, 127, 12},
                                                                 {196, 175, 214}}};

// One coarse rank as read from a file: class names and their fine members.
struct RankSpec {
  std::vector<std::string> names;
  std::vector<std::vector<std::string>> members;
  bool seen = false;
};

Taxonomy build(const std::string& where, const std::vector<std::string>& fine, const std::array<RankSpec, 4>& ranks,
               const std::map<std::string, std::array<uint8_t, 3>>& colours) {
  if (fine.size() < 2 || fine.size() > 255)
    fail(where, "the fine rank needs 2..255 classes, has " + std::to_string(fine.size()));
  std::map<std::string, int> fine_id;
  for (size_t i = 0; i < fine.size(); ++i)
    if (!fine_id.emplace(fine[i], int(i)).second) fail(where, "fine class '" + fine[i] + "' is listed twice");
  Taxonomy t;
  t.num_classes[4] = int(fine.size());
  t.class_names[4] = fine;
  for (int r = 0; r < 5; ++r) t.from_fine[size_t(r)].fill(255);
  for (size_t c = 0; c < fine.size(); ++c) t.from_fine[4][c] = uint8_t(c);
  for (int r = 1; r <= 3; ++r) {
    const RankSpec& spec = ranks[size_t(r)];
    if (!spec.seen) fail(where, "rank " + std::to_string(r) + " has no classes");
    const int n = int(spec.names.size());
    if (n < 2 || n > int(fine.size()))
      fail(where, "rank " + std::to_string(r) + " has " + std::to_string(n) + " classes, expected 2.." +
                      std::to_string(fine.size()));
    std::set<std::string> names;
    std::vector<int> parent(fine.size(), -1);
    for (int c = 0; c < n; ++c) {
      if (!names.insert(spec.names[size_t(c)]).second)
        fail(where, "rank " + std::to_string(r) + " lists class '" + spec.names[size_t(c)] + "' twice");
      if (spec.members[size_t(c)].empty())
        fail(where, "rank " + std::to_string(r) + " class '" + spec.names[size_t(c)] + "' has no fine classes");
      for (const std::string& m : spec.members[size_t(c)]) {
        auto it = fine_id.find(m);
        if (it == fine_id.end())
          fail(where, "rank " + std::to_string(r) + " class '" + spec.names[size_t(c)] + "' names unknown fine class '" +
                          m + "'");
        if (parent[size_t(it->second)] != -1)
          fail(where, "not a hierarchy: fine class '" + m + "' has two parents at rank " + std::to_string(r));
        parent[size_t(it->second)] = c;
      }
    }
    for (size_t f = 0; f < fine.size(); ++f)
      if (parent[f] == -1)
        fail(where, "not a hierarchy: fine class '" + fine[f] + "' has no parent at rank " + std::to_string(r));
    if (parent[0] != 0 || spec.members[0].size() != 1)
      fail(where, "not a hierarchy: class 0 of rank " + std::to_string(r) + " must hold exactly the empty class '" +
                      fine[0] + "'");
    t.num_classes[size_t(r)] = n;
    t.class_names[size_t(r)] = spec.names;
    for (size_t f = 0; f < fine.size(); ++f) t.from_fine[size_t(r)][f] = uint8_t(parent[f]);
  }
  // Coarser ranks must be unions of finer ones: fine classes that share a
  // rank-(r+1) class share their rank-r class.
  for (int r = 1; r <= 2; ++r) {
    std::map<int, int> up;  // rank r+1 class -> rank r class
    for (size_t f = 0; f < fine.size(); ++f) {
      const int finer = t.from_fine[size_t(r + 1)][f], coarser = t.from_fine[size_t(r)][f];
      auto [it, fresh] = up.emplace(finer, coarser);
      if (!fresh && it->second != coarser)
        fail(where, "not a hierarchy: rank-" + std::to_string(r + 1) + " class '" +
                        t.class_names[size_t(r + 1)][size_t(finer)] + "' is split between rank-" + std::to_string(r) +
                        " classes '" + t.class_names[size_t(r)][size_t(it->second)] + "' and '" +
                        t.class_names[size_t(r)][size_t(coarser)] + "'");
    }
    if (t.num_classes[size_t(r)] > t.num_classes[size_t(r + 1)])
      fail(where, "not a hierarchy: rank " + std::to_string(r) + " has more classes than rank " + std::to_string(r + 1));
  }
  t.palette.resize(fine.size());
  for (size_t f = 0; f < fine.size(); ++f) {
    auto it = colours.find(fine[f]);
    t.palette[f] = it != colours.end() ? it->second : kSscnetPalette[f % kSscnetPalette.size()];
  }
  for (const auto& [name, rgb] : colours)
    if (!fine_id.count(name)) fail(where, "colour given for unknown fine class '" + name + "'");
  return t;
}

}  // namespace

uint8_t map36to12(uint8_t raw) { return lut36to12()[raw]; }

void map36to12_inplace(LabelVolume& labels) {
  const auto& lut = lut36to12();
  uint8_t* d = labels.data.data();
  const int64_t n = static_cast<int64_t>(labels.data.size());
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) d[i] = lut[d[i]];
}

const Taxonomy& Taxonomy::default_taxonomy() {
  static const Taxonomy t = [] {
    const std::vector<std::string> fine = {"empty", "ceiling", "floor", "wall",      "window",  "chair",
                                           "bed",   "sofa",    "table", "tvs",       "furniture", "objects"};
    std::array<RankSpec, 4> ranks;
    ranks[3] = {{"empty", "layout-horizontal", "layout-vertical", "seating", "furniture", "objects"},
                {{"empty"}, {"ceiling", "floor"}, {"wall", "window"}, {"chair", "sofa"}, {"bed", "table", "furniture"},
                 {"tvs", "objects"}},
                true};
    ranks[2] = {{"empty", "layout", "objects"},
                {{"empty"},
                 {"ceiling", "floor", "wall", "window"},
                 {"chair", "bed", "sofa", "table", "tvs", "furniture", "objects"}},
                true};
    ranks[1] = {{"empty", "occupied"},
                {{"empty"},
                 {"ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furniture", "objects"}},
                true};
    return build("default taxonomy", fine, ranks, {});
  }();
  return t;
}

// File format (docs/formats.md):
//   # comment
//   fine: empty ceiling floor ...            (rank 4, class 0 = empty)
//   rank 3: empty = empty | layout-horizontal = ceiling floor | ...
//   rank 2: ...
//   rank 1: ...
//   colour chair: 204 204 91                 (optional)
Taxonomy Taxonomy::load(const std::string& path) {
  const std::string text = read_file(path);
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  std::vector<std::string> fine;
  bool have_fine = false;
  std::array<RankSpec, 4> ranks;
  std::map<std::string, std::array<uint8_t, 3>> colours;
  auto words = [](const std::string& s) {
    std::istringstream ws(s);
    std::vector<std::string> out;
    std::string w;
    while (ws >> w) out.push_back(w);
    return out;
  };
  while (std::getline(in, line)) {
    ++line_no;
    const std::string at = path + ":" + std::to_string(line_no);
    if (const size_t hash = line.find('#'); hash != std::string::npos) line.erase(hash);
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    const size_t colon = line.find(':');
    if (colon == std::string::npos) fail(at, "expected 'fine:', 'rank N:' or 'colour NAME:'");
    const std::vector<std::string> key = words(line.substr(0, colon));
    const std::string body = line.substr(colon + 1);
    if (key.size() == 1 && key[0] == "fine") {
      if (have_fine) fail(at, "'fine:' given twice");
      fine = words(body);
      have_fine = true;
    } else if (key.size() == 2 && key[0] == "rank") {
      if (key[1] != "1" && key[1] != "2" && key[1] != "3") fail(at, "rank must be 1, 2 or 3 (rank 4 is 'fine:')");
      RankSpec& spec = ranks[size_t(key[1][0] - '0')];
      if (spec.seen) fail(at, "rank " + key[1] + " given twice");
      spec.seen = true;
      std::istringstream groups(body);
      std::string group;
      while (std::getline(groups, group, '|')) {
        const size_t eq = group.find('=');
        if (eq == std::string::npos) fail(at, "expected 'name = fine classes' between '|'");
        const std::vector<std::string> name = words(group.substr(0, eq));
        if (name.size() != 1) fail(at, "a class name is one word");
        spec.names.push_back(name[0]);
        spec.members.push_back(words(group.substr(eq + 1)));
      }
    } else if (key.size() == 2 && (key[0] == "colour" || key[0] == "color")) {
      const std::vector<std::string> v = words(body);
      if (v.size() != 3) fail(at, "a colour is three numbers 0..255");
      std::array<uint8_t, 3> rgb{};
      for (int i = 0; i < 3; ++i) {
        char* end = nullptr;
        const long c = std::strtol(v[size_t(i)].c_str(), &end, 10);
        if (*end != '\0' || c < 0 || c > 255) fail(at, "a colour is three numbers 0..255");
        rgb[size_t(i)] = uint8_t(c);
      }
      colours[key[1]] = rgb;
    } else {
      fail(at, "expected 'fine:', 'rank N:' or 'colour NAME:'");
    }
  }
  if (!have_fine) fail(path, "no 'fine:' line");
  return build(path, fine, ranks, colours);
}

void Taxonomy::cast_inplace(LabelVolume& labels, int rank) const {
  if (rank < 1 || rank > 4) throw Error("taxonomy rank must be 1..4, got " + std::to_string(rank));
  if (rank == 4) return;
  const auto& lut = from_fine[size_t(rank)];
  uint8_t* d = labels.data.data();
  const int64_t n = static_cast<int64_t>(labels.data.size());
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) d[i] = lut[d[i]];
}

}  // namespace ssc
