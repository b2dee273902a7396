// bench_preprocess: the per-frame preprocessing of `ssc infer --policy frustum`
// for one model, timed the way ssc infer calls it (tools/cmd_infer.cpp): the
// F-TSDF on the model's input grid (compute_tsdf_into, one buffer reused
// across frames) and the evaluated region at the output grid
// (ssc::frustum_region with the .bin's room, and without ground truth), with
// the region's time split into its stages (ssc::MaskTimings).
//
//   bench_preprocess [--sample DIR] [--frame NAME] [--model M.sscm] [--runs N] [--warmup N]
//                    [--threads T] [--json]
//
// Defaults: $SSC_NYU_SAMPLE or ../shared/data/nyu-sample (also tried relative
// to the source tree), frame NYU0001_0000, models/realtime.sscm, 30 runs after
// 3 warm-up runs, 2 threads. Prints medians (and min/max) of the wall time and
// the process CPU time (all threads) of each stage, in milliseconds, as a
// Markdown table, or one JSON object with --json. Checksums of the F-TSDF and
// of both region masks are printed so that two builds can be compared.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <string>
#include <utility>
#include <vector>

#include "bench_common.h"
#include "kernels/cpu_features.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"
#include "ssc/visibility.h"

using namespace ssc;
using bench::find_model;
using bench::find_sample;
using bench::median;

namespace {

double cpu_now() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}
double wall_now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

struct Series {
  explicit Series(std::string n) : name(std::move(n)) {}
  std::string name;
  std::vector<double> wall, cpu;  // seconds
};
double vmin(const std::vector<double>& v) { return v.empty() ? 0 : *std::min_element(v.begin(), v.end()); }
double vmax(const std::vector<double>& v) { return v.empty() ? 0 : *std::max_element(v.begin(), v.end()); }

uint64_t fnv(const void* p, size_t n, uint64_t h = 1469598103934665603ull) {
  const auto* b = static_cast<const unsigned char*>(p);
  for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  return h;
}

// The stages of MaskTimings, in the order they are reported.
struct Part {
  const char* name;
  double MaskTimings::*field;
};
const Part kParts[] = {{"checks (incl. room agreement)", &MaskTimings::checks},
                       {"buffers (allocation, first touch)", &MaskTimings::buffers},
                       {"room (ceiling, outside-room)", &MaskTimings::room},
                       {"surface voxels", &MaskTimings::surface},
                       {"classify without rays", &MaskTimings::classify},
                       {"ray gathering + mesh", &MaskTimings::mesh},
                       {"BVH build", &MaskTimings::bvh},
                       {"ray casting", &MaskTimings::rays},
                       {"codes from hits", &MaskTimings::resolve},
                       {"downsampling + mask", &MaskTimings::downsample}};

}  // namespace

