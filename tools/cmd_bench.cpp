// `ssc bench`: the Table V columns of one model, and where its time goes, layer
// by layer, measured on this machine (docs/bench.md).
//
//   ssc bench --model M.sscm | --arch A [--seed S] [--threads N] [--runs N] [--warmup N]
//             [--policy dense|frustum] [--input tsdf.npy [--region mask.npy] | --depth D.png --bin B.bin
//             [--observed] | --synthetic] [--scenes K] [--profile-runs N] [--json F] [--csv F]
//   ssc bench --table [--models-dir D] [--policy P] [--threads N] [--runs N] [--json F] [--csv F]
//
// Table V columns: parameters, dense-equivalent and executed GFLOP (2 x MAC;
// executed = the taps that name an input row, what the frustum policy really
// computes), FPS median and min..max of --runs runs after --warmup runs,
// peak memory (VmHWM, reset after the inputs are prepared) and the workspace.
// Then --profile-runs more runs with RunOptions::profile on give the
// per-layer table (medians): neighbour-table build, data movement,
// arithmetic, GFLOP/s and the fraction of this machine's FMA peak (measured
// at start-up by ssc/fma_peak.h, the probe bench_conv uses), active fraction.
//
// Inputs: --input (an F-TSDF .npy at the model's input grid; frustum needs
// --region); --depth/--bin (a real frame such as the NYU sample: F-TSDF and
// the Embree region computed as `ssc infer` does: with the .bin's room, or
// with --observed from its pose and origin only, the region `ssc infer
// --pose/--origin` takes without ground truth); or, by default, built-in
// ones: dense takes an F-TSDF-like random volume, frustum synthesises --scenes
// NYU-style scenes (ssc::synth, seed --seed) and cycles through them, so with
// K >= 2 every run sees a new region and builds a new plan, as a moving
// camera would. --arch builds the model from ssc's graph builders with seeded
// random weights (the speed does not depend on the weights' values); --table
// runs every architecture, each in its own child process so that each
// peak-memory figure is that model's alone.
#include <malloc.h>
#include <omp.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <fstream>
#include <functional>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "command.h"
#include "ssc/engine.h"
#include "ssc/fma_peak.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscm.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"
#include "ssc/models.h"
#include "ssc/synth.h"

namespace {

using Clock = std::chrono::steady_clock;

struct Options {
  std::string model, arch, policy = "dense", precision = "fp32", input, region, depth, bin, json, csv, models_dir;
  bool synthetic = false, table = false, compute_far_field = false, direct = false, observed = false, store_whole = false;
  int threads = 2, runs = 20, warmup = 2, profile_runs = 5, scenes = 2;
  uint64_t seed = 1;
};

// VmHWM (peak resident set) of this process, in bytes; 0 if unreadable.
int64_t peak_rss_bytes() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::atoll(line.c_str() + 6) * 1024;
  return 0;
}

// ---- models and inputs ----------------------------------------------------------
// Seeded random weights for a graph from ssc's builders: fan-in scaled
// convolutions, positive variances, so the forward pass is numerically tame.
ssc::WeightMap random_weights(const ssc::GraphDef& g, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> uni(-1.f, 1.f);
  ssc::WeightMap w;
  for (const auto& [name, shape] : ssc::expected_params(g)) {
    ssc::HostTensor t;
    t.shape = shape;
    int64_t n = 1, fan_in = 1;
    for (size_t i = 0; i < shape.size(); ++i) {
      n *= shape[i];
      if (i > 0) fan_in *= shape[i];
    }
    t.values.resize(size_t(n));
    const bool var = name.size() > 4 && name.find("var") != std::string::npos;
    const float scale = shape.size() >= 2 ? 1.f / std::sqrt(float(fan_in)) : 0.1f;
    for (float& v : t.values) v = var ? 1.f + 0.5f * std::fabs(uni(rng)) : scale * uni(rng);
    w.emplace(name, std::move(t));
  }
  return w;
}

struct Loaded {
  std::string name;
  ssc::Model model;
  ssc::GraphDef graph;
  ssc::GridDims grid;
};

Loaded load(const Options& o) {
  if (!o.model.empty()) {
    ssc::SscmModel m = ssc::read_sscm(o.model);
    ssc::Model model = ssc::Model::load(o.model);
    return Loaded{m.meta.arch.empty() ? o.model : m.meta.arch, std::move(model), std::move(m.graph), m.meta.input_grid};
  }
  ssc::ModelSpec spec = ssc::build_model(o.arch);
  ssc::WeightMap w = random_weights(spec.graph, o.seed);
  ssc::freeze_graph(spec.graph, w);
  ssc::ModelInfo info;
  info.arch = spec.arch;
  info.input_grid = spec.input_grid;
  info.output_grid = spec.output_grid;
  info.input_voxel_size = spec.input_voxel_size;
  info.truncation_voxels = spec.truncation_voxels;
  info.tsdf_variant = spec.tsdf_variant;
  if (!spec.cgs_ranks.empty()) info.taxonomy = ssc::Taxonomy::default_taxonomy();  // the refinement needs it
  ssc::Model model = ssc::Model::compile(spec.graph, w, info);
  return Loaded{spec.arch, std::move(model), std::move(spec.graph), spec.input_grid};
}

