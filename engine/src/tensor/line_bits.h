// Voxel masks of one bit per voxel, line by line: each (y, z) line of x is
// `words` 64-bit words, bit x % 64 of word x / 64, the bits past x always
// zero. The frustum policy's required masks (graph/required_masks.cpp) and
// the far field's phases (graph/far_field.cpp) are kept this way; the word
// operations here are built for the x86-64 baseline (no popcnt, no pext).
#pragma once
#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc::engine {

inline constexpr uint64_t kAllBits = ~uint64_t(0);
inline constexpr uint64_t kByteOnes = 0x0101010101010101ull;

inline int64_t words_for(int64_t voxels) { return (voxels + 63) / 64; }

// The bits of a line's last word that lie inside a line of n voxels.
inline uint64_t tail_mask(int64_t n) { return n % 64 ? (uint64_t(1) << (n % 64)) - 1 : kAllBits; }

// Bit k = bit 0 of byte k, for 8 bytes that are 0 or 1 (SWAR: no byte loop;
// the product gathers the 8 bits into its top byte).
inline uint64_t gather_byte_bits(uint64_t v) { return (v * 0x0102040810204080ull) >> 56; }

// Bit k set when byte k of the 8 at b is non-zero.
inline uint64_t nonzero_bytes_to_bits(const uint8_t* b) {
  constexpr uint64_t low7 = 0x7F7F7F7F7F7F7F7Full;
  uint64_t v;
  std::memcpy(&v, b, 8);
  return gather_byte_bits((((v & low7) + low7) | v) >> 7 & kByteOnes);  // bit 0 of each byte: byte != 0
}

// n bytes (non-zero = set) as bits, ceil(n / 64) words, bits past n 0.
inline void pack_bytes(const uint8_t* bytes, int64_t n, uint64_t* words) {
  for (int64_t w = 0; 64 * w < n; ++w) {
    const uint8_t* b = bytes + 64 * w;
    const int64_t m = std::min<int64_t>(64, n - 64 * w);
    uint64_t v = 0;
    int64_t k = 0;
    for (; k + 8 <= m; k += 8) v |= nonzero_bytes_to_bits(b + k) << k;
    for (; k < m; ++k) v |= uint64_t(b[k] != 0) << k;
    words[w] = v;
  }
}

// n bits as n bytes of 0 or 1 (8 at a time through a table).
inline void unpack_bits(const uint64_t* words, int64_t n, uint8_t* bytes) {
  struct Spread {  // v[b]: byte i is bit i of b
    uint64_t v[256];
    constexpr Spread() : v() {
      for (int b = 0; b < 256; ++b)
        for (int i = 0; i < 8; ++i) v[b] |= uint64_t((b >> i) & 1) << (8 * i);
    }
  };
  static constexpr Spread kSpread;
  for (int64_t x = 0; x < n; x += 8) {
    const uint64_t b = kSpread.v[(words[x / 64] >> (x % 64)) & 255];
    std::memcpy(bytes + x, &b, size_t(std::min<int64_t>(8, n - x)));
  }
}

// SWAR popcount (std::popcount is a library call per word on the baseline).
inline int64_t popcount(uint64_t v) {
  v -= v >> 1 & 0x5555555555555555ull;
  v = (v & 0x3333333333333333ull) + (v >> 2 & 0x3333333333333333ull);
  v = (v + (v >> 4)) & 0x0F0F0F0F0F0F0F0Full;
  return int64_t((v * 0x0101010101010101ull) >> 56);
}

// Each block of `block` bits (a power of two up to 64, aligned) all set when
// one of it is: fold each block onto its first bit, keep the first bits,
// multiply them back over their blocks.
inline uint64_t whole_blocks(uint64_t x, int64_t block) {
  const uint64_t block_bits = block == 64 ? kAllBits : (uint64_t(1) << block) - 1, block_first = kAllBits / block_bits;
  for (int64_t sh = 1; sh < block; sh <<= 1) x |= x >> sh;
  return (x & block_first) * block_bits;
}

// The first set bit at or after `from` in a row of W words (64 * W if none).
inline int64_t next_set(const uint64_t* row, int64_t W, int64_t from) {
  int64_t w = from >> 6;
  if (w >= W) return 64 * W;
  uint64_t v = row[w] & (kAllBits << (from & 63));
  while (!v && ++w < W) v = row[w];
  return v ? 64 * w + std::countr_zero(v) : 64 * W;
}

// The last set bit before `end` (one is known to be there).
inline int64_t last_set_before(const uint64_t* row, int64_t end) {
  int64_t w = (end - 1) >> 6;
  uint64_t v = row[w] & (kAllBits >> (63 - ((end - 1) & 63)));
  while (!v) v = row[--w];
  return 64 * w + 63 - std::countl_zero(v);
}

// f(begin, end) for each run of set bits in a row of W words, in order.
template <class F>
void for_each_run(const uint64_t* row, int64_t W, F&& f) {
  const int64_t end = 64 * W;
  for (int64_t x = 0; x < end;) {
    int64_t w = x >> 6;
    uint64_t v = row[w] & (kAllBits << (x & 63));
    while (!v && ++w < W) v = row[w];
    if (!v) return;
    const int64_t b = 64 * w + std::countr_zero(v);
    w = b >> 6;
    v = ~row[w] & (kAllBits << (b & 63));
    while (!v && ++w < W) v = ~row[w];
    const int64_t e = v ? 64 * w + std::countr_zero(v) : end;
    f(b, e);
    x = e;
  }
}

// A voxel mask over a grid, line by line as above.
struct LineBits {
  GridDims dims{};
  int64_t words = 0;           // per line
  std::vector<uint64_t> bits;  // dims.y * dims.z * words; the storage stays when the size does

  void reset(GridDims d) {
    dims = d;
    words = words_for(d.x);
    bits.assign(size_t(int64_t(d.y) * d.z * words), 0);
  }
  int64_t lines() const { return int64_t(dims.y) * dims.z; }
  uint64_t* line(int64_t l) { return bits.data() + l * words; }
  const uint64_t* line(int64_t l) const { return bits.data() + l * words; }
  int64_t count() const {
    int64_t n = 0;
    for (uint64_t v : bits) n += popcount(v);
    return n;
  }
  void fill() {
    const uint64_t tail = tail_mask(dims.x);
    for (int64_t l = 0; l < lines(); ++l) {
      uint64_t* w = line(l);
      for (int64_t k = 0; k + 1 < words; ++k) w[k] = kAllBits;
      w[words - 1] = tail;
    }
  }
  void or_with(const LineBits& o) {
    for (size_t i = 0; i < bits.size(); ++i) bits[i] |= o.bits[i];
  }
  // From / to dims.count() bytes in x-fastest order (non-zero = set).
  void from_bytes(GridDims d, const uint8_t* bytes) {
    reset(d);
    for (int64_t l = 0; l < lines(); ++l) pack_bytes(bytes + l * d.x, d.x, line(l));
  }
  void to_bytes(uint8_t* bytes) const {
    for (int64_t l = 0; l < lines(); ++l) unpack_bits(line(l), dims.x, bytes + l * dims.x);
  }
};

}  // namespace ssc::engine
