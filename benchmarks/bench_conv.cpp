// bench_conv: throughput of the convolution kernels (conv_kernel contract) on
// the layer shapes that dominate the SSC networks, against this machine's own
// FMA peak, which it measures at start-up (an FMA loop with 16 independent
// accumulators, 1 and 2 threads).
//
//   bench_conv [--isa avx512|avx2|portable|all] [--threads 1,2] [--runs N] [--only NAME] [--csv FILE]
//
// Layers (FLOPs = 2 x MAC of the dense-equivalent convolution, zero padding
// counted as work, as PyTorch would):
//   k3_cN:   3x3x3 submanifold conv, 60x36x60 grid, N -> N channels (N = 16, 32, 64)
//   k3_cN_dense: the same conv described by its geometry (ConvKernelArgs::dense)
//   k3_cN_bf16:  the same in bf16 mode (on CPUs with AVX512_BF16); its fraction
//            of peak is of twice the FMA peak (VDPBF16PS does two FMAs per
//            lane; measured 1.98x the float32 FMA loop on this Zen 5)
//   k1_cN:   1x1x1 conv (identity table), 60x36x60 rows, N -> N channels
//   k1_A_B:  the same, A -> B channels (SSCNet's head: 256->128, 128->128, 128->12)
//   conv1_1: 7x7x7 stride-2 conv, 1 -> 16 channels, 240x144x240 input; timed on
//            an 8-slice slab of its 120x72x120 output (69,120 rows) so that the
//            neighbour table (343 entries a row) stays small
//   conv1_1_fill:  the same slab, its table built per 256-row tile (what the
//            engine does for a map too big to store, as conv1_1's 1.4 GB is)
//   conv1_1_dense: the same slab described by its geometry (no table at all,
//            ConvKernelArgs::dense)
//   conv1_1_full:  the whole 120x72x120 output (1,036,800 rows), geometry
//   conv1_1_dense_runs24: conv1_1_dense called on runs of 24 rows with 24
//            rows skipped after each (half the rows, as long as SSCNet's
//            frustum runs on the NYU frame; FLOPs and rows count the runs)
//   k1_16_32_120, k1_16_32_120_runs24: reduction2_1 (1x1, 16 -> 32) on an
//            8-slice slab of the 120x72x120 grid, geometry; whole lines / runs
//   e_conv1_dense: EdgeNet-D's conv1 (3x3x3, 1 -> 8, stride 1) on an 8-slice
//            slab of the 240x144x240 grid, geometry
// Rows are split over threads statically in 256-row tiles (whole output lines
// of about 256 rows for a geometry), as the engine does;
// each configuration reports the median and the min..max of --runs runs
// (default 20) after 2 warm-up runs.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "kernels/conv_dispatch.h"
#include "kernels/conv_kernel.h"
#include "kernels/cpu_features.h"
#include "ssc/fma_peak.h"
#include "ssc/formats/error.h"

using namespace ssc::engine;

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// Process CPU time: on a shared, loaded machine the wall time includes the
// time slices other processes got; CPU time divided by the thread count is
// what the work itself took. Both are reported.
double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

struct Timing {
  double wall = 0, cpu = 0;  // cpu = process CPU seconds / threads
};

// ---- FMA peak ---------------------------------------------------------------
// Measured by the probe `ssc bench` uses too (ssc/fma_peak.h), best of 5 runs
// of ~0.1 s, by wall time and by CPU time.
struct Peak {
  double wall = 0, cpu = 0;
};
Peak fma_peak(bool wide, int threads) {
  const ssc::FmaPeak p = ssc::measure_fma_peak(threads, wide ? ssc::FmaWidth::avx512 : ssc::FmaWidth::avx2);
  return Peak{p.wall_gflops, p.cpu_gflops};
}