// An F-TSDF-like volume (as tools/pytorch/make_golden.py draws one): free space
// at 0.001, half the voxels random in [-1, 1], 5% surface (1.0).
std::vector<float> synthetic_input(ssc::GridDims g, int channels, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> uni(0.f, 1.f);
  std::vector<float> v(size_t(g.count()) * size_t(channels));
  for (float& x : v) {
    const float u = uni(rng);
    x = u < 0.5f ? 2.f * uni(rng) - 1.f : (u > 0.95f ? 1.f : 0.001f);
  }
  return v;
}

// One input frame: the network input and, for frustum, its evaluated region.
struct Frame {
  std::string source;  // where it came from, for the report
  std::vector<float> input;
  ssc::LabelVolume region;
  double region_fraction = 1.0;
};

ssc::TsdfOptions tsdf_options(const ssc::ModelInfo& info, ssc::GridDims grid) {
  ssc::TsdfOptions t;
  t.dims = grid;
  t.voxel_size = info.input_voxel_size;
  t.truncation_voxels = info.truncation_voxels;
  t.variant = info.tsdf_variant;
  return t;
}

// A depth frame with its .bin, made into F-TSDF and region as `ssc infer` makes them.
Frame frame_from_depth(const Loaded& L, const ssc::DepthImage& depth, const ssc::SceneBin& scene, bool frustum,
                       const std::string& name, bool observed = false) {
  if (L.model.input_channels() != 1)
    throw ssc::Error(name + ": the model takes " + std::to_string(L.model.input_channels()) +
                     " input channels; a depth frame gives one F-TSDF channel");
  Frame f;
  f.source = name;
  ssc::Intrinsics intr;
  intr.width = depth.width;
  intr.height = depth.height;
  ssc::TsdfResult t;
  try {
    t = ssc::compute_tsdf(depth, intr, scene.pose, scene.origin, tsdf_options(L.model.info(), L.grid));
  } catch (const ssc::Error& e) {
    ssc::fail(name, e.what());
  }
  f.input = std::move(t.tsdf.data);
  if (frustum) {
    ssc::FrustumOptions fo;
    fo.output_grid = L.model.output_grid(L.grid);
    fo.mask.name = name;
    ssc::FrustumRegion r = observed ? ssc::frustum_region(depth, intr, scene.pose, scene.origin, fo)
                                    : ssc::frustum_region(depth, intr, scene, fo);
    f.region_fraction = r.active_fraction();
    f.region = std::move(r.mask);
  }
  return f;
}

std::vector<Frame> make_frames(const Options& o, const Loaded& L) {
  const bool frustum = ssc::parse_policy(o.policy) == ssc::Policy::frustum;
  const int channels = L.model.input_channels();
  const ssc::GridDims out_grid = L.model.output_grid(L.grid);
  std::vector<Frame> frames;
  if (!o.input.empty()) {
    Frame f;
    f.source = o.input;
    ssc::NpyArray a = ssc::read_npy(o.input);
    if (a.dtype != ssc::DType::f32) ssc::fail(o.input, std::string("expected float32, got ") + ssc::dtype_name(a.dtype));
    const size_t want = size_t(L.grid.count()) * size_t(channels);
    if (a.bytes.size() != want * sizeof(float))
      ssc::fail(o.input, "holds " + std::to_string(a.bytes.size() / sizeof(float)) + " values, the model's input grid needs " +
                             std::to_string(want));
    f.input.resize(want);
    std::memcpy(f.input.data(), a.bytes.data(), a.bytes.size());
    if (frustum) {
      f.region = ssc::read_label_volume(o.region, out_grid);
      int64_t on = 0;
      for (uint8_t v : f.region.data) on += v != 0;
      f.region_fraction = double(on) / double(f.region.data.size());
      f.source += " with region " + o.region;
    }
    frames.push_back(std::move(f));
  } else if (!o.depth.empty()) {
    const ssc::DepthImage depth = ssc::read_depth(o.depth, ssc::guess_depth_encoding(o.depth));
    const ssc::SceneBin scene = frustum && !o.observed ? ssc::read_scene_bin(o.bin) : ssc::read_scene_bin_header(o.bin);
    frames.push_back(frame_from_depth(L, depth, scene, frustum, o.depth, o.observed));
    if (o.observed) frames.back().source += " (region without ground truth: the .bin's pose and origin only)";
  } else if (frustum) {
    ssc::Progress progress("bench: synthesising NYU-style scenes", o.scenes);
    for (int i = 0; i < o.scenes; ++i) {
      const ssc::synth::Scene sc = ssc::synth::generate_scene(o.seed, i + 1, ssc::synth::Style::nyu);
      frames.push_back(frame_from_depth(L, sc.depth, sc.bin, true,
                                        "synthetic NYU-style scene " + sc.name + " (ssc synth seed " +
                                            std::to_string(o.seed) + ")"));
      progress.tick();
    }
  } else {
    Frame f;
    f.source = "random F-TSDF-like volume (seed " + std::to_string(o.seed) + ")";
    f.input = synthetic_input(L.grid, channels, o.seed);
    frames.push_back(std::move(f));
  }
  return frames;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

// One layer's medians over the profiled runs.
struct LayerRow {
  std::string name, op;
  int cin = 0, cout = 0, kernel_volume = 0;
  double active_fraction = 1, rows_active = 0;
  int64_t rows_dense = 0;
  double map_build_s = 0, build_s = 0, move_s = 0, arith_s = 0, wall_s = 0, cpu_s = 0;
  double flops_executed = 0, flops_dense = 0;
  double gflops = 0, gflops_cpu = 0;  // medians of the per-run rates
  bool winograd = false;  // F(2x2x2,3x3x3): the FMA units ran fma_share of flops_executed
  double fma_share = 1;
  // The fraction of the FMA peak the layer's multiply-adds used, from a rate of
  // flops_executed (GFLOP/s counts the direct convolution's work).
  double of_peak(double gflops_rate, double peak) const { return peak > 0 ? gflops_rate * fma_share / peak : 0; }
  // The direct count's rate over the peak ("as direct"; = of_peak for direct layers).
  static double as_direct(double gflops_rate, double peak) { return peak > 0 ? gflops_rate / peak : 0; }
};

struct Result {
  std::string name, policy, precision = "fp32", input_source;
  bool winograd = true;  // RunOptions::winograd
  bool stream_slabs = true;  // RunOptions::stream_slabs
  int threads = 0, runs = 0, profile_runs = 0, frames = 0, plans_built_timed = 0;
  int64_t params = 0, flops_dense = 0, peak_rss = 0, workspace = 0;
  double flops_executed = -1;  // median over profiled runs; -1 = not measured
  double region_fraction = 1;  // mean over the frames (frustum)
  double median_s = 0, min_s = 0, max_s = 0;
  ssc::FmaPeak peak;
  double plan_s = 0, plan_masks_s = 0, plan_sets_s = 0, plan_maps_s = 0, plan_arena_s = 0, outputs_s = 0, far_field_s = 0;
  std::vector<LayerRow> layers;
};

std::string fmt(double v, int prec) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}

