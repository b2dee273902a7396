// `ssc bench`: the Table V columns of one model, measured on this machine.
//
//   ssc bench --model M.sscm | --arch A [--seed S]
//             [--policy dense|frustum --region mask.npy] [--threads N]
//             [--input tsdf.npy | --synthetic] [--runs N] [--warmup N] [--json F]
//   ssc bench --table [--models-dir D] [--threads N] [--runs N] [--json F] [--csv F]
//
// Prints parameters, dense-equivalent FLOPs (2 x MAC of the conv/deconv layers
// over the full grids, ssc::model_cost), FPS median and spread (min..max) of
// --runs runs after --warmup runs, achieved GFLOP/s against this machine's
// FMA peak (measured at start-up with an FMA loop on the same thread count),
// peak memory (VmHWM of /proc/self/status) and the workspace size.
//
// Not reported, because the engine's public API does not expose them yet:
// executed FLOPs (what the frustum policy actually computes) and per-layer
// timings. --arch builds the model from ssc's graph builders with seeded
// random weights (the speed does not depend on the weights' values);
// --table runs every architecture, each in its own child process so that
// each peak-memory figure is that model's alone.
#include <immintrin.h>
#include <omp.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "command.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscm.h"
#include "ssc/models.h"

namespace {

using Clock = std::chrono::steady_clock;

struct Options {
  std::string model, arch, policy = "dense", input, region, json, csv, models_dir;
  bool synthetic = false, table = false;
  int threads = 2, runs = 20, warmup = 2;
  uint64_t seed = 1;
};

// ---- machine peak -------------------------------------------------------------
__attribute__((target("avx512f,fma"))) float fma_loop_512(int64_t iters) {
  __m512 acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm512_set1_ps(float(j) * 1e-3f);
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (int64_t i = 0; i < iters; ++i)
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_fmadd_ps(acc[j], a, b);
  __m512 s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm512_add_ps(s, acc[j]);
  alignas(64) float t[16];
  _mm512_store_ps(t, s);
  return t[0];
}

__attribute__((target("avx2,fma"))) float fma_loop_256(int64_t iters) {
  __m256 acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm256_set1_ps(float(j) * 1e-3f);
  const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
  for (int64_t i = 0; i < iters; ++i)
    for (int j = 0; j < 12; ++j) acc[j] = _mm256_fmadd_ps(acc[j], a, b);
  __m256 s = acc[0];
  for (int j = 1; j < 12; ++j) s = _mm256_add_ps(s, acc[j]);
  alignas(32) float t[8];
  _mm256_store_ps(t, s);
  return t[0];
}

volatile float g_sink = 0.f;

// Best of 5 runs of the widest FMA loop the CPU has, on `threads` threads; 0 if neither.
double fma_peak_gflops(int threads) {
  const bool wide = __builtin_cpu_supports("avx512f");
  if (!wide && !(__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))) return 0;
  const int64_t iters = 10'000'000;
  const double flops = double(iters) * (wide ? 16 * 16 : 12 * 8) * 2.0 * threads;
  double best = 0;
  for (int rep = 0; rep < 5; ++rep) {
    const auto t0 = Clock::now();
#pragma omp parallel num_threads(threads)
    {
      const float s = wide ? fma_loop_512(iters) : fma_loop_256(iters);
#pragma omp critical
      g_sink = g_sink + s;
    }
    best = std::max(best, flops / std::chrono::duration<double>(Clock::now() - t0).count() * 1e-9);
  }
  return best;
}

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

struct Result {
  std::string name, policy;
  int threads = 0, runs = 0;
  int64_t params = 0, flops_dense = 0, peak_rss = 0, workspace = 0;
  double median_s = 0, min_s = 0, max_s = 0, peak_gflops = 0;
};

std::string fmt(double v, int prec) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}

