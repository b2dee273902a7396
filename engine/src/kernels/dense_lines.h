// The input lines a dense convolution's output line reads, shared by the
// AVX-512 dense paths (conv_avx512.cpp, conv_avx512_xvec.cpp). Included inside
// each file's anonymous namespace after its #pragma GCC target, like
// rows_gather.h; no standard headers here.
//
// For output rows on one grid line (same oy, oz) the valid (kz, ky) pairs name
// input lines; offsets (kz, ky) outside the grid are skipped (their taps are
// zeros), so each row sums the remaining offsets in increasing k.
struct DenseLine {
  int64_t off;  // input element offset of (iz, iy, x = 0)
  int k0;       // offset index of (kz, ky, kx = 0)
};
constexpr int kMaxDenseKernel = 11;

// The input lines (kz, ky) that output line (oy, oz) reads inside the grid:
// their element offsets at x = 0 and offset indices at kx = 0; returns the count.
inline int valid_lines(const DenseConvGeometry& g, int s, int64_t oy, int64_t oz, int64_t in_stride,
                       DenseLine* lines) {
  const int ks = g.kernel, d = g.dilation, pad = g.padding;
  int n = 0;
  for (int kz = 0; kz < ks; ++kz) {
    const int64_t iz = oz * s - pad + int64_t(kz) * d;
    if (iz < 0 || iz >= g.in_z) continue;
    for (int ky = 0; ky < ks; ++ky) {
      const int64_t iy = oy * s - pad + int64_t(ky) * d;
      if (iy < 0 || iy >= g.in_y) continue;
      lines[n++] = DenseLine{(iz * g.in_y + iy) * g.in_x * in_stride, (kz * ks + ky) * ks};
    }
  }
  return n;
}

// The segment of a dense call that starts at its row o: the output line's
// first x, its valid input lines (in `lines`) and the rows left on that line
// within the call.
struct LineSegment {
  int64_t ox0;
  int nlines;
  int64_t run;
};
inline LineSegment line_segment(const ConvKernelArgs& a, int s, int64_t o, DenseLine* lines) {
  const DenseConvGeometry& g = *a.dense;
  const int64_t lin = g.row0 + o;
  const int64_t ox0 = lin % g.out_x, q = lin / g.out_x, oy = q % g.out_y, oz = q / g.out_y;
  const int64_t left = a.n_out - o, on_line = g.out_x - ox0;
  return LineSegment{ox0, valid_lines(g, s, oy, oz, a.in_stride, lines), left < on_line ? left : on_line};
}
