// `ssc infer`: depth frame(s) -> F-TSDF on the model's grid -> network ->
// refinement -> 60x36x60 uint8 labels ready for `ssc eval`. See docs/infer.md.
#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <set>
#include <sstream>

#include "cli_util.h"
#include "command.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/frustum.h"
#include "ssc/render.h"

namespace fs = std::filesystem;

namespace {

using ssc::tools::float_array;
using ssc::tools::parse_ranks;

struct Options {
  std::string model, depth, bin, pose, origin, intrinsics, depth_format, policy = "dense", precision = "fp32", ranks, out,
      logits, render, codes;
  int threads = 0;
  bool include_free = false, direct = false, no_match_check = false, quiet = false;
};

// One frame to infer: where its inputs are and where its outputs go.
struct Frame {
  std::string name, depth, bin, out, logits, render, codes;
};

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() > suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Stems of the regular files in `dir` ending in `ext`, sorted.
std::set<std::string> stems(const std::string& dir, const std::string& ext) {
  std::set<std::string> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file(ec)) continue;
    const std::string name = e.path().filename().string();
    if (ends_with(name, ext)) out.insert(name.substr(0, name.size() - ext.size()));
  }
  if (ec) ssc::fail(dir, "cannot list the directory: " + ec.message());
  return out;
}

void make_dir(const std::string& dir, const char* what) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!fs::is_directory(dir, ec)) ssc::fail(dir, std::string("cannot create the ") + what + " directory");
}

// The region of codes file `path` (ssc::Error naming it when it is not one).
ssc::FrustumRegion region_from_codes(const std::string& path, const ssc::FloatVolume& codes, const Options& o) {
  ssc::FrustumOptions fo;
  fo.output_grid = ssc::kGrid60;  // the only output grid ssc infer takes
  fo.include_free = o.include_free;
  fo.mask.name = path;
  return ssc::frustum_region_from_codes(codes, fo);
}
void check_codes(const std::string& path, const Options& o) {
  region_from_codes(path, ssc::read_float_volume(path, ssc::kGrid60), o);
}

// Everything shared by the frames of one command: the model, loaded once, one
// workspace and one F-TSDF buffer reused frame after frame.
class Inferer {
 public:
  explicit Inferer(const Options& o) : o_(o), model_(ssc::Model::load(o.model)) {
    const ssc::ModelInfo& info = model_.info();
    if (info.input_grid.count() <= 0) ssc::fail(o.model, "has no input grid in its metadata");
    if (model_.input_channels() != 1)
      ssc::fail(o.model, "takes " + std::to_string(model_.input_channels()) + " input channels; ssc infer feeds one F-TSDF channel");
    out_grid_ = model_.output_grid(info.input_grid);
    if (!(out_grid_ == ssc::kGrid60))
      ssc::fail(o.model, "predicts a " + ssc::dims_text(out_grid_) +
                             " grid; ssc infer writes the 60x36x60 grid ssc eval scores");
    topt_.dims = info.input_grid;
    topt_.voxel_size = info.input_voxel_size;
    topt_.truncation_voxels = info.truncation_voxels;
    topt_.variant = info.tsdf_variant;
    ro_.policy = ssc::parse_policy(o.policy);
    ro_.precision = ssc::parse_precision(o.precision);
    ro_.winograd = !o.direct;
    ro_.ranks = parse_ranks(o.ranks);
    ro_.threads = o.threads;
    ro_.labels = true;
    if (!o.intrinsics.empty()) {
      intr_ = ssc::parse_intrinsics("--intrinsics", o.intrinsics);
      size_from_depth_ = intr_.width <= 0 || intr_.height <= 0;
    }
    if (!o.pose.empty()) pose_ = ssc::parse_pose("--pose", o.pose);
    if (!o.origin.empty()) origin_ = ssc::parse_origin("--origin", o.origin);
  }

  ssc::Policy policy() const { return ro_.policy; }
  const ssc::Model& model() const { return model_; }

  struct Result {
    double active_fraction = 1.0, tsdf_s = 0, region_s = 0, forward_s = 0;
  };

