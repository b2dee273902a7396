// NumPy .npy arrays (format versions 1.0-3.0, little-endian, C order).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc {

enum class DType : uint8_t { f32, u8, i32, i64, f64, f16, bf16, u16, i16, i8, boolean };
const char* dtype_name(DType t);  // "float32", "uint8", ...
size_t dtype_size(DType t);

struct NpyArray {
  DType dtype = DType::f32;
  std::vector<int64_t> shape;
  std::vector<uint8_t> bytes;  // shape.product() * dtype_size, C order
  int64_t numel() const;
};

// Parses .npy bytes (also used for .npz members); `name` is used in errors.
NpyArray parse_npy(const std::string& name, const uint8_t* data, size_t size);
NpyArray read_npy(const std::string& path);
std::vector<uint8_t> serialize_npy(const NpyArray& a);
void write_npy(const std::string& path, const NpyArray& a);  // atomic

// Volumes as .npy of shape (z, y, x). Readers check dtype and shape; when
// `expect` has a non-zero count the grid must match it.
FloatVolume read_float_volume(const std::string& path, GridDims expect = {});
LabelVolume read_label_volume(const std::string& path, GridDims expect = {});
void write_volume(const std::string& path, const FloatVolume& v);
void write_volume(const std::string& path, const LabelVolume& v);

}  // namespace ssc
