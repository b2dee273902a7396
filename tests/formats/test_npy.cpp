#include <doctest/doctest.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "test_support.h"

namespace {

std::vector<uint8_t> npy_with_header(const std::string& dict, size_t data_bytes, int major = 1) {
  std::string h = dict;
  const size_t pre = major == 1 ? 10 : 12;
  while ((pre + h.size() + 1) % 64) h += ' ';
  h += '\n';
  std::vector<uint8_t> b = {0x93, 'N', 'U', 'M', 'P', 'Y', uint8_t(major), 0};
  b.push_back(uint8_t(h.size() & 0xFF));
  b.push_back(uint8_t(h.size() >> 8));
  if (major != 1) {
    b.push_back(0);
    b.push_back(0);
  }
  b.insert(b.end(), h.begin(), h.end());
  b.resize(b.size() + data_bytes, 7);
  return b;
}

void write_bytes(const std::string& path, const std::vector<uint8_t>& b) {
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), std::streamsize(b.size()));
}

std::string error_of(const std::vector<uint8_t>& b) {
  try {
    ssc::parse_npy("x.npy", b.data(), b.size());
  } catch (const ssc::Error& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST_CASE("npy_float32_volume_round_trips_byte_identical") {
  const std::string dir = ssc::test::temp_dir("npy");
  ssc::FloatVolume v({5, 3, 4}, 0.0f);
  for (size_t i = 0; i < v.data.size(); ++i) v.data[i] = float(i) * 0.25f - 3.0f;
  ssc::write_volume(dir + "/a.npy", v);
  const ssc::FloatVolume r = ssc::read_float_volume(dir + "/a.npy", {5, 3, 4});
  CHECK(r.dims == v.dims);
  CHECK(r.data == v.data);
  ssc::write_volume(dir + "/b.npy", r);
  CHECK(ssc::read_file(dir + "/a.npy") == ssc::read_file(dir + "/b.npy"));
  // numpy's layout: (z, y, x) shape and 64-byte aligned data.
  const std::string bytes = ssc::read_file(dir + "/a.npy");
  CHECK(bytes.find("'shape': (4, 3, 5)") != std::string::npos);
  CHECK((bytes.size() - v.data.size() * 4) % 64 == 0);
}

TEST_CASE("npy_reads_uint8_int32_and_versions_2_and_3") {
  for (int major : {1, 2, 3}) {
    auto b = npy_with_header("{'descr': '<i4', 'fortran_order': False, 'shape': (2, 3), }", 24, major);
    const ssc::NpyArray a = ssc::parse_npy("x.npy", b.data(), b.size());
    CHECK(a.dtype == ssc::DType::i32);
    CHECK(a.shape == std::vector<int64_t>{2, 3});
    CHECK(a.bytes.size() == 24);
  }
  auto b = npy_with_header("{'descr': '|u1', 'fortran_order': False, 'shape': (7,), }", 7);
  const ssc::NpyArray a = ssc::parse_npy("x.npy", b.data(), b.size());
  CHECK(a.dtype == ssc::DType::u8);
  CHECK(a.numel() == 7);
  auto s = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (), }", 4);
  CHECK(ssc::parse_npy("x.npy", s.data(), s.size()).numel() == 1);
}

TEST_CASE("npy_rejects_truncated_data_and_trailing_bytes") {
  auto b = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (10,), }", 39);
  CHECK(error_of(b).find("truncated") != std::string::npos);
  b = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (10,), }", 44);
  CHECK(error_of(b).find("past the data") != std::string::npos);
  std::vector<uint8_t> tiny = {0x93, 'N', 'U', 'M'};
  CHECK(error_of(tiny).find("truncated") != std::string::npos);
  b = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (10,), }", 40);
  b.resize(30);  // cut inside the header
  CHECK(error_of(b).find("truncated") != std::string::npos);
}

TEST_CASE("npy_rejects_bad_magic_versions_fortran_order_and_dtypes") {
  auto b = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }", 4);
  auto bad = b;
  bad[1] = 'X';
  CHECK(error_of(bad).find("magic") != std::string::npos);
  bad = b;
  bad[6] = 9;
  CHECK(error_of(bad).find("version 9") != std::string::npos);
  CHECK(error_of(npy_with_header("{'descr': '<f4', 'fortran_order': True, 'shape': (1,), }", 4)).find("fortran") !=
        std::string::npos);
  CHECK(error_of(npy_with_header("{'descr': '>f4', 'fortran_order': False, 'shape': (1,), }", 4)).find("big-endian") !=
        std::string::npos);
  CHECK(error_of(npy_with_header("{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }", 8)).find("dtype") !=
        std::string::npos);
  CHECK(error_of(npy_with_header("{'descr': '<f4', 'shape': (1,), }", 4)).find("lacks") != std::string::npos);
  CHECK(error_of(npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (-1,), }", 4)).find("integer") !=
        std::string::npos);
}

TEST_CASE("npy_rejects_absurd_dims_before_allocating") {
  auto b = npy_with_header(
      "{'descr': '<f4', 'fortran_order': False, 'shape': (4000000000, 4000000000, 4000000000), }", 16);
  CHECK(error_of(b).find("absurdly large") != std::string::npos);
  b = npy_with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999999999,), }", 16);
  CHECK(error_of(b).find("absurdly large") != std::string::npos);
}

TEST_CASE("volume_readers_check_dtype_and_shape") {
  const std::string dir = ssc::test::temp_dir("npyvol");
  ssc::LabelVolume l({6, 4, 6}, 3);
  ssc::write_volume(dir + "/l.npy", l);
  CHECK_THROWS_WITH_AS(ssc::read_float_volume(dir + "/l.npy"), doctest::Contains("dtype is uint8, expected float32"),
                       ssc::Error);
  CHECK_THROWS_WITH_AS(ssc::read_label_volume(dir + "/l.npy", ssc::kGrid60), doctest::Contains("expected (60, 36, 60)"),
                       ssc::Error);
  CHECK(ssc::read_label_volume(dir + "/l.npy", {6, 4, 6}).data == l.data);
  write_bytes(dir + "/flat.npy", npy_with_header("{'descr': '|u1', 'fortran_order': False, 'shape': (12,), }", 12));
  CHECK_THROWS_WITH_AS(ssc::read_label_volume(dir + "/flat.npy"), doctest::Contains("expected a volume"), ssc::Error);
}
