// `ssc tsdf`: the F-TSDF of a depth frame, exactly as SSCNet computes it.
#include <cmath>
#include <cstdio>
#include <memory>
#include <sstream>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"

namespace {

struct Options {
  std::string depth, bin, pose, origin, intrinsics, depth_format, variant = "sscnet", grid = "240", out, unflipped_out;
  float voxel_size = 0, truncation = 0.24f;
  bool no_flip = false, no_clamp = false;
};

ssc::GridDims parse_grid(const std::string& s) {
  if (s == "240") return ssc::kGrid240;
  if (s == "60") return ssc::kGrid60;
  std::stringstream ss(s);
  std::string tok;
  std::vector<int> v;
  while (std::getline(ss, tok, ',')) {
    char* end = nullptr;
    const long n = std::strtol(tok.c_str(), &end, 10);
    if (tok.empty() || *end != '\0' || n < 1 || n > 2048) throw ssc::Error("--grid: '" + s + "' is not 240, 60 or X,Y,Z");
    v.push_back(int(n));
  }
  if (v.size() != 3) throw ssc::Error("--grid: '" + s + "' is not 240, 60 or X,Y,Z");
  return {v[0], v[1], v[2]};
}

void run(const Options& o) {
  if (o.bin.empty() && (o.pose.empty() || o.origin.empty()))
    throw ssc::Error("give --bin, or both --pose and --origin");
  ssc::TsdfOptions opt;
  opt.dims = parse_grid(o.grid);
  opt.voxel_size = o.voxel_size > 0 ? o.voxel_size : (opt.dims == ssc::kGrid60 ? 0.08f : 0.02f);
  if (!std::isfinite(o.voxel_size) || o.voxel_size < 0) throw ssc::Error("--voxel-size must be positive");
  if (!std::isfinite(o.truncation) || !(o.truncation > 0)) throw ssc::Error("--truncation must be positive (metres)");
  const long t = std::lround(o.truncation / opt.voxel_size);  // SSCNet: round(vox_margin / vox_unit)
  if (t < 1 || t > 255)
    throw ssc::Error("--truncation " + std::to_string(o.truncation) + " m is " + std::to_string(t) +
                     " voxels; it must be 1..255 voxels");
  opt.truncation_voxels = int(t);
  opt.variant = ssc::parse_tsdf_variant(o.variant);
  opt.flip = !o.no_flip;
  opt.clamp = !o.no_clamp;
  const ssc::DepthEncoding enc =
      o.depth_format.empty() ? ssc::guess_depth_encoding(o.depth) : ssc::parse_depth_encoding(o.depth_format);
  ssc::Intrinsics k;
  if (!o.intrinsics.empty()) k = ssc::parse_intrinsics("--intrinsics", o.intrinsics);

  ssc::Progress progress("tsdf", 3);
  const ssc::DepthImage depth = ssc::read_depth(o.depth, enc, k.width, k.height);
  ssc::Pose pose{};
  std::array<float, 3> origin{};
  if (!o.bin.empty()) {
    const ssc::SceneBin scene = ssc::read_scene_bin_header(o.bin);
    pose = scene.pose;
    origin = scene.origin;
  }
  if (!o.pose.empty()) pose = ssc::parse_pose("--pose", o.pose);
  if (!o.origin.empty()) origin = ssc::parse_origin("--origin", o.origin);
  progress.tick();
  const ssc::TsdfResult r = ssc::compute_tsdf(depth, k, pose, origin, opt);
  progress.tick();
  ssc::write_volume(o.out, r.tsdf);
  if (!o.unflipped_out.empty()) ssc::write_volume(o.unflipped_out, r.unflipped);
  progress.tick();
  progress.finish();
  int64_t occluded = 0, surface = 0;
  for (float v : r.unflipped.data) {
    occluded += v < 0;
    surface += v == 0;
  }
  std::printf("%s: float32 (%d, %d, %d) %s F-TSDF, voxel %.3f m, truncation %d voxels: %lld surface, %lld occluded\n",
              o.out.c_str(), opt.dims.z, opt.dims.y, opt.dims.x, o.variant.c_str(), double(opt.voxel_size),
              opt.truncation_voxels, static_cast<long long>(surface), static_cast<long long>(occluded));
}

ssc::tools::Command reg(
    "tsdf", "Compute the F-TSDF of a depth frame (SSCNet's, flip and clamps included) as a float32 .npy (z, y, x)",
    [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--depth", o->depth, "depth image (.png or .npy)")->required();
      app.add_option("--bin", o->bin, "SSCNet .bin giving the camera pose and voxel origin");
      app.add_option("--pose", o->pose, "camera-to-world pose: 16 (or 12) row-major numbers, or a file holding them");
      app.add_option("--origin", o->origin, "world min corner of voxel (0,0,0): x,y,z, or a file");
      app.add_option("--intrinsics", o->intrinsics, "fx,fy,cx,cy[,w,h] (default SSCNet's 518.8579,518.8579,320,240)");
      app.add_option("--depth-format", o->depth_format,
                     "sscnet (bit-rotated mm PNG), mm (plain mm PNG) or npy (float32 metres); default from the "
                     "extension: .npy -> npy, else sscnet");
      app.add_option("--variant", o->variant, "sscnet (untouched voxels -> 0.001) or edgenet (untouched -> 1)")
          ->default_val("sscnet");
      app.add_option("--grid", o->grid, "240 (240x144x240), 60 (60x36x60) or X,Y,Z")->default_val("240");
      app.add_option("--voxel-size", o->voxel_size, "metres (default 0.02 at 240, 0.08 at 60)");
      app.add_option("--truncation", o->truncation, "truncation margin in metres, rounded to voxels")
          ->default_val(0.24f);
      app.add_flag("--no-flip", o->no_flip, "write the unflipped TSDF instead of the F-TSDF");
      app.add_flag("--no-clamp", o->no_clamp, "drop the flip's 0.001 floor (as SGC does)");
      app.add_option("--unflipped-out", o->unflipped_out, "also write the unflipped TSDF here");
      app.add_option("--out", o->out, "output .npy")->required();
      return [o] { run(*o); };
    });

}  // namespace