  Result infer(const Frame& f) {
    using clock = std::chrono::steady_clock;
    Result res;
    const ssc::DepthEncoding enc =
        o_.depth_format.empty() ? ssc::guess_depth_encoding(f.depth) : ssc::parse_depth_encoding(o_.depth_format);
    const ssc::DepthImage depth =
        ssc::read_depth(f.depth, enc, size_from_depth_ ? 0 : intr_.width, size_from_depth_ ? 0 : intr_.height);
    ssc::Intrinsics intr = intr_;
    if (size_from_depth_) intr.width = depth.width, intr.height = depth.height;
    if (ssc::depth_stats(depth).zero_pixels >= int64_t(depth.width) * depth.height)
      ssc::fail(f.depth, "depth image has no valid pixel");

    // Camera and voxel origin: from the .bin, else --pose/--origin. The frustum
    // policy with a .bin needs its labels (the room), unless the region comes
    // from codes computed earlier (--codes); otherwise the header does.
    const bool frustum = ro_.policy == ssc::Policy::frustum;
    const bool need_room = frustum && !f.bin.empty() && f.codes.empty();
    ssc::SceneBin scene;
    if (!f.bin.empty()) scene = need_room ? ssc::read_scene_bin(f.bin) : ssc::read_scene_bin_header(f.bin);
    else scene.pose = pose_, scene.origin = origin_;
    // Read, like the .bin, before the clock starts.
    ssc::FloatVolume codes;
    if (frustum && !f.codes.empty()) codes = ssc::read_float_volume(f.codes, out_grid_);

    auto t0 = clock::now();
    try {
      ssc::compute_tsdf_into(tsdf_, depth, intr, scene.pose, scene.origin, topt_);
    } catch (const ssc::Error& e) {
      ssc::fail(f.depth, e.what());
    }
    for (float v : tsdf_.tsdf.data)
      if (!std::isfinite(v)) ssc::fail(f.depth, "F-TSDF has non-finite values");
    auto t1 = clock::now();
    res.tsdf_s = std::chrono::duration<double>(t1 - t0).count();

    ssc::FrustumRegion region;
    if (frustum) {
      ssc::FrustumOptions fo;
      fo.output_grid = out_grid_;
      fo.include_free = o_.include_free;
      fo.mask.name = f.depth;
      if (o_.no_match_check) fo.mask.min_room_agreement = 0;
      if (!f.codes.empty()) region = region_from_codes(f.codes, codes, o_);
      else if (need_room) region = ssc::frustum_region(depth, intr, scene, fo);
      else region = ssc::frustum_region(depth, intr, scene.pose, scene.origin, fo);
      ro_.region = &region.mask;
      res.active_fraction = region.active_fraction();
    }
    auto t2 = clock::now();
    res.region_s = std::chrono::duration<double>(t2 - t1).count();

    const ssc::GridDims g = topt_.dims;
    try {
      model_.run(tsdf_.tsdf.data, {g.z, g.y, g.x}, ws_, ro_);
    } catch (const ssc::Error& e) {
      ro_.region = nullptr;
      ssc::fail(f.depth, e.what());
    }
    ro_.region = nullptr;  // `region` dies with this call
    res.forward_s = std::chrono::duration<double>(clock::now() - t2).count();

    // ssc eval takes class ids only: voxels outside the evaluated region (255 in
    // frustum runs) are written as empty (0); eval never scores them.
    ssc::LabelVolume labels = ws_.labels();
    for (auto& v : labels.data)
      if (v == 255) v = 0;
    ssc::write_volume(f.out, labels);
    if (!f.logits.empty()) {
      const ssc::OutputView fine = ws_.output("fine");
      ssc::write_npy(f.logits, float_array(fine.shape, fine.values));
    }
    if (!f.render.empty()) render(f.render, labels, scene);
    return res;
  }

 private:
  void render(const std::string& path, const ssc::LabelVolume& labels, const ssc::SceneBin& scene) const {
    std::vector<bool> hidden(256, false);
    hidden[1] = true;  // the ceiling would hide the room from above
    const float voxel = 0.02f * float(ssc::kGrid240.x) / float(out_grid_.x);
    const ssc::VoxelMesh mesh = ssc::voxel_faces(labels, scene.origin, voxel, hidden);
    const ssc::VoxelView view = mesh.triangles.empty() ? ssc::camera_view(scene.pose, 640, 480)
                                                       : ssc::overview_view(mesh, &scene.pose, 640, 480);
    ssc::write_png_rgb(path, ssc::render_voxels(mesh, ssc::sscnet_palette(), view));
  }

  const Options& o_;
  ssc::Model model_;
  ssc::GridDims out_grid_{};
  ssc::TsdfOptions topt_;
  ssc::RunOptions ro_;
  ssc::Intrinsics intr_;
  bool size_from_depth_ = false;
  ssc::Pose pose_{};
  std::array<float, 3> origin_{};
  ssc::Workspace ws_;
  ssc::TsdfResult tsdf_;
};

