// Shared helpers for the convert tests: a small valid model and byte patching.
#pragma once
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "crc32c.h"
#include "ssc/formats/sscm.h"

namespace ssc::test {

// A 12 -> 6 -> 3 -> 2 taxonomy written out by hand, so these tests do not
// depend on Taxonomy::default_taxonomy().
inline Taxonomy small_taxonomy() {
  Taxonomy t;
  t.num_classes = {0, 2, 3, 6, 12};
  for (size_t r = 1; r <= 4; ++r)
    for (int c = 0; c < t.num_classes[r]; ++c) {
      std::string name = "r";  // built by append: GCC 12 warns (-Wrestrict, falsely) on "r" + to_string
      name += std::to_string(r);
      name += 'c';
      name += std::to_string(c);
      t.class_names[r].push_back(name);
    }
  for (size_t r = 0; r < 5; ++r) t.from_fine[r].fill(255);
  for (int c = 0; c < 12; ++c) {
    t.from_fine[4][static_cast<size_t>(c)] = static_cast<uint8_t>(c);
    t.from_fine[3][static_cast<size_t>(c)] = static_cast<uint8_t>(c / 2);
    t.from_fine[2][static_cast<size_t>(c)] = static_cast<uint8_t>(c / 4);
    t.from_fine[1][static_cast<size_t>(c)] = static_cast<uint8_t>(c == 0 ? 0 : 1);
  }
  for (int c = 0; c < 12; ++c) t.palette.push_back({uint8_t(c * 20), uint8_t(255 - c * 20), uint8_t(c * 7)});
  return t;
}

// conv(1->2, k3) -> affine -> conv(2->12, k1), outputs "fine"; deterministic values.
inline SscmModel small_model() {
  SscmModel m;
  m.meta.arch = "tiny-test";
  m.meta.arch_version = 3;
  m.meta.input_grid = {20, 12, 16};
  m.meta.input_voxel_size = 0.04f;
  m.meta.truncation_voxels = 6;
  m.meta.tsdf_variant = TsdfVariant::edgenet;
  m.meta.output_grid = {5, 3, 4};
  m.meta.taxonomy = small_taxonomy();
  m.meta.cgs_ranks = {1, 3};
  m.meta.dataset = "synthetic";
  m.meta.epochs = 7;
  m.meta.seed = 1234567890123ull;
  m.meta.source_checkpoint = "tiny.pt";
  m.meta.source_sha256 = std::string(64, 'a');
  m.meta.writer = "ssc test";
  m.meta.extra = {{"note", "hello"}};

  GraphDef& g = m.graph;
  g.inputs = {"tsdf"};
  GraphNode c1{"conv1", "conv3d", {"tsdf"}, {{"cin", int64_t(1)}, {"cout", int64_t(2)}, {"kernel", int64_t(3)}, {"relu", int64_t(1)}},
               {"conv1.weight", "conv1.bias"}};
  GraphNode a1{"bn1", "affine", {"conv1"}, {{"channels", int64_t(2)}, {"eps", 1e-5}, {"name", std::string("x")},
                                           {"list", std::vector<int64_t>{1, 2}}, {"dl", std::vector<double>{0.5}}},
               {"bn1.scale", "bn1.shift"}};
  GraphNode c2{"fc12", "conv3d", {"bn1"}, {{"cin", int64_t(2)}, {"cout", int64_t(12)}, {"kernel", int64_t(1)}},
               {"fc12.weight", "fc12.bias"}};
  g.nodes = {c1, a1, c2};
  g.outputs = {{"fine", "fc12"}};
  g.params = {{"conv1.weight", {2, 1, 3, 3, 3}}, {"conv1.bias", {2}}, {"bn1.scale", {2}},
              {"bn1.shift", {2}},                {"fc12.weight", {12, 2, 1, 1, 1}}, {"fc12.bias", {12}}};
  uint32_t state = 12345;
  for (const auto& p : g.params) {
    HostTensor t;
    t.shape = p.shape;
    int64_t n = 1;
    for (int64_t d : p.shape) n *= d;
    for (int64_t i = 0; i < n; ++i) {
      state = state * 1664525u + 1013904223u;
      t.values.push_back(static_cast<float>(state >> 8) / float(1 << 24) - 0.5f);
    }
    m.weights[p.name] = t;
  }
  return m;
}

template <class T>
T get_le(const std::vector<uint8_t>& b, size_t off) {
  T v;
  std::memcpy(&v, b.data() + off, sizeof v);
  return v;
}
template <class T>
void put_le(std::vector<uint8_t>& b, size_t off, T v) {
  std::memcpy(b.data() + off, &v, sizeof v);
}

// Recomputes the table, graph and metadata CRCs and then the header CRC, so a
// test can present a deliberately inconsistent but checksummed file.
inline void fix_sscm_checksums(std::vector<uint8_t>& b) {
  const auto table_off = get_le<uint64_t>(b, 24), table_size = get_le<uint64_t>(b, 32);
  const auto graph_off = get_le<uint64_t>(b, 48), graph_size = get_le<uint64_t>(b, 56);
  const auto meta_off = get_le<uint64_t>(b, 64), meta_size = get_le<uint64_t>(b, 72);
  auto crc = [&](size_t field, uint64_t off, uint64_t size) {  // sections past the end keep their CRC
    if (off <= b.size() && size <= b.size() - off) put_le<uint32_t>(b, field, detail::crc32c(b.data() + off, size));
  };
  crc(96, table_off, table_size);
  crc(100, graph_off, graph_size);
  crc(104, meta_off, meta_size);
  put_le<uint32_t>(b, 124, detail::crc32c(b.data(), 124));
}

}  // namespace ssc::test
