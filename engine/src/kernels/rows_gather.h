// The offset-collection step of the in-place path for packed 16/32/64-channel
// inputs, shared by conv_avx512.cpp and conv_avx2.cpp (their headers describe
// the path). Each file includes this inside its anonymous namespace after its
// #pragma GCC target, so every ISA gets its own internal instantiation; no
// standard headers here (they must come before the target pragma).
//
// From offset k on, collects up to kBatch offsets for the micro-tile at o0:
// bases[j] is where the micro-kernel broadcasts row t's channel i from
// (bases[j][t*CIN + i]), ws[j] the packed weights at (k, 0). A run of MR
// consecutive input rows is read in place; any other offset is copied into
// the next of kSlots panel slots of MR x CIN floats (zeros for -1 and for
// padding rows); an offset whose rows are all -1 is skipped. With
// `use_runs`, bit k of `runs` says whether offset k is a run (found by the
// caller with vector compares); otherwise it is tested here. Returns the
// count and advances k.
template <int MR, int CIN, int kSlots, int kBatch>
inline __attribute__((always_inline)) int gather_row_offsets(const ConvKernelArgs& a, int64_t o0, int rows, int& k,
                                                             float* panel, bool use_runs, uint64_t runs,
                                                             const float** bases, const float** ws) {
  const int K = a.K;
  const float* const in = a.in;
  const int32_t* const e = a.nbr ? a.nbr + o0 * K : nullptr;
  const bool full = rows == MR;
  int np = 0, slots = 0;
  for (; k < K && np < kBatch && slots < kSlots; ++k) {
    const float* base = nullptr;
    if (!e) {  // identity (K == 1)
      if (full) base = in + o0 * CIN;
    } else {
      const int32_t r0 = e[k];
      bool run;
      if (use_runs) {
        run = (runs >> k) & 1u;
      } else {
        run = full && r0 >= 0;
        for (int t = 1; t < MR && run; ++t) run = e[int64_t(t) * K + k] == r0 + t;
      }
      if (run) base = in + int64_t(r0) * CIN;
    }
    if (!base) {
      float* d = panel + int64_t(slots) * MR * CIN;
      int32_t all_neg = -1;  // stays negative while every row is -1
      for (int t = 0; t < MR; ++t) {
        int64_t r = -1;
        if (t < rows) r = e ? int64_t(e[int64_t(t) * K + k]) : o0 + t;
        all_neg &= int32_t(r);
        if (r >= 0) __builtin_memcpy(d + t * CIN, in + r * CIN, sizeof(float) * CIN);
        else __builtin_memset(d + t * CIN, 0, sizeof(float) * CIN);
      }
      if (all_neg < 0) continue;
      base = d;
      ++slots;
    }
    bases[np] = base;
    ws[np] = a.weights + int64_t(k) * CIN * a.cout;
    ++np;
  }
  return np;
}