// Directory mode: every NAME.png (NAME.npy with --depth-format npy) in `dir`
// with its NAME.bin; a file without its partner is an error before any work.
std::vector<Frame> directory_frames(const Options& o) {
  const std::string ext = o.depth_format == "npy" ? ".npy" : ".png";
  std::error_code ec;
  if (ext == ".npy" && fs::exists(o.out, ec) && fs::equivalent(o.out, o.depth, ec))
    ssc::fail(o.out, "is the --depth directory: NAME.npy predictions would overwrite the NAME.npy depth frames");
  const std::set<std::string> depths = stems(o.depth, ext);
  const std::set<std::string> bins = stems(o.depth, ".bin");
  if (depths.empty()) ssc::fail(o.depth, "holds no " + ext + " depth frame");
  for (const std::string& d : depths)
    if (!bins.count(d)) ssc::fail((fs::path(o.depth) / (d + ext)).string(), "has no ground truth " + d + ".bin beside it");
  for (const std::string& b : bins)
    if (!depths.count(b)) ssc::fail((fs::path(o.depth) / (b + ".bin")).string(), "has no depth frame " + b + ext + " beside it");
  std::vector<Frame> frames;
  for (const std::string& n : depths) {
    Frame f;
    f.name = n;
    f.depth = (fs::path(o.depth) / (n + ext)).string();
    f.bin = (fs::path(o.depth) / (n + ".bin")).string();
    f.out = (fs::path(o.out) / (n + ".npy")).string();
    if (!o.logits.empty()) f.logits = (fs::path(o.logits) / (n + ".npy")).string();
    if (!o.render.empty()) f.render = (fs::path(o.render) / (n + ".png")).string();
    if (!o.codes.empty()) {
      f.codes = (fs::path(o.codes) / (n + ".npy")).string();
      if (!fs::is_regular_file(f.codes, ec)) ssc::fail(f.codes, "missing: no mask codes for frame " + f.depth);
      check_codes(f.codes, o);  // now, rather than after the frames before it
    }
    // Headers are cheap: a corrupt .bin fails now rather than after the frames before it.
    ssc::read_scene_bin_header(f.bin);
    frames.push_back(f);
  }
  return frames;
}

void run(const Options& o) {
  if (o.threads < 0 || o.threads > 1024) throw ssc::Error("--threads must be 0 (default) to 1024");
  if (!o.depth_format.empty()) ssc::parse_depth_encoding(o.depth_format);  // fail early on a bad name
  ssc::parse_policy(o.policy);
  if (ssc::parse_precision(o.precision) == ssc::Precision::bf16 && !ssc::bf16_supported())
    throw ssc::Error("--precision bf16: this CPU (or SSC_ISA) has no AVX512_BF16; use fp32");
  parse_ranks(o.ranks);
  if (o.threads > 0) omp_set_num_threads(o.threads);  // F-TSDF and codes too (their results do not depend on it)
  std::error_code ec;
  const bool dir_mode = fs::is_directory(o.depth, ec);
  if (!dir_mode && !fs::exists(o.depth, ec)) ssc::fail(o.depth, "no such file or directory");
  if (o.include_free && o.policy != "frustum") throw ssc::Error("--include-free is only used with --policy frustum");
  if (!o.codes.empty() && o.policy != "frustum") throw ssc::Error("--codes is only used with --policy frustum");
  if (!o.codes.empty()) {
    if (dir_mode && !fs::is_directory(o.codes, ec))
      ssc::fail(o.codes, fs::exists(o.codes, ec) ? "is not a directory: with a --depth directory, --codes is a directory of NAME.npy"
                                                 : "no such directory");
    if (!dir_mode && fs::is_directory(o.codes, ec))
      ssc::fail(o.codes, "is a directory: for one frame, --codes is one .npy file");
    // The outputs must not overwrite the codes (the same file, or the same directory of NAME.npy).
    for (const std::string* out : {&o.out, &o.logits})
      if (!out->empty() && fs::exists(*out, ec) && fs::equivalent(*out, o.codes, ec))
        ssc::fail(*out, "is the --codes " + std::string(dir_mode ? "directory" : "file") + ": the output would overwrite the codes");
  }

  std::vector<Frame> frames;
  if (dir_mode) {
    if (!o.bin.empty() || !o.pose.empty() || !o.origin.empty())
      ssc::fail(o.depth, "is a directory: each NAME.png takes its camera from NAME.bin; --bin/--pose/--origin are for one frame");
    frames = directory_frames(o);
  } else {
    if (o.bin.empty() == (o.pose.empty() || o.origin.empty()))
      ssc::fail(o.depth, o.bin.empty() ? "needs --bin B.bin or both --pose and --origin"
                                       : "give either --bin or --pose/--origin, not both");
    if (!o.bin.empty() && (!o.pose.empty() || !o.origin.empty()))
      ssc::fail(o.depth, "give either --bin or --pose/--origin, not both");
    Frame f;
    f.name = fs::path(o.depth).stem().string();
    f.depth = o.depth;
    f.bin = o.bin;
    f.out = o.out;
    f.logits = o.logits;
    f.render = o.render;
    f.codes = o.codes;
    frames.push_back(f);
  }

  Inferer inf(o);
  if (dir_mode) {
    make_dir(o.out, "--out");
    if (!o.logits.empty()) make_dir(o.logits, "--logits");
    if (!o.render.empty()) make_dir(o.render, "--render");
  }
  ssc::Progress progress("infer", int64_t(frames.size()), !o.quiet);
  double sum_fraction = 0, sum_tsdf = 0, sum_region = 0, sum_forward = 0;
  for (const Frame& f : frames) {
    const Inferer::Result r = inf.infer(f);
    sum_fraction += r.active_fraction;
    sum_tsdf += r.tsdf_s;
    sum_region += r.region_s;
    sum_forward += r.forward_s;
    progress.tick();
  }
  progress.finish();
  if (o.quiet) return;
  const double n = double(frames.size());
  const int threads = o.threads > 0 ? o.threads : omp_get_max_threads();
  std::printf("%s: %zu frame(s), %s, %s policy, %s, %d thread(s)", o.out.c_str(), frames.size(),
              inf.model().info().arch.c_str(), ssc::policy_name(inf.policy()), o.precision.c_str(), threads);
  if (inf.policy() == ssc::Policy::frustum) std::printf(", region %.2f%% of the output grid (mean)", 100.0 * sum_fraction / n);
  std::printf("; per frame: F-TSDF %.3f s", sum_tsdf / n);
  if (inf.policy() == ssc::Policy::frustum) std::printf(", region %.3f s", sum_region / n);
  std::printf(", forward %.3f s\n", sum_forward / n);
}