int main(int argc, char** argv) {
  std::string dir = find_sample(), frame = "NYU0001_0000", model_path;
  int runs = 30, warmup = 3, threads = 2;
  bool json = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_preprocess: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--sample") dir = next();
    else if (a == "--frame") frame = next();
    else if (a == "--model") model_path = next();
    else if (a == "--runs") runs = std::max(1, std::atoi(next().c_str()));
    else if (a == "--warmup") warmup = std::max(0, std::atoi(next().c_str()));
    else if (a == "--threads") threads = std::max(1, std::atoi(next().c_str()));
    else if (a == "--json") json = true;
    else {
      std::fprintf(stderr, "bench_preprocess: unknown argument '%s'\n", a.c_str());
      return 2;
    }
  }
  if (model_path.empty()) model_path = find_model();
  try {
    omp_set_num_threads(threads);
    const Model model = Model::load(model_path);
    const ModelInfo& info = model.info();
    if (info.input_grid.count() <= 0) fail(model_path, "has no input grid in its metadata");
    const GridDims out_grid = model.output_grid(info.input_grid);
    TsdfOptions topt;  // as ssc infer sets it
    topt.dims = info.input_grid;
    topt.voxel_size = info.input_voxel_size;
    topt.truncation_voxels = info.truncation_voxels;
    topt.variant = info.tsdf_variant;

    const std::string bin_path = dir + "/" + frame + ".bin", png_path = dir + "/" + frame + ".png";
    double t = wall_now();
    const DepthImage depth = read_depth(png_path, DepthEncoding::sscnet_png, 640, 480);
    const double read_depth_s = wall_now() - t;
    t = wall_now();
    const SceneBin scene = read_scene_bin(bin_path);
    const double read_bin_s = wall_now() - t;
    const Intrinsics intr;

    double load0[3] = {0, 0, 0}, load1[3] = {0, 0, 0};
    getloadavg(load0, 3);

    Series s_tsdf{"F-TSDF"}, s_bin{"region with .bin"}, s_nogt{"region without ground truth"},
        s_sum{"F-TSDF + region (.bin)"}, s_codes{"region from codes computed earlier (ssc infer --codes)"};
    // The evaluation codes at the output grid, as `ssc masks --res 60` writes
    // them (not timed: computed once, as a user would before the runs).
    const FloatVolume codes = compute_eval_codes(depth, intr, scene, out_grid.x);
    std::vector<std::vector<double>> parts_bin(std::size(kParts)), parts_nogt(std::size(kParts));
    MaskTimings last_bin{}, last_nogt{};
    // The first call of the process (cold buffers, first Embree use): what a
    // single-frame `ssc infer` pays. Only measured with --warmup >= 1.
    double first_tsdf = 0, first_bin = 0, first_nogt = 0;
    MaskTimings first_tb{};  // the cold .bin region by stage
    TsdfResult kept;
    FrustumRegion r_bin, r_nogt, r_codes;
    for (int run = -warmup; run < runs; ++run) {
      FrustumOptions fo;
      fo.output_grid = out_grid;
      fo.mask.name = png_path;
      MaskTimings tb{}, tn{};

      double w0 = wall_now(), c0 = cpu_now();
      compute_tsdf_into(kept, depth, intr, scene.pose, scene.origin, topt);
      const double w1 = wall_now(), c1 = cpu_now();
      fo.mask.timings = &tb;
      r_bin = frustum_region(depth, intr, scene, fo);
      const double w2 = wall_now(), c2 = cpu_now();
      fo.mask.timings = &tn;
      r_nogt = frustum_region(depth, intr, scene.pose, scene.origin, fo);
      const double w3 = wall_now(), c3 = cpu_now();
      fo.mask.timings = nullptr;
      r_codes = frustum_region_from_codes(codes, fo);
      const double w4 = wall_now(), c4 = cpu_now();
      if (run == -warmup) first_tsdf = w1 - w0, first_bin = w2 - w1, first_nogt = w3 - w2, first_tb = tb;
      if (run < 0) continue;
      s_tsdf.wall.push_back(w1 - w0), s_tsdf.cpu.push_back(c1 - c0);
      s_bin.wall.push_back(w2 - w1), s_bin.cpu.push_back(c2 - c1);
      s_nogt.wall.push_back(w3 - w2), s_nogt.cpu.push_back(c3 - c2);
      s_codes.wall.push_back(w4 - w3), s_codes.cpu.push_back(c4 - c3);
      s_sum.wall.push_back(w2 - w0), s_sum.cpu.push_back(c2 - c0);
      for (size_t k = 0; k < std::size(kParts); ++k) {
        parts_bin[k].push_back(tb.*(kParts[k].field));
        parts_nogt[k].push_back(tn.*(kParts[k].field));
      }
      last_bin = tb, last_nogt = tn;
    }
    getloadavg(load1, 3);
    if (r_codes.mask.data != r_bin.mask.data) throw Error("the region from the codes differs from the region with the .bin");

    const uint64_t h_tsdf = fnv(kept.tsdf.data.data(), kept.tsdf.data.size() * sizeof(float));
    const uint64_t h_bin = fnv(r_bin.mask.data.data(), r_bin.mask.data.size());
    const uint64_t h_nogt = fnv(r_nogt.mask.data.data(), r_nogt.mask.data.size());
    const double ms = 1e3;
    char when[64];
    const std::time_t now = std::time(nullptr);
    std::strftime(when, sizeof when, "%Y-%m-%d %H:%M:%S UTC", std::gmtime(&now));

    const char* isa = engine::isa_name(engine::selected_isa());
    if (json) {
      std::printf("{\"frame\": \"%s\", \"model\": \"%s\", \"arch\": \"%s\", \"input_grid\": [%d, %d, %d], "
                  "\"input_voxel_size\": %g, \"output_grid\": [%d, %d, %d], \"threads\": %d, \"isa\": \"%s\", \"runs\": %d, "
                  "\"warmup\": %d, \"date\": \"%s\", \"load_start\": %.2f, \"load_end\": %.2f, "
                  "\"read_depth_ms\": %.3f, \"read_bin_ms\": %.3f, \"first_call_ms\": {\"tsdf\": %.3f, "
                  "\"region_bin\": %.3f, \"region_nogt\": %.3f}",
                  frame.c_str(), model_path.c_str(), info.arch.c_str(), topt.dims.x, topt.dims.y, topt.dims.z,
                  double(topt.voxel_size), out_grid.x, out_grid.y, out_grid.z, threads, isa, runs, warmup, when, load0[0],
                  load1[0], read_depth_s * ms, read_bin_s * ms, first_tsdf * ms, first_bin * ms, first_nogt * ms);
      for (const Series* s : {&s_tsdf, &s_bin, &s_nogt, &s_sum, &s_codes}) {
        std::string key = s == &s_tsdf   ? "tsdf"
                          : s == &s_bin  ? "region_bin"
                          : s == &s_nogt ? "region_nogt"
                          : s == &s_sum  ? "tsdf_plus_region_bin"
                                         : "region_codes";
        std::printf(", \"%s\": {\"median_ms\": %.4f, \"min_ms\": %.4f, \"max_ms\": %.4f, \"cpu_median_ms\": %.4f}",
                    key.c_str(), median(s->wall) * ms, vmin(s->wall) * ms, vmax(s->wall) * ms, median(s->cpu) * ms);
      }
      for (int which = 0; which < 2; ++which) {
        const auto& parts = which == 0 ? parts_bin : parts_nogt;
        const MaskTimings& lt = which == 0 ? last_bin : last_nogt;
        std::printf(", \"%s\": {", which == 0 ? "parts_bin_median_ms" : "parts_nogt_median_ms");
        for (size_t k = 0; k < std::size(kParts); ++k) {
          std::string key = kParts[k].name;
          key = key.substr(0, key.find(' '));
          if (k) std::printf(", ");
          std::printf("\"%s\": %.4f", key.c_str(), median(parts[k]) * ms);
        }
        std::printf(", \"rays_cast\": %lld, \"triangles\": %lld, \"blocks_tested\": %lld, \"blocks_by_voxel\": %lld, "
                    "\"voxels_analytic\": %lld}",
                    (long long)lt.rays_cast, (long long)lt.triangles, (long long)lt.blocks_tested,
                    (long long)lt.blocks_by_voxel, (long long)lt.voxels_analytic);
      }
      std::printf(", \"active_bin\": %lld, \"active_nogt\": %lld, \"tsdf_fnv\": \"%016llx\", \"region_bin_fnv\": "
                  "\"%016llx\", \"region_nogt_fnv\": \"%016llx\"}\n",
                  (long long)r_bin.active, (long long)r_nogt.active, (unsigned long long)h_tsdf,
                  (unsigned long long)h_bin, (unsigned long long)h_nogt);
      return 0;
    }

    std::printf("## bench_preprocess: %s, %s (%s: input %dx%dx%d at %.2f m, output %dx%dx%d)\n\n", frame.c_str(),
                model_path.c_str(), info.arch.c_str(), topt.dims.x, topt.dims.y, topt.dims.z, double(topt.voxel_size),
                out_grid.x, out_grid.y, out_grid.z);
    std::printf("%s; %d threads; ISA %s (the engine's choice; target_clones pick by CPU); %d runs after %d warm-up; "
                "load average %.2f at start, %.2f at end. Reading (not timed below): depth %.1f ms, .bin %.1f ms.\n\n",
                when, threads, isa, runs, warmup, load0[0], load1[0], read_depth_s * ms, read_bin_s * ms);
    std::printf("| stage | median ms | min ms | max ms | CPU median ms |\n|---|---:|---:|---:|---:|\n");
    const auto row = [&](const char* name, const std::vector<double>& w, const std::vector<double>* c) {
      if (c)
        std::printf("| %s | %.3f | %.3f | %.3f | %.3f |\n", name, median(w) * ms, vmin(w) * ms, vmax(w) * ms,
                    median(*c) * ms);
      else
        std::printf("| %s | %.3f | %.3f | %.3f | |\n", name, median(w) * ms, vmin(w) * ms, vmax(w) * ms);
    };
    const std::string tsdf_name = "F-TSDF " + std::to_string(topt.dims.x) + "x" + std::to_string(topt.dims.y) + "x" +
                                  std::to_string(topt.dims.z);
    row(tsdf_name.c_str(), s_tsdf.wall, &s_tsdf.cpu);
    for (int which = 0; which < 2; ++which) {
      const Series& s = which == 0 ? s_bin : s_nogt;
      const auto& parts = which == 0 ? parts_bin : parts_nogt;
      row(s.name.c_str(), s.wall, &s.cpu);
      for (size_t k = 0; k < std::size(kParts); ++k) {
        if (vmax(parts[k]) == 0) continue;
        const std::string name = std::string("&nbsp;&nbsp;") + kParts[k].name;
        row(name.c_str(), parts[k], nullptr);
      }
    }
    row(s_sum.name.c_str(), s_sum.wall, &s_sum.cpu);
    row(s_codes.name.c_str(), s_codes.wall, &s_codes.cpu);
    std::printf("\nRays cast: %lld (.bin), %lld (no ground truth); BVH triangles: %lld, %lld. Region: %lld (.bin), "
                "%lld (no ground truth) of %lld voxels.\n",
                (long long)last_bin.rays_cast, (long long)last_nogt.rays_cast, (long long)last_bin.triangles,
                (long long)last_nogt.triangles, (long long)r_bin.active, (long long)r_nogt.active,
                (long long)out_grid.count());
    std::printf("Blocks bounds-tested one by one: %lld (.bin), %lld (no ground truth); evaluated voxel by voxel: %lld, "
                "%lld; voxels left to the scalar analytic test: %lld, %lld.\n",
                (long long)last_bin.blocks_tested, (long long)last_nogt.blocks_tested,
                (long long)last_bin.blocks_by_voxel, (long long)last_nogt.blocks_by_voxel,
                (long long)last_bin.voxels_analytic, (long long)last_nogt.voxels_analytic);
    if (warmup > 0)
      std::printf("First call (cold buffers, as a single-frame `ssc infer` pays it): F-TSDF %.3f ms, region .bin %.3f "
                  "ms, region without ground truth %.3f ms.\n",
                  first_tsdf * ms, first_bin * ms, first_nogt * ms);
    if (warmup > 0) {
      std::printf("First call's region .bin by stage:");
      for (size_t k = 0; k < std::size(kParts); ++k)
        if (first_tb.*(kParts[k].field) > 0) std::printf(" %s %.3f ms;", kParts[k].name, first_tb.*(kParts[k].field) * ms);
      std::printf("\n");
    }
    std::printf("Checksums (FNV-1a): F-TSDF %016llx, region .bin %016llx, region no ground truth %016llx.\n",
                (unsigned long long)h_tsdf, (unsigned long long)h_bin, (unsigned long long)h_nogt);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_preprocess: %s\n", e.what());
    return 1;
  }
  return 0;
}
