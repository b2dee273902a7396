// A frame as `ssc infer --policy frustum` runs it, over and over on one NYU
// frame: the F-TSDF, the region (without ground truth, as `--pose/--origin`;
// or from the .bin's room with --bin), then the forward pass. Each frame's
// forward evicts what the preprocessing left in the caches, as between two
// frames of `ssc infer`; bench_preprocess times the preprocessing alone.
//
//   build/bin/bench_frame [--sample DIR] [--frame NAME] [--model M.sscm] [--frames N] [--warmup N]
//                         [--threads T] [--bin] [--dense] [--json]
//
// Prints the medians (and min/max) of the three stages' wall times and
// preprocessing / (preprocessing + forward), issue 5's "under 10% of a frame"
// for the Real-Time models. The plan is cached (the same frame every time:
// a new frame's region would also build a new plan, which only lengthens
// the forward). --dense: the F-TSDF and a dense forward, no region.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <string>
#include <vector>

#include "bench_common.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"

using namespace ssc;
using Clock = std::chrono::steady_clock;

namespace {

double ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

}  // namespace

int main(int argc, char** argv) {
  std::string dir = bench::find_sample(), frame = "NYU0001_0000", model_path;
  int frames = 200, warmup = 5, threads = 2;
  bool with_bin = false, dense = false, json = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_frame: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--sample") dir = next();
    else if (a == "--frame") frame = next();
    else if (a == "--model") model_path = next();
    else if (a == "--frames") frames = std::max(1, std::atoi(next().c_str()));
    else if (a == "--warmup") warmup = std::max(0, std::atoi(next().c_str()));
    else if (a == "--threads") threads = std::max(1, std::atoi(next().c_str()));
    else if (a == "--bin") with_bin = true;
    else if (a == "--dense") dense = true;
    else if (a == "--json") json = true;
    else {
      std::fprintf(stderr, "bench_frame: unknown argument '%s'\n", a.c_str());
      return 2;
    }
  }
  if (model_path.empty()) model_path = bench::find_model();
  try {
    omp_set_num_threads(threads);
    const Model model = Model::load(model_path);
    const ModelInfo& info = model.info();
    if (info.input_grid.count() <= 0) fail(model_path, "has no input grid in its metadata");
    TsdfOptions topt;  // as ssc infer sets it
    topt.dims = info.input_grid;
    topt.voxel_size = info.input_voxel_size;
    topt.truncation_voxels = info.truncation_voxels;
    topt.variant = info.tsdf_variant;
    const std::string png = dir + "/" + frame + ".png";
    const DepthImage depth = read_depth(png, DepthEncoding::sscnet_png, 640, 480);
    const SceneBin scene = read_scene_bin(dir + "/" + frame + ".bin");
    const Intrinsics intr;
    FrustumOptions fo;
    fo.output_grid = model.output_grid(info.input_grid);
    fo.mask.name = png;
    RunOptions ro;
    ro.policy = dense ? Policy::dense : Policy::frustum;
    ro.threads = threads;
    Workspace ws;
    TsdfResult tsdf;
    const GridDims g = topt.dims;
    std::vector<double> t_tsdf, t_region, t_forward;
    double active = 1.0;
    const int total = warmup + frames;
    for (int f = 0; f < total; ++f) {
      const Clock::time_point t0 = Clock::now();
      compute_tsdf_into(tsdf, depth, intr, scene.pose, scene.origin, topt);
      const Clock::time_point t1 = Clock::now();
      FrustumRegion region;
      if (!dense) {
        region = with_bin ? frustum_region(depth, intr, scene, fo) : frustum_region(depth, intr, scene.pose, scene.origin, fo);
        ro.region = &region.mask;
        active = region.active_fraction();
      }
      const Clock::time_point t2 = Clock::now();
      model.run(tsdf.tsdf.data, {g.z, g.y, g.x}, ws, ro);
      const Clock::time_point t3 = Clock::now();
      ro.region = nullptr;
      if (f >= warmup) t_tsdf.push_back(ms(t0, t1)), t_region.push_back(ms(t1, t2)), t_forward.push_back(ms(t2, t3));
      if (!json && (f % 20 == 19 || f + 1 == total)) std::fprintf(stderr, "\rbench_frame: frame %d/%d", f + 1, total);
    }
    if (!json) std::fprintf(stderr, "\n");
    const double a = bench::median(t_tsdf), b = bench::median(t_region), c = bench::median(t_forward);
    const double fraction = (a + b) / (a + b + c);
    char when[64];
    const std::time_t now = std::time(nullptr);
    std::strftime(when, sizeof when, "%Y-%m-%d %H:%M:%S UTC", std::gmtime(&now));
    const char* region_name = dense ? "none (dense)" : with_bin ? "with the .bin" : "without ground truth";
    if (json) {
      std::printf("{\"frame\": \"%s\", \"model\": \"%s\", \"arch\": \"%s\", \"policy\": \"%s\", \"region\": \"%s\", "
                  "\"active_fraction\": %.5f, \"threads\": %d, \"frames\": %d, \"date\": \"%s\", \"tsdf_ms\": %.4f, "
                  "\"region_ms\": %.4f, \"forward_ms\": %.4f, \"preprocessing_fraction\": %.5f}\n",
                  frame.c_str(), model_path.c_str(), info.arch.c_str(), dense ? "dense" : "frustum", region_name, active,
                  threads, frames, when, a, b, c, fraction);
      return 0;
    }
    std::printf("## bench_frame: %s, %s (%s), %s policy, region %s (%.2f%% of the output grid)\n\n", frame.c_str(),
                model_path.c_str(), info.arch.c_str(), dense ? "dense" : "frustum", region_name, 100 * active);
    std::printf("%s; %d threads; %d frames after %d warm-up, medians (min..max)\n\n", when, threads, frames, warmup);
    std::printf("| stage | ms |\n|---|---:|\n");
    const auto row = [](const char* name, const std::vector<double>& v) {
      std::printf("| %s | %.3f (%.3f..%.3f) |\n", name, bench::median(v), *std::min_element(v.begin(), v.end()),
                  *std::max_element(v.begin(), v.end()));
    };
    row("F-TSDF", t_tsdf);
    if (!dense) row("region", t_region);
    row("forward", t_forward);
    std::printf("\nPreprocessing (F-TSDF + region) / (preprocessing + forward): %.1f%%\n", 100 * fraction);
  } catch (const Error& e) {
    std::fprintf(stderr, "bench_frame: %s\n", e.what());
    return 1;
  }
  return 0;
}