ssc::tools::Command reg(
    "infer", "Depth frame(s) -> F-TSDF -> network -> refined 60x36x60 labels (.npy) for ssc eval", [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--model", o->model, "frozen model (.sscm)")->required();
      app.add_option("--depth", o->depth, "depth frame, or a directory of NAME.png + NAME.bin pairs")->required();
      app.add_option("--bin", o->bin, "ground truth .bin of the frame: camera pose, voxel origin (and the room, for frustum)");
      app.add_option("--pose", o->pose, "camera-to-world pose without a .bin: 16 or 12 numbers, or a file holding them");
      app.add_option("--origin", o->origin, "world position of the grid's min corner without a .bin: 3 numbers or a file");
      app.add_option("--intrinsics", o->intrinsics, "fx,fy,cx,cy[,w,h] (default: NYU's, 640x480)");
      app.add_option("--depth-format", o->depth_format, "sscnet, mm or npy (default: npy for .npy files, else sscnet)");
      app.add_option("--policy", o->policy, "dense or frustum (only the voxels the evaluated region needs)")->default_val("dense");
      app.add_option("--precision", o->precision, "fp32 (default) or bf16: 16/32/64-channel convs in bfloat16 (AVX512_BF16)");
      app.add_flag("--direct", o->direct, "fp32 3x3x3 convs summed directly, not as Winograd F(2x2x2,3x3x3) (labels may differ at ties)");
      app.add_option("--codes", o->codes,
                     "frustum: the region from evaluation codes computed earlier (ssc masks --res 60: float32 (60, 36, 60)) "
                     "instead of from the .bin's room; with a --depth directory, a directory of NAME.npy (as ssc eval --codes)");
      app.add_flag("--include-free", o->include_free, "frustum with a .bin or --codes: also the all-free blocks eval does not score");
      app.add_option("--ranks", o->ranks, "coarse ranks used by the refinement, e.g. 1,2,3 or none (default: all the model has)");
      app.add_option("--threads", o->threads, "OpenMP threads (default: all); labels are the same for any value");
      app.add_option("--out", o->out, "labels, uint8 .npy (60, 36, 60); with a --depth directory, the output directory")->required();
      app.add_option("--logits", o->logits, "also the fine logits, float32 .npy (12, 60, 36, 60) (a directory in directory mode)");
      app.add_option("--render", o->render, "also a picture of the labels, PNG (a directory in directory mode)");
      app.add_flag("--no-match-check", o->no_match_check, "frustum with a .bin: do not refuse a depth frame that does not fall into its room (with --codes, ssc masks made that check)");
      app.add_flag("--quiet", o->quiet, "no progress bar and no summary");
      return [o] { run(*o); };
    });

}  // namespace
