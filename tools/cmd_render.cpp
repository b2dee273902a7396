// ssc render: pictures of label volumes (ray-traced coloured voxels) and depth frames.
#include <algorithm>
#include <cstdio>
#include <memory>
#include <optional>
#include <sstream>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "ssc/render.h"

namespace {

struct Options {
  std::string labels, bin, out, view = "overview", depth, captions;
  std::vector<std::string> compare;
  int width = 640, height = 480;
  bool show_ceiling = false;
};

std::vector<std::string> split_captions(const std::string& s) {
  std::vector<std::string> out;
  if (s.empty()) return out;
  std::stringstream in(s);
  std::string item;
  while (std::getline(in, item, ',')) out.push_back(item);
  return out;
}

void run(const Options& o) {
  if (o.labels.empty() && o.depth.empty()) ssc::fail(o.out, "give --labels (voxels) or --depth (a depth frame)");
  if (o.width < 8 || o.height < 8 || o.width > 8192 || o.height > 8192) ssc::fail(o.out, "--width/--height must be 8..8192");
  std::vector<std::string> captions = split_captions(o.captions);
  std::vector<ssc::RgbImage> panels;
  std::vector<std::string> panel_captions;

  if (!o.labels.empty()) {
    std::vector<std::string> files = {o.labels};
    files.insert(files.end(), o.compare.begin(), o.compare.end());
    if (!captions.empty() && captions.size() != files.size())
      ssc::fail(o.out, "--captions has " + std::to_string(captions.size()) + " entries for " + std::to_string(files.size()) + " volumes");
    // The pose comes from --bin, else from a ground-truth .bin given as --labels.
    std::string bin_path = o.bin;
    if (bin_path.empty() && o.labels.size() > 4 && o.labels.compare(o.labels.size() - 4, 4, ".bin") == 0) bin_path = o.labels;
    std::optional<ssc::SceneBin> bin;
    if (!bin_path.empty()) bin = ssc::read_scene_bin_header(bin_path);
    if (o.view == "camera" && !bin) ssc::fail(o.out, "--view camera needs --bin (the camera pose)");
    // Every panel is read and checked before anything is rendered.
    std::vector<ssc::PictureLabels> vols;
    for (const std::string& f : files) {
      vols.push_back(ssc::load_picture_labels(f, bin_path));
      if (!(vols.back().labels.dims == vols.front().labels.dims))
        ssc::fail(f, "grid differs from that of " + files.front());
    }
    std::vector<bool> hidden(256, false);
    if (o.view == "overview" && !o.show_ceiling) hidden[1] = true;  // the ceiling would hide the room from above
    std::vector<ssc::VoxelMesh> meshes;
    for (const auto& v : vols) meshes.push_back(ssc::voxel_faces(v.labels, v.origin, v.voxel_size, hidden));
    const ssc::VoxelView view = o.view == "camera" ? ssc::camera_view(bin->pose, o.width, o.height)
                                                   : ssc::overview_view(meshes.front(), bin ? &bin->pose : nullptr, o.width, o.height);
    for (size_t i = 0; i < meshes.size(); ++i) {
      panels.push_back(ssc::render_voxels(meshes[i], ssc::sscnet_palette(), view));
      panel_captions.push_back(i < captions.size() ? captions[i] : "");
    }
  }
  if (!o.depth.empty()) {
    const ssc::DepthImage d = ssc::read_depth(o.depth);
    // The colour range spans the frame's valid depths.
    float lo = 1e30f, hi = 0;
    for (float v : d.metres)
      if (v > 0) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
    if (!(hi > lo)) lo = 0, hi = std::max(hi, 1.0f);
    ssc::RgbImage full = ssc::render_depth(d, lo, hi);
    // Nearest-neighbour resize to the panel size (the frame keeps its aspect when
    // --width/--height do, as with the defaults).
    ssc::RgbImage img(o.width, o.height);
    for (int y = 0; y < o.height; ++y)
      for (int x = 0; x < o.width; ++x) {
        const int sx = std::min(full.width - 1, int((x + 0.5) * full.width / o.width));
        const int sy = std::min(full.height - 1, int((y + 0.5) * full.height / o.height));
        std::copy_n(full.px(sx, sy), 3, img.px(x, y));
      }
    panels.push_back(std::move(img));
    char buf[96];
    std::snprintf(buf, sizeof buf, "depth %.2f - %.2f m", double(lo), double(hi));
    const size_t k = panels.size() - 1;
    panel_captions.push_back(k < captions.size() ? captions[k] : (o.captions.empty() && panels.size() == 1 ? "" : buf));
  }
  const ssc::RgbImage picture = panels.size() == 1 && panel_captions[0].empty() ? panels[0] : ssc::compose_panels(panels, panel_captions);
  ssc::write_png_rgb(o.out, picture);
}

ssc::tools::Command reg(
    "render", "Pictures of voxel label volumes (ray-traced, SSCNet colours) and depth frames", [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--labels", o->labels, "Label volume .npy (uint8, 12-class ids) or ground truth .bin");
      app.add_option("--compare", o->compare, "More volumes (predictions) drawn beside --labels with the same view");
      app.add_option("--captions", o->captions, "Comma-separated captions, one per panel");
      app.add_option("--bin", o->bin, "Ground truth .bin: camera pose and voxel origin (needed for --view camera)");
      app.add_option("--out", o->out, "Output PNG")->required();
      app.add_option("--view", o->view, "camera: from the depth camera; overview: from above and behind it")
          ->check(CLI::IsMember({"camera", "overview"}))
          ->default_val("overview");
      app.add_option("--width", o->width, "Panel width in pixels")->default_val(640);
      app.add_option("--height", o->height, "Panel height in pixels")->default_val(480);
      app.add_option("--depth", o->depth, "Depth PNG to draw as a colour map (alone or as one more panel)");
      app.add_flag("--show-ceiling", o->show_ceiling, "Draw the ceiling in the overview too");
      return [o] { run(*o); };
    });

}  // namespace