// ---- layers -----------------------------------------------------------------
struct Layer {
  std::string name;
  int cin = 0, cout = 0, K = 1;
  bool use_dense = false, fill_per_tile = false;  // give the geometry / build the table per tile
  bool bf16 = false;                               // pass bf16 weights (bf16 mode)
  bool wino = false;                               // pass Winograd F(2x2x2, 3x3x3) weights (weights_wino)
  int64_t run = 0;  // > 0: calls of `run` rows with `run` rows skipped after each (frustum-like runs)
  DenseConvGeometry dense;
  int64_t n_out = 0, n_in = 0;
  std::vector<int32_t> nbr;  // empty = identity
};

// 3x3x3 submanifold conv on a dense X x Y x Z grid (rows x-fastest).
Layer dense_k3(int X, int Y, int Z, int ch) {
  Layer L;
  L.name = "k3_c" + std::to_string(ch);
  L.cin = L.cout = ch;
  L.K = 27;
  L.n_out = L.n_in = int64_t(X) * Y * Z;
  L.nbr.resize(size_t(L.n_out) * 27);
  int64_t o = 0;
  for (int z = 0; z < Z; ++z)
    for (int y = 0; y < Y; ++y)
      for (int x = 0; x < X; ++x, ++o) {
        int k = 0;
        for (int dz = -1; dz <= 1; ++dz)
          for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx, ++k) {
              const int xx = x + dx, yy = y + dy, zz = z + dz;
              const bool in = xx >= 0 && xx < X && yy >= 0 && yy < Y && zz >= 0 && zz < Z;
              L.nbr[size_t(o) * 27 + size_t(k)] = in ? int32_t((int64_t(zz) * Y + yy) * X + xx) : -1;
            }
      }
  return L;
}

Layer dense_k1(int X, int Y, int Z, int ch) {
  Layer L;
  L.name = "k1_c" + std::to_string(ch);
  L.cin = L.cout = ch;
  L.K = 1;
  L.n_out = L.n_in = int64_t(X) * Y * Z;
  return L;
}

// 7x7x7, stride 2, padding 3, on an X x Y x Z input; output slices oz in [z0, z0 + nz).
Layer conv1_1(int X, int Y, int Z, int z0, int nz) {
  Layer L;
  L.name = "conv1_1";
  L.cin = 1;
  L.cout = 16;
  L.K = 343;
  const int OX = X / 2, OY = Y / 2;
  L.n_in = int64_t(X) * Y * Z;
  L.n_out = int64_t(OX) * OY * nz;
  L.nbr.resize(size_t(L.n_out) * 343);
  int64_t o = 0;
  for (int oz = z0; oz < z0 + nz; ++oz)
    for (int oy = 0; oy < OY; ++oy)
      for (int ox = 0; ox < OX; ++ox, ++o) {
        int k = 0;
        for (int dz = 0; dz < 7; ++dz)
          for (int dy = 0; dy < 7; ++dy)
            for (int dx = 0; dx < 7; ++dx, ++k) {
              const int x = 2 * ox + dx - 3, y = 2 * oy + dy - 3, z = 2 * oz + dz - 3;
              const bool in = x >= 0 && x < X && y >= 0 && y < Y && z >= 0 && z < Z;
              L.nbr[size_t(o) * 343 + size_t(k)] = in ? int32_t((int64_t(z) * Y + y) * X + x) : -1;
            }
      }
  L.dense = DenseConvGeometry{X, Y, Z, OX, OY, Z / 2, 7, 2, 1, 3, int64_t(z0) * OX * OY};
  return L;
}

// A dense layer given by its geometry only (no table).
Layer dense_layer(const std::string& name, int X, int Y, int Z, int kernel, int stride, int pad, int cin, int cout,
                  int z0, int nz, int dilation = 1) {
  Layer L;
  L.name = name;
  L.cin = cin;
  L.cout = cout;
  L.K = kernel * kernel * kernel;
  const int reach = (kernel - 1) * dilation + 1;
  const int OX = (X + 2 * pad - reach) / stride + 1, OY = (Y + 2 * pad - reach) / stride + 1,
            OZ = (Z + 2 * pad - reach) / stride + 1;
  L.n_in = int64_t(X) * Y * Z;
  L.n_out = int64_t(OX) * OY * std::min(nz, OZ - z0);
  L.use_dense = true;
  L.dense = DenseConvGeometry{X, Y, Z, OX, OY, OZ, kernel, stride, dilation, pad, int64_t(z0) * OX * OY};
  return L;
}