std::string json_str(const std::string& v) {
  std::string o = "\"";
  for (char c : v) {
    if (c == '"' || c == '\\') o += '\\';
    if (static_cast<unsigned char>(c) < 0x20) continue;
    o += c;
  }
  return o + "\"";
}

// GFLOP/s of one run of a layer's arithmetic: by wall time, and by CPU time
// per thread (the rate the threads achieved while they ran; compare with
// FmaPeak::cpu_gflops).
double run_gflops(const ssc::LayerProfile& l) { return l.arith_s > 0 ? double(l.flops_executed) * 1e-9 / l.arith_s : 0; }
double run_gflops_cpu(const ssc::LayerProfile& l, int threads) {
  const double arith_cpu = l.wall_s > 0 ? l.cpu_s * l.arith_s / l.wall_s : 0;
  return arith_cpu > 0 ? double(l.flops_executed) * 1e-9 / (arith_cpu / threads) : 0;
}

std::string to_json(const Result& r) {
  std::ostringstream s;
  const double gf = r.median_s > 0 ? double(r.flops_dense) * 1e-9 / r.median_s : 0;
  const double gx = r.flops_executed >= 0 && r.median_s > 0 ? r.flops_executed * 1e-9 / r.median_s : 0;
  // Top-level keys first: run_table's reader takes the first match of a key.
  s << "{\"model\": " << json_str(r.name) << ", \"policy\": \"" << r.policy << "\", \"precision\": \"" << r.precision
    << "\", \"winograd\": " << (r.winograd ? "true" : "false")
    << ", \"stream_slabs\": " << (r.stream_slabs ? "true" : "false") << ", \"threads\": " << r.threads
    << ", \"runs\": " << r.runs << ", \"params\": " << r.params << ", \"gflop_dense\": " << fmt(r.flops_dense * 1e-9, 3)
    << ", \"gflop_executed\": " << (r.flops_executed >= 0 ? fmt(r.flops_executed * 1e-9, 3) : "null")
    << ", \"median_s\": " << fmt(r.median_s, 6) << ", \"min_s\": " << fmt(r.min_s, 6)
    << ", \"max_s\": " << fmt(r.max_s, 6) << ", \"fps_median\": " << fmt(1.0 / r.median_s, 4)
    << ", \"fps_min\": " << fmt(1.0 / r.max_s, 4) << ", \"fps_max\": " << fmt(1.0 / r.min_s, 4)
    << ", \"gflops_dense_equivalent\": " << fmt(gf, 2) << ", \"gflops_executed\": " << fmt(gx, 2)
    << ", \"fma_peak_gflops\": " << fmt(r.peak.wall_gflops, 2) << ", \"fma_peak_gflops_cpu\": " << fmt(r.peak.cpu_gflops, 2)
    << ", \"fraction_of_peak\": " << fmt(r.peak.wall_gflops > 0 ? gf / r.peak.wall_gflops : 0, 4)
    << ", \"fraction_of_peak_executed\": " << fmt(r.peak.wall_gflops > 0 ? gx / r.peak.wall_gflops : 0, 4)
    << ", \"peak_rss_bytes\": " << r.peak_rss << ", \"workspace_bytes\": " << r.workspace
    << ", \"input\": " << json_str(r.input_source) << ", \"frames\": " << r.frames
    << ", \"region_fraction\": " << fmt(r.region_fraction, 6) << ", \"plans_built_timed\": " << r.plans_built_timed
    << ", \"profile_runs\": " << r.profile_runs << ", \"plan_ms\": " << fmt(r.plan_s * 1e3, 3)
    << ", \"plan_masks_ms\": " << fmt(r.plan_masks_s * 1e3, 3) << ", \"plan_sets_ms\": " << fmt(r.plan_sets_s * 1e3, 3)
    << ", \"plan_maps_ms\": " << fmt(r.plan_maps_s * 1e3, 3) << ", \"plan_arena_ms\": " << fmt(r.plan_arena_s * 1e3, 3)
    << ", \"outputs_ms\": " << fmt(r.outputs_s * 1e3, 3) << ", \"far_field_ms\": " << fmt(r.far_field_s * 1e3, 3) << ", \"per_layer\": ";
  if (r.profile_runs == 0) {
    s << "null}";
    return s.str();
  }
  s << "[";
  for (size_t i = 0; i < r.layers.size(); ++i) {
    const LayerRow& l = r.layers[i];
    const double g = l.gflops, gc = l.gflops_cpu;
    s << (i ? ", " : "") << "{\"layer\": " << json_str(l.name) << ", \"op\": " << json_str(l.op) << ", \"cin\": " << l.cin
      << ", \"cout\": " << l.cout << ", \"taps\": " << l.kernel_volume << ", \"rows_active\": " << fmt(l.rows_active, 1)
      << ", \"rows_dense\": " << l.rows_dense << ", \"active_fraction\": " << fmt(l.active_fraction, 6)
      << ", \"map_build_ms\": " << fmt(l.map_build_s * 1e3, 4) << ", \"table_ms\": " << fmt(l.build_s * 1e3, 4)
      << ", \"build_ms\": " << fmt((l.map_build_s + l.build_s) * 1e3, 4) << ", \"move_ms\": " << fmt(l.move_s * 1e3, 4)
      << ", \"arith_ms\": " << fmt(l.arith_s * 1e3, 4) << ", \"wall_ms\": " << fmt(l.wall_s * 1e3, 4)
      << ", \"cpu_ms\": " << fmt(l.cpu_s * 1e3, 4) << ", \"layer_gflop_executed\": " << fmt(l.flops_executed * 1e-9, 6)
      << ", \"layer_gflop_dense\": " << fmt(l.flops_dense * 1e-9, 6) << ", \"gflops\": " << fmt(g, 3)
      << ", \"of_peak\": " << fmt(l.of_peak(g, r.peak.wall_gflops), 4) << ", \"gflops_cpu\": " << fmt(gc, 3)
      << ", \"of_peak_cpu\": " << fmt(l.of_peak(gc, r.peak.cpu_gflops), 4)
      << ", \"of_peak_direct_equivalent\": " << fmt(LayerRow::as_direct(g, r.peak.wall_gflops), 4)
      << ", \"algorithm\": \"" << (l.winograd ? "winograd-f2x2x2" : "direct") << "\"}";
  }
  s << "]}";
  return s.str();
}