std::string to_json(const Result& r) {
  std::ostringstream s;
  const double gf = r.median_s > 0 ? double(r.flops_dense) * 1e-9 / r.median_s : 0;
  s << "{\"model\": \"" << r.name << "\", \"policy\": \"" << r.policy << "\", \"threads\": " << r.threads
    << ", \"runs\": " << r.runs << ", \"params\": " << r.params << ", \"gflop_dense\": " << fmt(r.flops_dense * 1e-9, 3)
    << ", \"gflop_executed\": null, \"median_s\": " << fmt(r.median_s, 6) << ", \"min_s\": " << fmt(r.min_s, 6)
    << ", \"max_s\": " << fmt(r.max_s, 6) << ", \"fps_median\": " << fmt(1.0 / r.median_s, 4)
    << ", \"fps_min\": " << fmt(1.0 / r.max_s, 4) << ", \"fps_max\": " << fmt(1.0 / r.min_s, 4)
    << ", \"gflops_dense_equivalent\": " << fmt(gf, 2) << ", \"fma_peak_gflops\": " << fmt(r.peak_gflops, 2)
    << ", \"fraction_of_peak\": " << fmt(r.peak_gflops > 0 ? gf / r.peak_gflops : 0, 4)
    << ", \"peak_rss_bytes\": " << r.peak_rss << ", \"workspace_bytes\": " << r.workspace
    << ", \"per_layer\": null}";
  return s.str();
}

Result bench_one(const Options& o) {
  if (o.threads < 1 || o.threads > 256) throw ssc::Error("--threads must be in 1..256");
  if (o.runs < 1 || o.runs > 100000) throw ssc::Error("--runs must be in 1..100000");
  if (o.warmup < 0 || o.warmup > 1000) throw ssc::Error("--warmup must be in 0..1000");
  Result r;
  r.threads = o.threads;
  r.policy = o.policy;
  r.peak_gflops = fma_peak_gflops(o.threads);
  Loaded L = load(o);
  r.name = L.name;
  const ssc::ModelCost cost = ssc::model_cost(L.graph, L.grid);
  r.params = cost.params;
  r.flops_dense = cost.flops_dense;
  const int channels = L.model.input_channels();
  std::vector<float> input;
  if (!o.input.empty()) {
    ssc::NpyArray a = ssc::read_npy(o.input);
    if (a.dtype != ssc::DType::f32) ssc::fail(o.input, std::string("expected float32, got ") + ssc::dtype_name(a.dtype));
    const size_t want = size_t(L.grid.count()) * size_t(channels);
    if (a.bytes.size() != want * sizeof(float))
      ssc::fail(o.input, "holds " + std::to_string(a.bytes.size() / sizeof(float)) + " values, the model's input grid needs " +
                             std::to_string(want));
    input.resize(want);
    std::memcpy(input.data(), a.bytes.data(), a.bytes.size());
  } else {
    input = synthetic_input(L.grid, channels, o.seed);
  }
  const std::vector<int64_t> shape = {channels, L.grid.z, L.grid.y, L.grid.x};
  ssc::RunOptions ro;
  ro.policy = ssc::parse_policy(o.policy);
  ro.threads = o.threads;
  ssc::LabelVolume region;
  if (ro.policy == ssc::Policy::frustum) {
    if (o.region.empty()) throw ssc::Error("--policy frustum needs --region (a uint8 mask .npy at the output grid)");
    region = ssc::read_label_volume(o.region, L.model.output_grid(L.grid));
    ro.region = &region;
  }
  ssc::Workspace ws;
  std::vector<double> t;
  {
    ssc::Progress progress("bench " + r.name, o.warmup + o.runs);
    for (int i = 0; i < o.warmup + o.runs; ++i) {
      const auto t0 = Clock::now();
      L.model.run(input, shape, ws, ro);
      if (i >= o.warmup) t.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
      progress.tick();
    }
  }
  std::sort(t.begin(), t.end());
  r.runs = int(t.size());
  r.median_s = t.size() % 2 ? t[t.size() / 2] : 0.5 * (t[t.size() / 2 - 1] + t[t.size() / 2]);
  r.min_s = t.front();
  r.max_s = t.back();
  r.peak_rss = peak_rss_bytes();
  r.workspace = int64_t(ws.bytes());
  return r;
}