struct Buffers {
  std::vector<float> in, w, bias, out, w_wino;
  std::vector<uint32_t> w_bf16;
  std::vector<std::vector<int32_t>> tables;  // per thread, for fill_per_tile
  std::vector<float*> scratch;
  ~Buffers() {
    for (float* p : scratch) std::free(p);
  }
};

constexpr int64_t kTile = 256;  // rows per call, as the engine's kOpTileRows

// Rows computed: all of them, or with L.run the runs only.
int64_t computed_rows(const Layer& L) {
  if (L.run <= 0) return L.n_out;
  const int64_t period = 2 * L.run, whole = L.n_out / period;
  return whole * L.run + std::min(L.run, L.n_out - whole * period);
}

void run_layer(const Layer& L, Buffers& b, ConvKernelFn fn, int threads) {
  // Calls: whole lines (pairs) of about kTile rows, as the engine's dense
  // calls; with L.run, one call per run, the runs 2 * L.run rows apart (a
  // thread's tile holds about kTile rows of runs, as the engine's for_rows).
  const int64_t step = L.run > 0 ? 2 * L.run : L.use_dense ? dense_call_rows(L.dense, kTile, L.wino) : kTile;
  const int64_t call_rows = L.run > 0 ? L.run : step;
  const int64_t per_tile = L.run > 0 ? std::max<int64_t>(1, kTile / L.run) : 1;
  const int64_t calls = (L.n_out + step - 1) / step, tiles = (calls + per_tile - 1) / per_tile;
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int64_t tt = 0; tt < tiles; ++tt)
  for (int64_t t = tt * per_tile; t < std::min(calls, (tt + 1) * per_tile); ++t) {
    const int64_t begin = t * step, end = std::min(L.n_out, begin + call_rows);
    DenseConvGeometry g = L.dense;
    g.row0 += begin;
    int32_t* table = b.tables.empty() ? nullptr : b.tables[size_t(omp_get_thread_num())].data();
    ConvKernelArgs a;
    a.in = b.in.data();
    a.in_stride = L.cin;
    a.cin = L.cin;
    a.K = L.K;
    a.nbr = L.nbr.empty() ? nullptr : L.nbr.data() + begin * L.K;
    if (L.nbr.empty()) a.in = b.in.data() + begin * L.cin;
    a.n_out = end - begin;
    a.weights = b.w.data();
    if (L.bf16) a.weights_bf16 = b.w_bf16.data();
    if (L.wino) a.weights_wino = b.w_wino.data();
    a.bias = b.bias.data();
    a.out = b.out.data() + begin * L.cout;
    a.out_stride = L.cout;
    a.cout = L.cout;
    a.relu = true;
    a.scratch = b.scratch[size_t(omp_get_thread_num())];
    if (L.use_dense) {
      a.in = b.in.data();
      a.nbr = nullptr;
      a.dense = &g;
    } else if (L.fill_per_tile) {
      g.fill_table(g.row0, end - begin, table);
      a.nbr = table;
    }
    fn(a);
  }
}

struct Result {
  double median_s = 0, min_s = 0, max_s = 0, cpu_median_s = 0;
};

double median(std::vector<double> t) {
  std::sort(t.begin(), t.end());
  return t.size() % 2 ? t[t.size() / 2] : 0.5 * (t[t.size() / 2 - 1] + t[t.size() / 2]);
}

Result time_layer(const Layer& L, Buffers& b, ConvKernelFn fn, int threads, int runs) {
  for (int i = 0; i < 2; ++i) run_layer(L, b, fn, threads);
  std::vector<double> t, c;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = Clock::now();
    const double c0 = cpu_seconds();
    run_layer(L, b, fn, threads);
    t.push_back(seconds_since(t0));
    c.push_back((cpu_seconds() - c0) / threads);
  }
  Result r;
  r.median_s = median(t);
  r.cpu_median_s = median(c);
  r.min_s = *std::min_element(t.begin(), t.end());
  r.max_s = *std::max_element(t.begin(), t.end());
  return r;
}