std::string layers_csv(const Result& r) {
  std::string c = "layer,op,cin,cout,taps,rows_active,rows_dense,active_fraction,map_build_ms,table_ms,move_ms,arith_ms,"
                  "wall_ms,cpu_ms,gflop_executed,gflop_dense,gflops,of_peak,gflops_cpu,of_peak_cpu,algorithm,"
                  "of_peak_direct_equivalent\n";
  for (const LayerRow& l : r.layers) {
    const double g = l.gflops, gc = l.gflops_cpu;
    c += l.name + "," + l.op + "," + std::to_string(l.cin) + "," + std::to_string(l.cout) + "," +
         std::to_string(l.kernel_volume) + "," + fmt(l.rows_active, 1) + "," + std::to_string(l.rows_dense) + "," +
         fmt(l.active_fraction, 6) + "," + fmt(l.map_build_s * 1e3, 4) + "," + fmt(l.build_s * 1e3, 4) + "," +
         fmt(l.move_s * 1e3, 4) + "," + fmt(l.arith_s * 1e3, 4) + "," + fmt(l.wall_s * 1e3, 4) + "," +
         fmt(l.cpu_s * 1e3, 4) + "," + fmt(l.flops_executed * 1e-9, 6) + "," + fmt(l.flops_dense * 1e-9, 6) + "," +
         fmt(g, 3) + "," + fmt(l.of_peak(g, r.peak.wall_gflops), 4) + "," + fmt(gc, 3) + "," +
         fmt(l.of_peak(gc, r.peak.cpu_gflops), 4) + "," + (l.winograd ? "winograd-f2x2x2" : "direct") + "," +
         fmt(LayerRow::as_direct(g, r.peak.wall_gflops), 4) + "\n";
  }
  return c;
}

