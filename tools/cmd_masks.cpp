// ssc masks: SSCNet's per-voxel evaluation codes of one frame, by ray casting.
#include <cstdio>
#include <memory>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "ssc/visibility.h"

namespace {

struct Options {
  std::string depth, bin, out, encoding = "sscnet";
  int res = 60;
  float edge_relative = 0.05f;
  bool no_check = false, quiet = false;
};

void run(const Options& o) {
  const ssc::SceneBin scene = ssc::read_scene_bin(o.bin);
  const ssc::Intrinsics in;
  const ssc::DepthImage depth = ssc::read_depth(o.depth, ssc::parse_depth_encoding(o.encoding), in.width, in.height);
  ssc::MaskOptions mo;
  mo.name = o.depth;
  mo.edge_relative = o.edge_relative;
  if (o.no_check) mo.min_room_agreement = 0;
  const ssc::FloatVolume codes = ssc::compute_eval_codes(depth, in, scene, o.res, mo);
  ssc::write_volume(o.out, codes);
  if (!o.quiet) {
    if (o.res == scene.labels.dims.x) {
      const auto n = ssc::count_codes(codes);
      std::printf("%s: %dx%dx%d codes; surface %lld, free %lld, occluded %lld, missing depth %lld, out of view %lld, "
                  "outside room %lld, above ceiling %lld\n",
                  o.out.c_str(), codes.dims.x, codes.dims.y, codes.dims.z, (long long)n[0], (long long)n[1],
                  (long long)n[2], (long long)n[3], (long long)n[4], (long long)n[5], (long long)n[6]);
    } else {
      std::printf("%s: %dx%dx%d block-mean codes (float32)\n", o.out.c_str(), codes.dims.x, codes.dims.y, codes.dims.z);
    }
  }
}

ssc::tools::Command reg(
    "masks", "Evaluation codes per voxel (surface 0, free 1, occluded -1, no depth -2, out of view -3, outside room -4, above ceiling -5)",
    [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--depth", o->depth, "Depth PNG of the frame")->required();
      app.add_option("--bin", o->bin, "Ground-truth .bin of the frame (pose, origin, room)")->required();
      app.add_option("--out", o->out, "Output .npy: float32 (z, y, x) codes")->required();
      app.add_option("--res", o->res, "240: the codes; 60: their mean over each 4^3 block (SSCNet's _vol_d4)")
          ->check(CLI::IsMember({240, 60}))
          ->default_val(60);
      app.add_option("--depth-encoding", o->encoding, "sscnet (default), mm or npy")->default_val("sscnet");
      app.add_option("--edge-relative", o->edge_relative,
                     "Depth discontinuity threshold: neighbours farther apart than this share of the depth (+1 cm) are not joined")
          ->check(CLI::Range(0.0f, 10.0f))
          ->default_val(0.05f);
      app.add_flag("--no-match-check", o->no_check, "Do not refuse a depth frame that does not fall into the room");
      app.add_flag("--quiet", o->quiet, "Print nothing on success");
      return [o] { run(*o); };
    });

}  // namespace