void print_result(const Result& r) {
  const double gf = double(r.flops_dense) * 1e-9 / r.median_s;
  std::printf("model            %s (%s policy, %d thread%s)\n", r.name.c_str(), r.policy.c_str(), r.threads,
              r.threads > 1 ? "s" : "");
  std::printf("parameters       %lld\n", static_cast<long long>(r.params));
  std::printf("GFLOP (dense)    %.3f   executed: not exposed by the engine\n", r.flops_dense * 1e-9);
  std::printf("FPS              %.3f median, %.3f..%.3f over %d runs (%.1f ms median)\n", 1.0 / r.median_s,
              1.0 / r.max_s, 1.0 / r.min_s, r.runs, r.median_s * 1e3);
  std::printf("GFLOP/s          %.1f dense-equivalent, %.0f%% of the FMA peak (%.1f GFLOP/s on %d threads)\n", gf,
              r.peak_gflops > 0 ? 100 * gf / r.peak_gflops : 0.0, r.peak_gflops, r.threads);
  std::printf("peak memory      %.1f MiB (VmHWM), workspace %.1f MiB\n", r.peak_rss / 1048576.0,
              r.workspace / 1048576.0);
  std::printf("per layer        not exposed by the engine's public API\n");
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
                                     std::to_string(o.runs), "--warmup", std::to_string(o.warmup), "--json", out};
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
  std::string md = "| model | params | GFLOP (dense) | FPS median | FPS min..max | GFLOP/s | of peak | peak memory MiB |\n"
                   "|---|---|---|---|---|---|---|---|\n";
  std::string csv = "model,policy,threads,runs,params,gflop_dense,fps_median,fps_min,fps_max,gflops,fraction_of_peak,"
                    "peak_rss_bytes\n";
  std::string json = "[\n";
  for (size_t i = 0; i < jsons.size(); ++i) {
    const std::string& j = jsons[i];
    auto f = [&](const char* k) { return json_field(j, k); };
    md += "| " + f("model") + " | " + f("params") + " | " + f("gflop_dense") + " | " + f("fps_median") + " | " +
          f("fps_min") + ".." + f("fps_max") + " | " + f("gflops_dense_equivalent") + " | " +
          fmt(100 * std::atof(f("fraction_of_peak").c_str()), 0) + "% | " +
          fmt(std::atof(f("peak_rss_bytes").c_str()) / 1048576.0, 0) + " |\n";
    csv += f("model") + "," + f("policy") + "," + f("threads") + "," + f("runs") + "," + f("params") + "," +
           f("gflop_dense") + "," + f("fps_median") + "," + f("fps_min") + "," + f("fps_max") + "," +
           f("gflops_dense_equivalent") + "," + f("fraction_of_peak") + "," + f("peak_rss_bytes") + "\n";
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
    run_table(o);
    return;
  }
  if (o.model.empty() == o.arch.empty()) throw ssc::Error("give exactly one of --model M.sscm, --arch A or --table");
  if (!o.input.empty() && o.synthetic) throw ssc::Error("give --input or --synthetic, not both");
  if (ssc::parse_policy(o.policy) == ssc::Policy::frustum && o.region.empty())
    throw ssc::Error("--policy frustum needs --region (a uint8 mask .npy at the output grid)");
  const Result r = bench_one(o);
  print_result(r);
  if (!o.json.empty()) ssc::write_file_atomic(o.json, to_json(r) + "\n");
}

ssc::tools::Command reg("bench", "Measure a model's speed and memory on this machine (Table V columns)",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("--model", o->model, "frozen model (.sscm)");
                          app.add_option("--arch", o->arch, "an architecture from ssc's builders, random weights");
                          app.add_option("--seed", o->seed, "seed of --arch weights and --synthetic input");
                          app.add_option("--policy", o->policy, "dense | frustum");
                          app.add_option("--region", o->region, "frustum: evaluated-region mask (uint8 .npy, output grid)");
                          app.add_option("--threads", o->threads, "OpenMP threads (default 2)");
                          app.add_option("--input", o->input, "input F-TSDF (.npy float32, the model's input grid)");
                          app.add_flag("--synthetic", o->synthetic, "random F-TSDF-like input (the default)");
                          app.add_option("--runs", o->runs, "timed runs (default 20)");
                          app.add_option("--warmup", o->warmup, "untimed runs first (default 2)");
                          app.add_option("--json", o->json, "write the result as JSON");
                          app.add_option("--csv", o->csv, "--table: write the table as CSV");
                          app.add_flag("--table", o->table, "every architecture, one child process each");
                          app.add_option("--models-dir", o->models_dir, "--table: use DIR/<arch>.sscm instead of --arch");
                          return [o] { run(*o); };
                        });

}  // namespace
