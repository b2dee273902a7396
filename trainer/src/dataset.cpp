// Scene loading and per-run preprocessing (dataset.h).
#include "dataset.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "ssc/formats/error.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "ssc/visibility.h"

namespace fs = std::filesystem;

namespace ssc::train {

Scene load_scene(const std::string& bin_path, const std::string& png_path, const ModelSpec& spec, bool with_codes) {
  Scene s;
  s.name = fs::path(bin_path).stem().string();
  const SceneBin bin = read_scene_bin(bin_path);
  if (!(bin.labels.dims == kGrid240)) fail(bin_path, "ground truth is not on the 240x144x240 grid");
  const Intrinsics intr;
  const DepthImage depth = read_depth(png_path, DepthEncoding::sscnet_png, intr.width, intr.height);
  const DepthStats st = depth_stats(depth);
  if (st.zero_pixels >= int64_t(depth.width) * depth.height) fail(png_path, "depth image has no valid pixel");

  // The loss weights always come from SSCNet's own 240^3 F-TSDF (protocol 7).
  TsdfOptions o240;
  const TsdfResult t240 = compute_tsdf(depth, intr, bin.pose, bin.origin, o240);
  TsdfOptions om;
  om.dims = spec.input_grid;
  om.voxel_size = spec.input_voxel_size;
  om.truncation_voxels = spec.truncation_voxels;
  om.variant = spec.tsdf_variant;
  if (om.dims == o240.dims && om.voxel_size == o240.voxel_size && om.truncation_voxels == o240.truncation_voxels &&
      om.variant == o240.variant) {
    s.input = t240.tsdf;
  } else {
    s.input = compute_tsdf(depth, intr, bin.pose, bin.origin, om).tsdf;
  }
  const int factor = kGrid240.x / spec.output_grid.x;
  s.labels = scene_labels(bin.labels, factor, 4);
  s.block_tsdf = block_mean_tsdf(t240.unflipped, factor);
  for (float v : s.input.data)
    if (!std::isfinite(v)) fail(png_path, "F-TSDF has non-finite values");
  if (with_codes) s.eval_codes = compute_eval_codes(depth, intr, bin, spec.output_grid.x);
  return s;
}

Dataset load_dataset(const std::string& dir, const ModelSpec& spec, bool with_codes, int threads, bool report) {
  Dataset d;
  d.dir = dir;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) fail(dir, "not a directory");
  std::vector<std::string> bins;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && e.path().extension() == ".bin") bins.push_back(e.path().string());
  if (ec) fail(dir, "cannot list: " + ec.message());
  std::sort(bins.begin(), bins.end());
  if (bins.empty()) fail(dir, "holds no .bin scene files");
  std::vector<Scene> scenes(bins.size());
  std::vector<std::string> why(bins.size());
  Progress progress("loading " + fs::path(dir).filename().string(), int64_t(bins.size()), report);
  // Scenes are independent; each is computed by one thread (the TSDF code is
  // itself thread-count independent), so the result does not depend on threads.
#pragma omp parallel for schedule(dynamic, 1) num_threads(std::max(threads, 1)) if (threads > 1)
  for (int64_t i = 0; i < int64_t(bins.size()); ++i) {
    const std::string png = fs::path(bins[size_t(i)]).replace_extension(".png").string();
    try {
      if (!fs::exists(png)) fail(png, "missing depth image for " + fs::path(bins[size_t(i)]).filename().string());
      scenes[size_t(i)] = load_scene(bins[size_t(i)], png, spec, with_codes);
    } catch (const std::exception& e) {
      why[size_t(i)] = e.what();
    }
    progress.tick();
  }
  progress.finish();
  for (size_t i = 0; i < bins.size(); ++i) {
    if (!why[i].empty()) {
      d.skipped.push_back(why[i]);
      if (report) std::fprintf(stderr, "skipping scene: %s\n", why[i].c_str());
    } else {
      d.scenes.push_back(std::move(scenes[i]));
    }
  }
  if (d.scenes.empty()) fail(dir, "no usable scene (" + std::to_string(d.skipped.size()) + " skipped)");
  return d;
}

}  // namespace ssc::train