// Median of every field over the profiled runs (layer lists are the same for every run).
void summarise_profiles(const std::vector<ssc::RunProfile>& profs, Result& r) {
  if (profs.empty()) return;
  const size_t nl = profs[0].layers.size();
  auto med = [&](auto get) {
    std::vector<double> v;
    for (const auto& p : profs) v.push_back(get(p));
    return median(v);
  };
  r.flops_executed = med([](const ssc::RunProfile& p) { return double(p.flops_executed()); });
  r.plan_s = med([](const ssc::RunProfile& p) { return p.plan_s; });
  r.plan_masks_s = med([](const ssc::RunProfile& p) { return p.plan_masks_s; });
  r.plan_sets_s = med([](const ssc::RunProfile& p) { return p.plan_sets_s; });
  r.plan_maps_s = med([](const ssc::RunProfile& p) { return p.plan_maps_s; });
  r.plan_arena_s = med([](const ssc::RunProfile& p) { return p.plan_arena_s; });
  r.outputs_s = med([](const ssc::RunProfile& p) { return p.outputs_s; });
  r.far_field_s = med([](const ssc::RunProfile& p) { return p.far_field_s; });
  for (size_t i = 0; i < nl; ++i) {
    const ssc::LayerProfile& f = profs[0].layers[i];
    LayerRow l;
    l.name = f.name;
    l.op = f.op;
    l.cin = f.cin;
    l.cout = f.cout;
    l.kernel_volume = f.kernel_volume;
    l.rows_dense = f.rows_dense;
    auto lm = [&](auto get) { return med([&](const ssc::RunProfile& p) { return double(get(p.layers[i])); }); };
    l.rows_active = lm([](const ssc::LayerProfile& x) { return x.rows_active; });
    l.active_fraction = lm([](const ssc::LayerProfile& x) { return double(x.rows_active) / double(x.rows_dense); });
    l.map_build_s = lm([](const ssc::LayerProfile& x) { return x.map_build_s; });
    l.build_s = lm([](const ssc::LayerProfile& x) { return x.build_s; });
    l.move_s = lm([](const ssc::LayerProfile& x) { return x.move_s; });
    l.arith_s = lm([](const ssc::LayerProfile& x) { return x.arith_s; });
    l.wall_s = lm([](const ssc::LayerProfile& x) { return x.wall_s; });
    l.cpu_s = lm([](const ssc::LayerProfile& x) { return x.cpu_s; });
    l.flops_executed = lm([](const ssc::LayerProfile& x) { return x.flops_executed; });
    l.flops_dense = lm([](const ssc::LayerProfile& x) { return x.flops_dense; });
    l.winograd = f.winograd;
    if (f.flops_executed > 0) l.fma_share = double(f.flops_fma) / double(f.flops_executed);
    l.gflops = lm([](const ssc::LayerProfile& x) { return run_gflops(x); });
    l.gflops_cpu = lm([&](const ssc::LayerProfile& x) { return run_gflops_cpu(x, r.threads); });
    r.layers.push_back(std::move(l));
  }
}

// Resets VmHWM to the current RSS (Linux >= 4.0), so the peak excludes input
// preparation (scene synthesis, Embree masks); false if the kernel refuses.
// The prepared inputs themselves stay resident and count, as they do for the peer.
bool reset_peak_rss() {
  malloc_trim(0);  // hand the heap that input preparation freed back first, so it leaves the RSS
  std::ofstream f("/proc/self/clear_refs");
  if (!f) return false;
  f << "5";
  return bool(f.flush());
}

Result bench_one(const Options& o) {
  if (o.threads < 1 || o.threads > 256) throw ssc::Error("--threads must be in 1..256");
  if (o.runs < 1 || o.runs > 100000) throw ssc::Error("--runs must be in 1..100000");
  if (o.warmup < 0 || o.warmup > 1000) throw ssc::Error("--warmup must be in 0..1000");
  if (o.profile_runs < 0 || o.profile_runs > 10000) throw ssc::Error("--profile-runs must be in 0..10000");
  if (o.scenes < 1 || o.scenes > 64) throw ssc::Error("--scenes must be in 1..64");
  Result r;
  r.threads = o.threads;
  r.policy = o.policy;
  r.precision = ssc::precision_name(ssc::parse_precision(o.precision));
  r.winograd = !o.direct;
  r.stream_slabs = !o.store_whole;
  r.peak = ssc::measure_fma_peak(o.threads);
  Loaded L = load(o);
  r.name = L.name;
  const ssc::ModelCost cost = ssc::model_cost(L.graph, L.grid);
  r.params = cost.params;
  r.flops_dense = cost.flops_dense;
  // Prepared on a thread of their own: the F-TSDF's and the region's per-thread
  // buffers (kept between frames by the thread that calls them, 40-43 MiB for a
  // 240 grid's frame) go with it, so that the peak below is the model's run
  // and its inputs, as the peer's is (docs/bench.md).
  std::vector<Frame> frames;
  {
    std::exception_ptr failed;
    std::thread prepare([&] {
      try {
        frames = make_frames(o, L);
      } catch (...) {
        failed = std::current_exception();
      }
    });
    prepare.join();
    if (failed) std::rethrow_exception(failed);
  }
  r.frames = int(frames.size());
  r.input_source = frames[0].source + (frames.size() > 1 ? " and " + std::to_string(frames.size() - 1) + " more" : "");
  double fr = 0;
  for (const Frame& f : frames) fr += f.region_fraction;
  r.region_fraction = fr / double(frames.size());
  reset_peak_rss();

  const int channels = L.model.input_channels();
  const std::vector<int64_t> shape = {channels, L.grid.z, L.grid.y, L.grid.x};
  ssc::RunOptions ro;
  ro.policy = ssc::parse_policy(o.policy);
  ro.threads = o.threads;
  ro.precision = ssc::parse_precision(o.precision);
  ro.skip_far_field = !o.compute_far_field;
  ro.stream_slabs = !o.store_whole;
  ro.winograd = !o.direct;
  ssc::Workspace ws;
  auto run_frame = [&](int i, ssc::RunProfile* prof) {
    const Frame& f = frames[size_t(i) % frames.size()];
    ro.region = ro.policy == ssc::Policy::frustum ? &f.region : nullptr;
    ro.profile = prof;
    L.model.run(f.input, shape, ws, ro);
  };
  std::vector<double> t;
  std::vector<ssc::RunProfile> profs(size_t(o.profile_runs));
  {
    ssc::Progress progress("bench " + r.name, o.warmup + o.runs + o.profile_runs);
    for (int i = 0; i < o.warmup; ++i, progress.tick()) run_frame(i, nullptr);
    const int plans0 = ws.plans_built();
    for (int i = 0; i < o.runs; ++i, progress.tick()) {
      const auto t0 = Clock::now();
      run_frame(o.warmup + i, nullptr);
      t.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
    }
    r.plans_built_timed = ws.plans_built() - plans0;
    for (int i = 0; i < o.profile_runs; ++i, progress.tick()) run_frame(o.warmup + o.runs + i, &profs[size_t(i)]);
  }
  std::sort(t.begin(), t.end());
  r.runs = int(t.size());
  r.median_s = median(t);
  r.min_s = t.front();
  r.max_s = t.back();
  r.peak_rss = peak_rss_bytes();
  r.workspace = int64_t(ws.bytes());
  r.profile_runs = o.profile_runs;
  summarise_profiles(profs, r);
  return r;
}

