// Small helpers shared by the `ssc` subcommands.
#pragma once
#include <cstring>
#include <optional>
#include <span>
#include <sstream>
#include <string>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"

namespace ssc::tools {

// "--ranks 1,2,3" -> {1,2,3}; "none" -> {} (no refinement); "" -> nullopt (the model's own).
inline std::optional<std::vector<int>> parse_ranks(const std::string& s) {
  if (s.empty()) return std::nullopt;
  std::vector<int> r;
  if (s == "none") return r;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    if (tok != "1" && tok != "2" && tok != "3") throw ssc::Error("--ranks: '" + s + "' is not a list of 1, 2, 3 (or none)");
    r.push_back(tok[0] - '0');
  }
  return r;
}

// A float32 .npy array of the given shape holding a copy of `values`.
inline ssc::NpyArray float_array(const std::vector<int64_t>& shape, std::span<const float> values) {
  ssc::NpyArray a;
  a.dtype = ssc::DType::f32;
  a.shape = shape;
  a.bytes.resize(values.size() * sizeof(float));
  if (!values.empty()) std::memcpy(a.bytes.data(), values.data(), a.bytes.size());
  return a;
}

}  // namespace ssc::tools
