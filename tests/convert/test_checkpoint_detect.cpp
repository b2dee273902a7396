#include <doctest/doctest.h>

#include <cstring>
#include <string>

#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "test_support.h"

namespace {
// A safetensors file whose JSON header is padded to `header_len` bytes.
std::string safetensors_with_header_length(size_t header_len) {
  std::string json = R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
  REQUIRE(json.size() <= header_len);
  json.append(header_len - json.size(), ' ');
  std::string file(8, '\0');
  const uint64_t n = header_len;
  std::memcpy(file.data(), &n, 8);
  file += json;
  const float values[2] = {1.5f, -2.0f};
  file.append(reinterpret_cast<const char*>(values), sizeof values);
  return file;
}
}  // namespace

TEST_CASE("safetensors_whose_header_length_starts_with_byte_0x80_is_not_taken_for_a_pickle") {
  const std::string path = ssc::test::temp_dir("detect") + "/w.safetensors";
  ssc::write_file_atomic(path, safetensors_with_header_length(0x80));
  CHECK(ssc::detect_checkpoint_format(path) == ssc::CheckpointFormat::safetensors);
  const ssc::WeightMap w = ssc::read_checkpoint(path);
  REQUIRE(w.count("w") == 1);
  CHECK(w.at("w").values == std::vector<float>{1.5f, -2.0f});
}