void print_result(const Result& r) {
  const bool prof = r.profile_runs > 0;
  std::printf("## ssc bench: %s, %s policy, %s, %d thread%s\n\n", r.name.c_str(), r.policy.c_str(),
              r.precision.c_str(), r.threads, r.threads > 1 ? "s" : "");
  std::printf("input: %s", r.input_source.c_str());
  if (r.policy == "frustum")
    std::printf("; evaluated region %.2f%% of the output grid%s", 100 * r.region_fraction,
                r.frames > 1 ? " (mean over the frames)" : "");
  std::printf("\n");
  if (r.policy == "frustum")
    std::printf("frames cycled: %d; execution plans built during the %d timed runs: %d\n", r.frames, r.runs,
                r.plans_built_timed);
  std::printf("FMA peak measured now: %.1f GFLOP/s by wall time, %.1f by CPU time (%d-bit loop, %d thread%s)\n\n",
              r.peak.wall_gflops, r.peak.cpu_gflops, r.peak.bits, r.threads, r.threads > 1 ? "s" : "");
  std::printf("| model | params | GFLOP dense | GFLOP executed | FPS median | FPS min..max | ms median | peak memory MiB | workspace MiB |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|\n");
  std::printf("| %s | %lld | %.3f | %s | %.3f | %.3f..%.3f | %.1f | %.1f | %.1f |\n\n", r.name.c_str(),
              static_cast<long long>(r.params), r.flops_dense * 1e-9,
              prof ? fmt(r.flops_executed * 1e-9, 3).c_str() : "(--profile-runs 0)", 1.0 / r.median_s, 1.0 / r.max_s,
              1.0 / r.min_s, r.median_s * 1e3, r.peak_rss / 1048576.0, r.workspace / 1048576.0);
  std::printf("FPS over %d runs after warm-up, profiling off. Peak memory: VmHWM after input preparation.\n", r.runs);
  if (!prof) return;
  double build = 0, move = 0, arith = 0, flops = 0, fma = 0;
  for (const LayerRow& l : r.layers) {
    build += l.map_build_s + l.build_s;
    move += l.move_s;
    arith += l.arith_s;
    flops += l.flops_executed;
    fma += l.flops_executed * l.fma_share;
  }
  std::printf("\n### Per layer (medians of %d profiled runs)\n\n", r.profile_runs);
  std::printf("plan: %.2f ms (masks %.2f, coordinate sets %.2f, kernel maps %.2f, arena %.2f); far field %.2f ms; "
              "outputs + refinement %.2f ms\n\n",
              r.plan_s * 1e3, r.plan_masks_s * 1e3, r.plan_sets_s * 1e3, r.plan_maps_s * 1e3, r.plan_arena_s * 1e3,
              r.far_field_s * 1e3, r.outputs_s * 1e3);
  std::printf("| layer | op | cin->cout | taps | active | build ms | move ms | arith ms | GFLOP exec | GFLOP/s | of peak | as direct | GFLOP/s CPU | of peak CPU |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (const LayerRow& l : r.layers) {
    const double g = l.gflops, gc = l.gflops_cpu;
    const bool arith_layer = l.flops_dense > 0;
    std::printf("| %s | %s | %d->%d | %d | %.1f%% | %.2f | %.2f | %.2f | %s | %s | %s | %s | %s | %s |\n", l.name.c_str(),
                (l.op + (l.winograd ? " F(2x2x2,3x3x3)" : "")).c_str(), l.cin, l.cout, l.kernel_volume, 100 * l.active_fraction, (l.map_build_s + l.build_s) * 1e3,
                l.move_s * 1e3, l.arith_s * 1e3, arith_layer ? fmt(l.flops_executed * 1e-9, 3).c_str() : "-",
                arith_layer ? fmt(g, 1).c_str() : "-",
                arith_layer && r.peak.wall_gflops > 0 ? (fmt(100 * l.of_peak(g, r.peak.wall_gflops), 0) + "%").c_str() : "-",
                arith_layer && r.peak.wall_gflops > 0 ? (fmt(100 * LayerRow::as_direct(g, r.peak.wall_gflops), 0) + "%").c_str() : "-",
                arith_layer ? fmt(gc, 1).c_str() : "-",
                arith_layer && r.peak.cpu_gflops > 0 ? (fmt(100 * l.of_peak(gc, r.peak.cpu_gflops), 0) + "%").c_str() : "-");
  }
  std::printf("| **total** | | | | | %.2f | %.2f | %.2f | %.3f | %s | %s | %s | | |\n", build * 1e3, move * 1e3, arith * 1e3,
              flops * 1e-9, arith > 0 ? fmt(flops * 1e-9 / arith, 1).c_str() : "-",
              arith > 0 && r.peak.wall_gflops > 0 ? (fmt(100 * fma * 1e-9 / arith / r.peak.wall_gflops, 0) + "%").c_str()
                                                  : "-",
              arith > 0 && r.peak.wall_gflops > 0 ? (fmt(100 * flops * 1e-9 / arith / r.peak.wall_gflops, 0) + "%").c_str()
                                                  : "-");
  std::printf("\nbuild = kernel maps built with the plan + neighbour-table rows computed on the fly; move = data "
              "movement; arith = conv kernels (their panel fills included). \"of peak\" by wall time; the CPU columns "
              "divide by the threads' CPU time instead (steadier on a loaded machine). GFLOP counts the direct "
              "convolution's multiply-adds; F(2x2x2,3x3x3) layers (Winograd over z, y and x) issue 8/27 of them, and their \"of peak\" "
              "is those FMAs' share of the peak; \"as direct\" divides the direct count's GFLOP/s by the peak (what a direct "
              "kernel would need to reach the same time; over 100%% for Winograd layers).\n");
}
// Minimal reader for the one-line JSON this command writes (numbers and strings only).
std::string json_field(const std::string& j, const std::string& key) {
  const std::string k = "\"" + key + "\": ";
  const size_t p = j.find(k);
  if (p == std::string::npos) return "";
  size_t b = p + k.size(), e = b;
  if (j[b] == '"') {
    e = j.find('"', b + 1);
    return j.substr(b + 1, e - b - 1);
  }
  while (e < j.size() && j[e] != ',' && j[e] != '}') ++e;
  return j.substr(b, e - b);
}

