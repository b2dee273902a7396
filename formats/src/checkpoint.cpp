// Checkpoint dispatch, the shared dtype policy and SHA-256.
#include "ssc/formats/checkpoint.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>

#include "checkpoint_common.h"
#include "checkpoint_zip.h"
#include "ssc/formats/error.h"

namespace ssc {
namespace detail {

bool ignorable_integer_tensor(const std::string& name) {
  const std::string suffix = "num_batches_tracked";
  return name.size() >= suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0;
}

std::vector<int64_t> contiguous_strides(const std::vector<int64_t>& shape) {
  std::vector<int64_t> s(shape.size(), 1);
  for (size_t i = shape.size(); i-- > 1;) s[i - 1] = s[i] * shape[i];
  return s;
}

int64_t checked_element_count(const std::string& file, const std::string& name, const std::vector<int64_t>& shape,
                              int64_t max_elems) {
  if (shape.size() > kMaxCheckpointRank)
    fail(file, "tensor '" + name + "' has rank " + std::to_string(shape.size()) + ", over the limit " +
                   std::to_string(kMaxCheckpointRank));
  int64_t n = 1;
  for (int64_t d : shape) {
    if (d < 0) fail(file, "tensor '" + name + "' has a negative dimension " + std::to_string(d));
    if (d != 0 && n > max_elems / d) fail(file, "tensor '" + name + "' is larger than its data");
    n *= d;
  }
  return n;
}

namespace {

float half_to_float(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  uint32_t exp = (h >> 10) & 0x1Fu, mant = h & 0x3FFu, bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal: normalise
      int e = -1;
      do {
        ++e;
        mant <<= 1;
      } while ((mant & 0x400u) == 0);
      bits = sign | static_cast<uint32_t>(127 - 15 - e) << 23 | (mant & 0x3FFu) << 13;
    }
  } else if (exp == 0x1F) {
    bits = sign | 0x7F800000u | mant << 13;
  } else {
    bits = sign | (exp + 127 - 15) << 23 | mant << 13;
  }
  return std::bit_cast<float>(bits);
}

float element(DType t, const uint8_t* p) {
  switch (t) {
    case DType::f32: {
      float v;
      std::memcpy(&v, p, 4);
      return v;
    }
    case DType::f64: {
      double v;
      std::memcpy(&v, p, 8);
      return static_cast<float>(v);
    }
    case DType::f16: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      return half_to_float(v);
    }
    case DType::bf16: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      return std::bit_cast<float>(static_cast<uint32_t>(v) << 16);
    }
    default: return 0.0f;
  }
}

}  // namespace

void add_weight(WeightMap& out, const std::string& file, const std::string& name, DType dtype,
                const std::vector<int64_t>& shape, const uint8_t* base, int64_t offset,
                const std::vector<int64_t>& strides) {
  const bool is_float = dtype == DType::f32 || dtype == DType::f64 || dtype == DType::f16 || dtype == DType::bf16;
  if (!is_float) {
    if (dtype == DType::i64 && ignorable_integer_tensor(name)) return;
    fail(file, "tensor '" + name + "' has dtype " + dtype_name(dtype) +
                   "; only floating-point weights (float32/16, bfloat16, float64) can be converted");
  }
  if (out.count(name)) fail(file, "tensor '" + name + "' appears twice");
  HostTensor t;
  t.shape = shape;
  const int64_t numel = checked_element_count(file, name, shape, std::numeric_limits<int64_t>::max());
  t.values.resize(static_cast<size_t>(numel));
  const size_t esize = dtype_size(dtype);
  const size_t rank = shape.size();
  std::vector<int64_t> idx(rank, 0);
  int64_t src = offset;
  for (int64_t k = 0; k < numel; ++k) {
    const float v = element(dtype, base + static_cast<size_t>(src) * esize);
    t.values[static_cast<size_t>(k)] = v;
    // Advance the odometer (last axis fastest), keeping `src` in step.
    for (size_t a = rank; a-- > 0;) {
      if (++idx[a] < shape[a]) {
        src += strides[a];
        break;
      }
      src -= strides[a] * (shape[a] - 1);
      idx[a] = 0;
    }
  }
  out.emplace(name, std::move(t));
}

}  // namespace detail

const char* checkpoint_format_name(CheckpointFormat f) {
  switch (f) {
    case CheckpointFormat::pytorch: return "pytorch";
    case CheckpointFormat::safetensors: return "safetensors";
    case CheckpointFormat::npz: return "npz";
  }
  return "?";
}

