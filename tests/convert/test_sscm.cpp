#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <limits>

#include "crc32c.h"
#include "sscm_test_util.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"
#include "test_support.h"

using namespace ssc;
using ssc::test::fix_sscm_checksums;
using ssc::test::get_le;
using ssc::test::put_le;
using ssc::test::small_model;

namespace {

std::string error_of(const std::string& name, std::vector<uint8_t> bytes) {
  try {
    SscmView::from_bytes(name, std::move(bytes));
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

void check_equal(const SscmModel& a, const SscmModel& b) {
  CHECK(a.meta.arch == b.meta.arch);
  CHECK(a.meta.arch_version == b.meta.arch_version);
  CHECK(a.meta.input_grid == b.meta.input_grid);
  CHECK(a.meta.input_voxel_size == b.meta.input_voxel_size);
  CHECK(a.meta.truncation_voxels == b.meta.truncation_voxels);
  CHECK(a.meta.tsdf_variant == b.meta.tsdf_variant);
  CHECK(a.meta.output_grid == b.meta.output_grid);
  CHECK(a.meta.taxonomy.num_classes == b.meta.taxonomy.num_classes);
  CHECK(a.meta.taxonomy.class_names == b.meta.taxonomy.class_names);
  CHECK(a.meta.taxonomy.from_fine == b.meta.taxonomy.from_fine);
  CHECK(a.meta.taxonomy.palette == b.meta.taxonomy.palette);
  CHECK(a.meta.cgs_ranks == b.meta.cgs_ranks);
  CHECK(a.meta.dataset == b.meta.dataset);
  CHECK(a.meta.epochs == b.meta.epochs);
  CHECK(a.meta.seed == b.meta.seed);
  CHECK(a.meta.source_checkpoint == b.meta.source_checkpoint);
  CHECK(a.meta.source_sha256 == b.meta.source_sha256);
  CHECK(a.meta.writer == b.meta.writer);
  CHECK(a.meta.extra == b.meta.extra);
  CHECK(a.graph.inputs == b.graph.inputs);
  REQUIRE(a.graph.nodes.size() == b.graph.nodes.size());
  for (size_t i = 0; i < a.graph.nodes.size(); ++i) {
    CHECK(a.graph.nodes[i].name == b.graph.nodes[i].name);
    CHECK(a.graph.nodes[i].op == b.graph.nodes[i].op);
    CHECK(a.graph.nodes[i].inputs == b.graph.nodes[i].inputs);
    CHECK(a.graph.nodes[i].attrs == b.graph.nodes[i].attrs);
    CHECK(a.graph.nodes[i].params == b.graph.nodes[i].params);
  }
  CHECK(a.graph.outputs == b.graph.outputs);
  REQUIRE(a.graph.params.size() == b.graph.params.size());
  for (size_t i = 0; i < a.graph.params.size(); ++i) {
    CHECK(a.graph.params[i].name == b.graph.params[i].name);
    CHECK(a.graph.params[i].shape == b.graph.params[i].shape);
  }
  REQUIRE(a.weights.size() == b.weights.size());
  for (const auto& [name, t] : a.weights) {
    REQUIRE(b.weights.count(name) == 1);
    CHECK(b.weights.at(name).shape == t.shape);
    CHECK(b.weights.at(name).values == t.values);
  }
}

// Offset of tensor table entry i (the table follows the 128-byte header).
size_t entry_offset(const std::vector<uint8_t>& b, size_t i) { return get_le<uint64_t>(b, 24) + 96 * i; }

}  // namespace

TEST_CASE("crc32c_matches_the_castagnoli_check_value") {
  CHECK(detail::crc32c("123456789", 9) == 0xE3069283u);
  CHECK(detail::crc32c("", 0) == 0u);
  // Incremental equals one-shot, across the 8-byte fast path.
  const std::string s = "The quick brown fox jumps over the lazy dog, twice over.";
  CHECK(detail::crc32c(s.data() + 13, s.size() - 13, detail::crc32c(s.data(), 13)) == detail::crc32c(s.data(), s.size()));
}

TEST_CASE("sscm_round_trip_preserves_metadata_graph_and_weights") {
  const SscmModel m = small_model();
  const std::string path = ssc::test::temp_dir("sscm") + "/tiny.sscm";
  write_sscm(path, m);
  check_equal(m, read_sscm(path));

  SscmView v = SscmView::open(path);
  CHECK(v.header().version_major == kSscmVersionMajor);
  CHECK(v.header().version_minor == kSscmVersionMinor);
  CHECK(v.tensors().size() == m.graph.params.size());
  int64_t expect_params = 0;
  for (const auto& [n, t] : m.weights) expect_params += static_cast<int64_t>(t.values.size());
  CHECK(v.parameter_count() == expect_params);
  for (const auto& t : v.tensors()) {
    CHECK(t.offset % 64 == 0);
    auto span = v.tensor(t.name);
    CHECK(reinterpret_cast<uintptr_t>(span.data()) % 64 == 0);  // mmap is page aligned
    CHECK(std::equal(span.begin(), span.end(), m.weights.at(t.name).values.begin()));
  }
  CHECK_THROWS_AS(v.tensor("nope.weight"), Error);
}

TEST_CASE("sscm_writer_output_is_deterministic") {
  CHECK(serialize_sscm(small_model()) == serialize_sscm(small_model()));
}

TEST_CASE("sscm_every_single_byte_corruption_is_refused_with_the_file_name") {
  const std::vector<uint8_t> good = serialize_sscm(small_model());
  REQUIRE(error_of("tiny.sscm", good).empty());
  for (size_t i = 0; i < good.size(); ++i) {
    std::vector<uint8_t> bad = good;
    bad[i] ^= static_cast<uint8_t>(1u << (i % 8));
    const std::string e = error_of("tiny.sscm", bad);
    INFO("flipped byte " << i);
    REQUIRE(e.rfind("tiny.sscm: ", 0) == 0);
    REQUIRE(e.find('\n') == std::string::npos);
  }
}

TEST_CASE("sscm_every_truncation_is_refused") {
  const std::vector<uint8_t> good = serialize_sscm(small_model());
  for (size_t len = 0; len < good.size(); ++len) {
    const std::string e = error_of("tiny.sscm", std::vector<uint8_t>(good.begin(), good.begin() + static_cast<long>(len)));
    INFO("length " << len);
    REQUIRE(e.rfind("tiny.sscm: ", 0) == 0);
  }
  CHECK(error_of("tiny.sscm", std::vector<uint8_t>(good.begin(), good.begin() + 200)).find("truncated") != std::string::npos);
  // Trailing garbage is also refused.
  std::vector<uint8_t> longer = good;
  longer.push_back(0);
  CHECK(error_of("tiny.sscm", longer).find("header says the file is") != std::string::npos);
}

TEST_CASE("sscm_unknown_major_version_is_refused_naming_both_versions") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  put_le<uint16_t>(b, 8, 2);
  put_le<uint16_t>(b, 10, 3);
  fix_sscm_checksums(b);
  const std::string e = error_of("tiny.sscm", b);
  CHECK(e.find("version 2.3 is not supported") != std::string::npos);
  CHECK(e.find("reads version 1.x") != std::string::npos);
}

TEST_CASE("sscm_newer_minor_version_is_accepted") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  put_le<uint16_t>(b, 10, kSscmVersionMinor + 1);
  fix_sscm_checksums(b);
  SscmView v = SscmView::from_bytes("tiny.sscm", b);
  CHECK(v.header().version_minor == kSscmVersionMinor + 1);
  check_equal(small_model(), v.to_model());
}