void run_table(const Options& o) {
  std::vector<std::string> jsons;
  const std::string self = "/proc/self/exe";
  char exe[4096];
  const ssize_t n = readlink(self.c_str(), exe, sizeof exe - 1);
  if (n <= 0) throw ssc::Error("/proc/self/exe: cannot find the ssc binary for the child runs");
  exe[n] = 0;
  char tmpl[] = "/tmp/ssc-bench-XXXXXX";
  if (!mkdtemp(tmpl)) throw ssc::Error("/tmp: cannot create a temporary directory");
  const std::string dir = tmpl;
  for (const std::string& arch : ssc::model_architectures()) {
    const std::string out = dir + "/" + arch + ".json";
    std::vector<std::string> args = {exe, "bench", "--threads", std::to_string(o.threads), "--runs",
                                     std::to_string(o.runs), "--warmup", std::to_string(o.warmup), "--policy", o.policy,
                                     "--precision", o.precision,
                                     "--profile-runs", std::to_string(o.profile_runs), "--scenes",
                                     std::to_string(o.scenes), "--seed", std::to_string(o.seed), "--json", out};
    if (o.direct) args.push_back("--direct");
    if (o.store_whole) args.push_back("--store-whole");
    if (!o.models_dir.empty()) {
      args.push_back("--model");
      args.push_back(o.models_dir + "/" + arch + ".sscm");
    } else {
      args.push_back("--arch");
      args.push_back(arch);
    }
    std::fprintf(stderr, "ssc bench --table: %s\n", arch.c_str());
    const pid_t pid = fork();
    if (pid < 0) throw ssc::Error("fork failed");
    if (pid == 0) {
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      if (!freopen("/dev/null", "w", stdout)) _exit(127);
      execv(exe, argv.data());
      _exit(127);
    }
    int status = 0;
    waitpid(pid, &status, 0);
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) throw ssc::Error("ssc bench --table: the run of " + arch + " failed");
    jsons.push_back(ssc::read_file(out));
    std::remove(out.c_str());
  }
  rmdir(dir.c_str());
  std::string md = "| model | policy | precision | params | GFLOP dense | GFLOP executed | FPS median | FPS min..max | GFLOP/s "
                   "executed | of peak | peak memory MiB |\n|---|---|---|---|---|---|---|---|---|---|---|\n";
  std::string csv = "model,policy,precision,threads,runs,params,gflop_dense,gflop_executed,fps_median,fps_min,fps_max,gflops,"
                    "gflops_executed,fraction_of_peak,fraction_of_peak_executed,region_fraction,peak_rss_bytes\n";
  std::string json = "[\n";
  for (size_t i = 0; i < jsons.size(); ++i) {
    const std::string& j = jsons[i];
    auto f = [&](const char* k) { return json_field(j, k); };
    md += "| " + f("model") + " | " + f("policy") + " | " + f("precision") + " | " + f("params") + " | " + f("gflop_dense") + " | " +
          f("gflop_executed") + " | " + f("fps_median") + " | " + f("fps_min") + ".." + f("fps_max") + " | " +
          f("gflops_executed") + " | " + fmt(100 * std::atof(f("fraction_of_peak_executed").c_str()), 0) + "% | " +
          fmt(std::atof(f("peak_rss_bytes").c_str()) / 1048576.0, 0) + " |\n";
    csv += f("model") + "," + f("policy") + "," + f("precision") + "," + f("threads") + "," + f("runs") + "," + f("params") + "," +
           f("gflop_dense") + "," + f("gflop_executed") + "," + f("fps_median") + "," + f("fps_min") + "," +
           f("fps_max") + "," + f("gflops_dense_equivalent") + "," + f("gflops_executed") + "," +
           f("fraction_of_peak") + "," + f("fraction_of_peak_executed") + "," + f("region_fraction") + "," +
           f("peak_rss_bytes") + "\n";
    std::string line = j;
    while (!line.empty() && (line.back() == '\n' || line.back() == ' ')) line.pop_back();
    json += "  " + line + (i + 1 < jsons.size() ? ",\n" : "\n");
  }
  json += "]\n";
  std::printf("%s", md.c_str());
  if (!o.json.empty()) ssc::write_file_atomic(o.json, json);
  if (!o.csv.empty()) ssc::write_file_atomic(o.csv, csv);
}