std::vector<int> parse_ints(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    char* end = nullptr;
    const long x = std::strtol(item.c_str(), &end, 10);
    if (item.empty() || *end || x < 1 || x > 64) ssc::fail("bench_conv", "bad --threads entry '" + item + "'");
    v.push_back(int(x));
  }
  return v;
}

int run_main(int argc, char** argv) {
  std::string isa_opt = "best", only, csv;
  std::vector<int> thread_counts = {1, 2};
  int runs = 20;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) ssc::fail("bench_conv", arg + " needs a value");
      return argv[++i];
    };
    if (arg == "--isa") isa_opt = value();
    else if (arg == "--threads") thread_counts = parse_ints(value());
    else if (arg == "--runs") {
      runs = std::atoi(value().c_str());
      if (runs < 1 || runs > 10000) ssc::fail("bench_conv", "--runs must be in 1..10000");
    } else if (arg == "--only") only = value();
    else if (arg == "--csv") csv = value();
    else if (arg == "--help" || arg == "-h") {
      std::printf("bench_conv [--isa avx512|avx2|portable|all|best] [--threads 1,2] [--runs N] [--only NAME] [--csv FILE]\n");
      return 0;
    } else {
      ssc::fail("bench_conv", "unknown argument '" + arg + "'");
    }
  }
  std::vector<Isa> isas;
  if (isa_opt == "all") {
    for (Isa i : {Isa::avx512, Isa::avx2, Isa::portable})
      if (isa_supported(i)) isas.push_back(i);
  } else if (isa_opt == "best") {
    isas.push_back(selected_isa());
  } else {
    isas.push_back(parse_isa(isa_opt));
    if (!isa_supported(isas[0])) ssc::fail("bench_conv", std::string("this CPU lacks ") + isa_name(isas[0]));
  }

  for (Isa i : isas)
    if (i == Isa::portable && conv_kernel_fast() != nullptr)
      std::printf("# note: 'portable' is conv_kernel(), which dispatches to %s here; run with SSC_ISA=portable "
                  "to time the Eigen path\n", isa_name(selected_isa()));
  const int max_threads = *std::max_element(thread_counts.begin(), thread_counts.end());
  std::printf("# bench_conv: best ISA %s, %d hardware threads\n", isa_name(best_isa()), omp_get_num_procs());
  std::vector<Peak> peak(size_t(max_threads) + 1);
  const bool wide = isa_supported(Isa::avx512);
  for (int th : thread_counts) {
    if (wide || isa_supported(Isa::avx2)) peak[size_t(th)] = fma_peak(wide, th);
    std::printf("# FMA peak (%s loop, %d thread%s): %.1f GFLOP/s by wall time, %.1f by CPU time\n",
                wide ? "512-bit" : "256-bit", th, th > 1 ? "s" : "", peak[size_t(th)].wall, peak[size_t(th)].cpu);
  }
  if (wide && isa_supported(Isa::avx2)) {
    const Peak p = fma_peak(false, 1);
    std::printf("# (256-bit FMA loop, 1 thread: %.1f GFLOP/s by wall time, %.1f by CPU time)\n", p.wall, p.cpu);
  }
  std::printf("# GFLOP/s and the fraction of peak are given by wall time and (in brackets) by CPU time/thread\n");

  std::vector<Layer> layers;
  auto want = [&](const std::string& n) { return only.empty() || n.find(only) != std::string::npos; };
  for (int ch : {16, 32, 64})
    if (want("k3_c" + std::to_string(ch))) layers.push_back(dense_k3(60, 36, 60, ch));
  for (int ch : {16, 32, 64})
    if (want("k3_c" + std::to_string(ch) + "_dense"))
      layers.push_back(dense_layer("k3_c" + std::to_string(ch) + "_dense", 60, 36, 60, 3, 1, 1, ch, ch, 0, 60));
  if (cpu_features().avx512_bf16)
    for (int ch : {16, 32, 64})
      if (want("k3_c" + std::to_string(ch) + "_bf16")) {
        Layer L = dense_layer("k3_c" + std::to_string(ch) + "_bf16", 60, 36, 60, 3, 1, 1, ch, ch, 0, 60);
        L.bf16 = true;
        layers.push_back(L);
      }
  // Winograd F(2x2x2, 3x3x3) (conv_avx512_wino.cpp), and the dilated 64-channel
  // layers (SSCNet's conv3_5..conv3_8) both ways; FLOPs stay the direct count
  // (16 -> 16: the CGS decoder's layers, which conv_wino_serves admits)
  for (int ch : {16, 32, 64})
    if (want("k3_c" + std::to_string(ch) + "_wino")) {
      Layer L = dense_layer("k3_c" + std::to_string(ch) + "_wino", 60, 36, 60, 3, 1, 1, ch, ch, 0, 60);
      L.wino = true;
      layers.push_back(L);
    }
  for (bool wino : {false, true}) {
    Layer L = dense_layer(wino ? "k3_c64_d2_wino" : "k3_c64_d2_dense", 60, 36, 60, 3, 1, 2, 64, 64, 0, 60, 2);
    L.wino = wino;
    if (want(L.name)) layers.push_back(L);
  }
  for (bool wino : {false, true}) {  // SSCNet's conv2_2 on the 120 grid (a slab)
    Layer L = dense_layer(wino ? "k3_c32_120_wino" : "k3_c32_120_dense", 120, 72, 120, 3, 1, 1, 32, 32, 56, 8);
    L.wino = wino;
    if (want(L.name)) layers.push_back(L);
  }
  for (int ch : {16, 32, 64})
    if (want("k1_c" + std::to_string(ch))) layers.push_back(dense_k1(60, 36, 60, ch));
  // SSCNet's head: conv4_1 (256 -> 128), conv4_2 (128 -> 128), fc12 (128 -> 12)
  for (auto [cin, cout] : {std::pair{256, 128}, std::pair{128, 128}, std::pair{128, 12}}) {
    Layer L = dense_k1(60, 36, 60, cin);
    L.name = "k1_" + std::to_string(cin) + "_" + std::to_string(cout);
    L.cout = cout;
    if (want(L.name)) layers.push_back(L);
  }
  if (want("conv1_1") || want("conv1_1_fill") || want("conv1_1_dense")) {
    Layer L = conv1_1(240, 144, 240, 56, 8);
    if (want("conv1_1")) layers.push_back(L);
    L.nbr.clear();
    L.nbr.shrink_to_fit();
    L.name = "conv1_1_fill";
    L.fill_per_tile = true;
    if (want(L.name)) layers.push_back(L);
    L.name = "conv1_1_dense";
    L.fill_per_tile = false;
    L.use_dense = true;
    if (want(L.name)) layers.push_back(L);
  }
  // Frustum-like runs (24 rows, 24 skipped: half the rows, in runs as long as
  // SSCNet's frustum runs on the NYU frame) through the dense-geometry paths:
  // conv1_1 on its slab and reduction2_1 (1x1, 16 -> 32) on a 120-grid slab,
  // against the same layers called on whole lines.
  {
    Layer L = dense_layer("conv1_1_dense_runs24", 240, 144, 240, 7, 2, 3, 1, 16, 56, 8);
    L.run = 24;
    if (want(L.name)) layers.push_back(L);
    Layer R = dense_layer("k1_16_32_120", 120, 72, 120, 1, 1, 0, 16, 32, 56, 8);
    if (want(R.name)) layers.push_back(R);
    R.name += "_runs24";
    R.run = 24;
    if (want(R.name)) layers.push_back(R);
  }
  if (want("conv1_1_full")) layers.push_back(dense_layer("conv1_1_full", 240, 144, 240, 7, 2, 3, 1, 16, 0, 120));
  if (want("e_conv1_dense")) layers.push_back(dense_layer("e_conv1_dense", 240, 144, 240, 3, 1, 1, 1, 8, 112, 8));
  // EdgeNet-D's 240-grid 8 -> 8 layers and CGS's 256 -> 16 reshape (few output
  // channels: the x-vectorised path)
  if (want("e_c8_dense")) layers.push_back(dense_layer("e_c8_dense", 240, 144, 240, 3, 1, 1, 8, 8, 112, 8));
  if (want("cgs_reshape_dense"))
    layers.push_back(dense_layer("cgs_reshape_dense", 60, 36, 60, 3, 1, 1, 256, 16, 0, 60));


  std::string csv_text =
      "layer,isa,threads,rows,gflop,median_ms,min_ms,max_ms,gflops,fraction_of_peak,cpu_median_ms,cpu_gflops,"
      "cpu_fraction_of_peak\n";
  std::printf("\n| layer | ISA | threads | rows | GFLOP | median ms | min..max ms | GFLOP/s | of FMA peak |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|\n");
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> uni(-1.f, 1.f);
  for (const Layer& L : layers) {
    Buffers b;
    b.in.resize(size_t(L.n_in) * L.cin);
    for (float& x : b.in) x = uni(rng);
    b.w.resize(size_t(L.K) * L.cin * L.cout);
    for (float& x : b.w) x = 0.1f * uni(rng);
    if (L.bf16) b.w_bf16 = pack_conv_weights_bf16(b.w.data(), L.K, L.cin, L.cout);
    if (L.wino) b.w_wino = pack_conv_weights_wino(b.w.data(), L.cin, L.cout);
    b.bias.resize(size_t(L.cout));
    for (float& x : b.bias) x = uni(rng);
    b.out.assign(size_t(L.n_out) * L.cout, 0.f);
    const size_t sf = conv_kernel_scratch_floats(L.cin, L.K, L.cout);
    if (L.fill_per_tile) b.tables.assign(size_t(max_threads), std::vector<int32_t>(size_t(kTile) * L.K));
    for (int th = 0; th < max_threads; ++th) {
      auto* p = static_cast<float*>(std::aligned_alloc(64, ((sf * sizeof(float) + 63) / 64) * 64));
      if (!p) ssc::fail("bench_conv", "out of memory for scratch");
      std::memset(p, 0, sf * sizeof(float));
      b.scratch.push_back(p);
    }
    const double gflop = 2.0 * double(computed_rows(L)) * L.K * L.cin * L.cout * 1e-9;
    for (Isa isa : isas) {
      const ConvKernelFn fn = conv_kernel_for(isa);
      for (int th : thread_counts) {
        const Result r = time_layer(L, b, fn, th, runs);
        Peak pk = peak[size_t(th)];
        if (L.bf16 && isa == Isa::avx512) pk.wall *= 2, pk.cpu *= 2;  // VDPBF16PS: two FMAs per lane
        const double gf = gflop / r.median_s, gfc = gflop / r.cpu_median_s;
        const double frac = pk.wall > 0 ? gf / pk.wall : 0.0, fracc = pk.cpu > 0 ? gfc / pk.cpu : 0.0;
        std::printf("| %s | %s | %d | %lld | %.2f | %.2f | %.2f..%.2f | %.1f (%.1f) | %.0f%% (%.0f%%) |\n",
                    L.name.c_str(), isa_name(isa), th, static_cast<long long>(computed_rows(L)), gflop, r.median_s * 1e3,
                    r.min_s * 1e3, r.max_s * 1e3, gf, gfc, frac * 100, fracc * 100);
        std::fflush(stdout);
        char line[512];
        std::snprintf(line, sizeof line, "%s,%s,%d,%lld,%.4f,%.4f,%.4f,%.4f,%.2f,%.4f,%.4f,%.2f,%.4f\n",
                      L.name.c_str(), isa_name(isa), th, static_cast<long long>(computed_rows(L)), gflop, r.median_s * 1e3,
                      r.min_s * 1e3, r.max_s * 1e3, gf, frac, r.cpu_median_s * 1e3, gfc, fracc);
        csv_text += line;
      }
    }
  }
  if (!csv.empty()) ssc::write_file_atomic(csv, csv_text);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run_main(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_conv: %s\n", e.what());
    return 1;
  }
}