TEST_CASE("sscm_header_crc_mismatch_is_named") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  b[20] ^= 1;  // file_size
  CHECK(error_of("m.sscm", b).find("header checksum mismatch") != std::string::npos);
}

TEST_CASE("sscm_overlapping_tensor_offsets_are_refused") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  // Point tensor 1 (conv1.bias, 8 bytes) at tensor 0's data.
  put_le<uint64_t>(b, entry_offset(b, 1) + 16, get_le<uint64_t>(b, entry_offset(b, 0) + 16));
  put_le<uint32_t>(b, entry_offset(b, 1) + 12, get_le<uint32_t>(b, entry_offset(b, 0) + 12));
  fix_sscm_checksums(b);
  const std::string e = error_of("m.sscm", b);
  CHECK(e.find("overlaps") != std::string::npos);
  CHECK(e.find("conv1") != std::string::npos);
}

TEST_CASE("sscm_misaligned_tensor_offset_is_refused") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  put_le<uint64_t>(b, entry_offset(b, 2) + 16, get_le<uint64_t>(b, entry_offset(b, 2) + 16) + 4);
  fix_sscm_checksums(b);
  const std::string e = error_of("m.sscm", b);
  CHECK(e.find("bn1.scale") != std::string::npos);
  CHECK(e.find("not 64-byte aligned") != std::string::npos);
}