void run(const Options& o) {
  if (o.table) {
    if (!o.model.empty() || !o.arch.empty()) throw ssc::Error("--table runs every architecture; drop --model/--arch");
    if (o.observed) throw ssc::Error("--observed needs a --depth/--bin frame; --table runs the built-in inputs");
    run_table(o);
    return;
  }
  if (o.model.empty() == o.arch.empty()) throw ssc::Error("give exactly one of --model M.sscm, --arch A or --table");
  const int sources = int(!o.input.empty()) + int(!o.depth.empty()) + int(o.synthetic);
  if (sources > 1) throw ssc::Error("give one of --input, --depth/--bin or --synthetic");
  if (o.depth.empty() != o.bin.empty()) throw ssc::Error("--depth and --bin go together (a frame and its .bin)");
  if (o.observed && (o.depth.empty() || ssc::parse_policy(o.policy) != ssc::Policy::frustum))
    throw ssc::Error("--observed is the frustum policy's region of a --depth/--bin frame without its room");
  const bool frustum = ssc::parse_policy(o.policy) == ssc::Policy::frustum;
  if (frustum && !o.input.empty() && o.region.empty())
    throw ssc::Error("--policy frustum with --input needs --region (a uint8 mask .npy at the output grid)");
  if (!o.region.empty() && (!frustum || o.input.empty()))
    throw ssc::Error("--region goes with --policy frustum and --input");
  if (frustum && o.synthetic)
    throw ssc::Error("--synthetic is a random volume without a region; frustum synthesises scenes by default");
  const Result r = bench_one(o);
  print_result(r);
  if (!o.json.empty()) ssc::write_file_atomic(o.json, to_json(r) + "\n");
  if (!o.csv.empty()) ssc::write_file_atomic(o.csv, layers_csv(r));
}

ssc::tools::Command reg("bench", "Measure a model's speed and memory on this machine (Table V columns)",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("--model", o->model, "frozen model (.sscm)");
                          app.add_option("--arch", o->arch, "an architecture from ssc's builders, random weights");
                          app.add_option("--seed", o->seed, "seed of --arch weights and --synthetic input");
                          app.add_option("--policy", o->policy, "dense | frustum");
                          app.add_option("--precision", o->precision, "fp32 (default) | bf16 (AVX512_BF16 convs, see docs/performance.md)");
                          app.add_flag("--direct", o->direct, "fp32 3x3x3 convs summed directly, not as Winograd F(2x2x2,3x3x3) (RunOptions::winograd)");
                          app.add_option("--region", o->region, "frustum with --input: evaluated-region mask (uint8 .npy, output grid)");
                          app.add_option("--depth", o->depth, "a depth frame (e.g. the NYU sample's .png): F-TSDF and region as ssc infer");
                          app.add_option("--bin", o->bin, "the frame's .bin (pose, origin; the room for frustum)");
                          app.add_flag("--observed", o->observed, "frustum with --depth/--bin: the region without ground truth (the .bin's pose and origin only), as ssc infer --pose/--origin");
                          app.add_option("--scenes", o->scenes, "frustum, built-in input: NYU-style scenes to cycle through (default 2)");
                          app.add_option("--profile-runs", o->profile_runs, "profiled runs for the per-layer table (default 5; 0 = none)");
                          app.add_option("--threads", o->threads, "OpenMP threads (default 2)");
                          app.add_option("--input", o->input, "input F-TSDF (.npy float32, the model's input grid)");
                          app.add_flag("--synthetic", o->synthetic, "random F-TSDF-like input (the default)");
                          app.add_option("--runs", o->runs, "timed runs (default 20)");
                          app.add_option("--warmup", o->warmup, "untimed runs first (default 2)");
                          app.add_option("--json", o->json, "write the result as JSON");
                          app.add_option("--csv", o->csv, "write CSV: the per-layer table (one model) or the table (--table)");
                          app.add_flag("--compute-far-field", o->compute_far_field,
                                       "compute the F-TSDF's constant far field instead of writing it (RunOptions::skip_far_field off)");
                          app.add_flag("--store-whole", o->store_whole,
                                       "store every value whole, none streamed through a slab (RunOptions::stream_slabs off)");
                          app.add_flag("--table", o->table, "every architecture, one child process each");
                          app.add_option("--models-dir", o->models_dir, "--table: use DIR/<arch>.sscm instead of --arch");
                          return [o] { run(*o); };
                        });

}  // namespace