CheckpointFormat detect_checkpoint_format(const std::string& path) {
  const std::string bytes = read_file(path);
  if (detail::looks_like_zip(bytes)) {
    detail::ZipArchive zip(path, bytes);
    bool all_npy = !zip.entries().empty();
    for (const auto& e : zip.entries()) {
      const std::string& n = e.name;
      if (n == "data.pkl" || (n.size() > 9 && n.compare(n.size() - 9, 9, "/data.pkl") == 0))
        return CheckpointFormat::pytorch;
      if (n.size() < 4 || n.compare(n.size() - 4, 4, ".npy") != 0) all_npy = false;
    }
    if (all_npy) return CheckpointFormat::npz;
    fail(path, "is a zip archive but neither a PyTorch checkpoint (no data.pkl) nor an .npz (members other than .npy)");
  }
  // safetensors first: its little-endian header length may well start with 0x80.
  if (bytes.size() >= 9) {
    uint64_t n;
    std::memcpy(&n, bytes.data(), 8);
    if (n > 0 && n <= bytes.size() - 8 && bytes[8] == '{') return CheckpointFormat::safetensors;
  }
  if (!bytes.empty() && static_cast<uint8_t>(bytes[0]) == 0x80) return CheckpointFormat::pytorch;  // legacy pickle: refused there
  fail(path, "is not a recognised checkpoint (expected a PyTorch .pt zip, safetensors or .npz)");
}

WeightMap read_checkpoint(const std::string& path) {
  switch (detect_checkpoint_format(path)) {
    case CheckpointFormat::pytorch: return read_pytorch_checkpoint(path);
    case CheckpointFormat::safetensors: return read_safetensors(path);
    case CheckpointFormat::npz: return read_npz_weights(path);
  }
  fail(path, "unknown checkpoint format");
}

// ------------------------------------------------------------------ SHA-256

std::array<uint8_t, 32> sha256(std::string_view bytes) {
  static constexpr uint32_t k[64] = {
      0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5, 0xd807aa98,
      0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786,
      0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8,
      0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13,
      0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819,
      0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a,
      0x5b9cca4f, 0x682e6ff3, 0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
      0xc67178f2};
  uint32_t h[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  auto block = [&](const uint8_t* p) {
    uint32_t w[64];
    for (int i = 0; i < 16; ++i)
      w[i] = uint32_t(p[4 * i]) << 24 | uint32_t(p[4 * i + 1]) << 16 | uint32_t(p[4 * i + 2]) << 8 | uint32_t(p[4 * i + 3]);
    for (int i = 16; i < 64; ++i) {
      const uint32_t s0 = std::rotr(w[i - 15], 7) ^ std::rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
      const uint32_t s1 = std::rotr(w[i - 2], 17) ^ std::rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
      w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5], g = h[6], hh = h[7];
    for (int i = 0; i < 64; ++i) {
      const uint32_t t1 = hh + (std::rotr(e, 6) ^ std::rotr(e, 11) ^ std::rotr(e, 25)) + ((e & f) ^ (~e & g)) + k[i] + w[i];
      const uint32_t t2 = (std::rotr(a, 2) ^ std::rotr(a, 13) ^ std::rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
      hh = g;
      g = f;
      f = e;
      e = d + t1;
      d = c;
      c = b;
      b = a;
      a = t1 + t2;
    }
    h[0] += a; h[1] += b; h[2] += c; h[3] += d; h[4] += e; h[5] += f; h[6] += g; h[7] += hh;
  };
  const auto* data = reinterpret_cast<const uint8_t*>(bytes.data());
  const size_t n = bytes.size();
  size_t off = 0;
  for (; off + 64 <= n; off += 64) block(data + off);
  uint8_t tail[128] = {};
  const size_t rest = n - off;
  std::memcpy(tail, data + off, rest);
  tail[rest] = 0x80;
  const size_t tail_len = rest + 9 <= 64 ? 64 : 128;
  const uint64_t bits = static_cast<uint64_t>(n) * 8;
  for (int i = 0; i < 8; ++i) tail[tail_len - 1 - static_cast<size_t>(i)] = static_cast<uint8_t>(bits >> (8 * i));
  block(tail);
  if (tail_len == 128) block(tail + 64);
  std::array<uint8_t, 32> out{};
  for (int i = 0; i < 8; ++i)
    for (int j = 0; j < 4; ++j) out[static_cast<size_t>(4 * i + j)] = static_cast<uint8_t>(h[i] >> (24 - 8 * j));
  return out;
}

std::string sha256_hex(std::string_view bytes) {
  static const char* digits = "0123456789abcdef";
  std::string s;
  for (uint8_t b : sha256(bytes)) {
    s += digits[b >> 4];
    s += digits[b & 15];
  }
  return s;
}

}  // namespace ssc