TEST_CASE("sscm_tensor_outside_the_file_is_refused") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  put_le<uint64_t>(b, entry_offset(b, 0) + 16, uint64_t(1) << 62);
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("outside the data section") != std::string::npos);
  b = serialize_sscm(small_model());
  put_le<uint64_t>(b, 32, uint64_t(-1) - 16);  // table_size
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("tensor table") != std::string::npos);
}

TEST_CASE("sscm_duplicate_tensor_names_are_refused") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  // bn1.scale and bn1.shift have equal-length names: point entry 3's name at entry 2's.
  put_le<uint32_t>(b, entry_offset(b, 3), get_le<uint32_t>(b, entry_offset(b, 2)));
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("duplicate tensor name") != std::string::npos);
}

TEST_CASE("sscm_absurd_counts_in_checksummed_sections_are_refused_without_allocating") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  const size_t graph_off = get_le<uint64_t>(b, 48);
  // Byte 0 of a cereal portable archive is its endianness tag; then the input count.
  put_le<uint64_t>(b, graph_off + 1, uint64_t(1) << 60);
  fix_sscm_checksums(b);
  const std::string e = error_of("m.sscm", b);
  CHECK(e.find("graph section") != std::string::npos);
  CHECK(e.find("exceeds the limit") != std::string::npos);

  b = serialize_sscm(small_model());
  const size_t meta_off = get_le<uint64_t>(b, 64);
  put_le<uint64_t>(b, meta_off + 1, 900);  // arch name length 900 > bytes left
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("metadata section") != std::string::npos);
}

TEST_CASE("sscm_rank_and_dims_are_checked") {
  std::vector<uint8_t> b = serialize_sscm(small_model());
  b[entry_offset(b, 1) + 10] = 9;  // rank
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("rank 9 exceeds 8") != std::string::npos);
  b = serialize_sscm(small_model());
  put_le<int64_t>(b, entry_offset(b, 1) + 32, 3);  // conv1.bias dims [3] but 8 bytes
  fix_sscm_checksums(b);
  CHECK(error_of("m.sscm", b).find("byte size 8 does not match") != std::string::npos);
}

TEST_CASE("sscm_non_sscm_empty_and_missing_files_are_refused") {
  CHECK(error_of("e.sscm", {}).find("not an .sscm file") != std::string::npos);
  CHECK(error_of("p.sscm", std::vector<uint8_t>(300, 'P')).find("magic") != std::string::npos);
  const std::string dir = ssc::test::temp_dir("sscm");
  CHECK_THROWS_WITH_AS(SscmView::open(dir + "/missing.sscm"), doctest::Contains("missing.sscm: cannot open"), Error);
  CHECK_THROWS_WITH_AS(SscmView::open(dir), doctest::Contains("not a regular file"), Error);
  std::ofstream(dir + "/empty.sscm").close();
  CHECK_THROWS_WITH_AS(SscmView::open(dir + "/empty.sscm"), doctest::Contains("empty.sscm: not an .sscm file"), Error);
}

TEST_CASE("sscm_writer_refuses_inconsistent_models_and_leaves_no_file") {
  const std::string dir = ssc::test::temp_dir("sscm");
  auto refused = [&](SscmModel m, const char* what) {
    const std::string path = dir + "/bad.sscm";
    CHECK_THROWS_WITH_AS(write_sscm(path, m), doctest::Contains(what), Error);
    CHECK_FALSE(std::filesystem::exists(path));
  };
  SscmModel m = small_model();
  m.weights.erase("fc12.bias");
  refused(m, "'fc12.bias' has no weight");
  m = small_model();
  m.weights["conv1.bias"].shape = {1, 2};
  refused(m, "different shape");
  m = small_model();
  m.weights["bn1.shift"].values[1] = std::numeric_limits<float>::quiet_NaN();
  refused(m, "NaN");
  m = small_model();
  m.weights["extra.weight"] = {{1}, {1.0f}};
  refused(m, "not a param of the graph");
  m = small_model();
  m.graph.nodes[1].inputs = {"fc12"};
  refused(m, "not a graph input or an earlier node");
  m = small_model();
  m.meta.cgs_ranks = {1, 1};
  refused(m, "CGS ranks");
  m = small_model();
  m.meta.input_voxel_size = std::numeric_limits<float>::infinity();
  refused(m, "voxel size");
}
