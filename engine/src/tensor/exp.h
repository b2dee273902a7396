// e^d for d <= 0, in float arithmetic only, so that loops of it vectorise
// (std::exp is a libm call per value). Its error against std::exp is at most
// 2.53e-7 relative (about 4 ulps) on every float in [-85, 0], and under 1e-37
// absolute below (test_refine.cpp checks every float in [-88, 0]): below -87
// it returns e^-87 (1.6e-38) instead of a subnormal or 0. Used where
// d is x - max(x): the softmax op and the refinement's filter (graph/refine.h).
// Built without FMA contraction (a*b + c rounds twice) wherever it is used,
// so that every instruction set gives the same bits. Not under -ffast-math
// (or -fassociative-math): the rounding by 1.5 * 2^23 needs the two
// operations as written.
#pragma once

#include <cstdint>

namespace ssc::engine {

// NaN in, NaN out (it propagates through the polynomial).
inline float exp_nonpositive(float d) {
  d = d < -87.0f ? -87.0f : d;
  const float t = d * 1.44269504f + 12582912.0f;  // 1.5 * 2^23: round to the nearest integer
  const float k = t - 12582912.0f;
  float r = d - k * 0.693145752f;  // ln 2 in two parts (the first times k is exact)
  r = r - k * 1.42860677e-6f;
  float p = 1.0f / 720.0f;  // e^r on |r| <= ln(2) / 2, degree 6
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  uint32_t bits;
  __builtin_memcpy(&bits, &t, 4);
  const uint32_t e = ((bits - 0x4B400000u) + 127u) << 23;  // 2^k, k in [-126, 0]
  float scale;
  __builtin_memcpy(&scale, &e, 4);
  return p * scale;
}

}  // namespace ssc::engine
