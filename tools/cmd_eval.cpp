// ssc eval: the field's SC/SSC metrics over a directory of predictions.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <set>

#include "command.h"
#include "ssc/eval.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/visibility.h"

namespace fs = std::filesystem;

namespace {

struct Options {
  std::string pred, gt, taxonomy, codes, json, csv, md, method, depth_dir;
  int rank = 4;
  bool pred_fine = false, no_check = false, quiet = false;
};

// Names (file stems) of the regular files in `dir` ending in `ext`, sorted.
std::set<std::string> stems(const std::string& dir, const std::string& ext, const char* what) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) ssc::fail(dir, std::string("is not a directory (") + what + ")");
  std::set<std::string> out;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file(ec)) continue;
    const std::string name = e.path().filename().string();
    if (name.size() > ext.size() && name.compare(name.size() - ext.size(), ext.size(), ext) == 0)
      out.insert(name.substr(0, name.size() - ext.size()));
  }
  if (ec) ssc::fail(dir, "cannot list the directory: " + ec.message());
  return out;
}

void run(const Options& o) {
  if (o.rank < 1 || o.rank > 4) ssc::fail("", "--rank must be 1..4");
  const ssc::Taxonomy tax = o.taxonomy.empty() ? ssc::Taxonomy::default_taxonomy() : ssc::Taxonomy::load(o.taxonomy);
  const int nc = tax.num_classes[size_t(o.rank)];
  if (nc < 2) ssc::fail(o.taxonomy.empty() ? "taxonomy" : o.taxonomy, "rank " + std::to_string(o.rank) + " has no classes");
  std::vector<std::string> names = tax.class_names[size_t(o.rank)];
  if (o.rank == 4 && o.taxonomy.empty() && nc == 12) names = ssc::paper_class_heads();

  const std::set<std::string> gts = stems(o.gt, ".bin", "--gt");
  const std::set<std::string> preds = stems(o.pred, ".npy", "--pred");
  if (gts.empty()) ssc::fail(o.gt, "holds no .bin ground truth");
  if (preds.empty()) ssc::fail(o.pred, "holds no .npy prediction");
  for (const std::string& p : preds)
    if (!gts.count(p)) ssc::fail((fs::path(o.pred) / (p + ".npy")).string(), "has no ground truth " + p + ".bin in " + o.gt);
  for (const std::string& g : gts)
    if (!preds.count(g)) ssc::fail((fs::path(o.gt) / (g + ".bin")).string(), "has no prediction " + g + ".npy in " + o.pred);
  const std::string depth_dir = o.depth_dir.empty() ? o.gt : o.depth_dir;

  // Everything is read and checked before anything is written. First the cheap
  // checks of every scene (partner files, prediction shapes and ids), so a bad
  // file fails at once rather than after the masks of the scenes before it.
  const int pred_classes = o.pred_fine ? tax.num_classes[4] : nc;
  std::vector<ssc::LabelVolume> predictions;
  predictions.reserve(gts.size());
  for (const std::string& name : gts) {
    const std::string pred_path = (fs::path(o.pred) / (name + ".npy")).string();
    std::error_code ec;
    if (!o.codes.empty()) {
      const std::string code_path = (fs::path(o.codes) / (name + ".npy")).string();
      if (!fs::exists(code_path, ec)) ssc::fail(code_path, "missing: no mask codes for ground truth " + name + ".bin");
    } else {
      const std::string depth_path = (fs::path(depth_dir) / (name + ".png")).string();
      if (!fs::exists(depth_path, ec))
        ssc::fail((fs::path(o.gt) / (name + ".bin")).string(), "has no depth frame " + depth_path + " (or give --codes)");
    }
    ssc::LabelVolume pred = ssc::read_label_volume(pred_path, ssc::kGrid60);
    for (size_t i = 0; i < pred.data.size(); ++i) {
      if (pred.data[i] >= pred_classes)
        ssc::fail(pred_path, "class id " + std::to_string(pred.data[i]) + " at voxel " + std::to_string(i) +
                                 " is outside 0.." + std::to_string(pred_classes - 1) +
                                 (o.pred_fine ? " (fine classes)" : " (rank " + std::to_string(o.rank) + " classes)"));
      if (o.pred_fine) pred.data[i] = tax.cast(pred.data[i], o.rank);
    }
    predictions.push_back(std::move(pred));
  }

  std::vector<ssc::SceneCounts> scores;
  scores.reserve(gts.size());
  const ssc::Intrinsics in;
  ssc::Progress progress("eval", int64_t(gts.size()), !o.quiet);
  size_t k = 0;
  for (const std::string& name : gts) {
    const std::string bin_path = (fs::path(o.gt) / (name + ".bin")).string();
    const ssc::SceneBin scene = ssc::read_scene_bin(bin_path);
    if (!(scene.labels.dims == ssc::kGrid240)) ssc::fail(bin_path, "ground truth is not 240x144x240");
    ssc::FloatVolume codes;
    if (!o.codes.empty()) {
      codes = ssc::read_float_volume((fs::path(o.codes) / (name + ".npy")).string(), ssc::kGrid60);
    } else {
      const std::string depth_path = (fs::path(depth_dir) / (name + ".png")).string();
      const ssc::DepthImage depth = ssc::read_depth(depth_path, ssc::DepthEncoding::sscnet_png, in.width, in.height);
      ssc::MaskOptions mo;
      mo.name = depth_path;
      if (o.no_check) mo.min_room_agreement = 0;
      codes = ssc::compute_eval_codes(depth, in, scene, 60, mo);
    }
    // Ground truth at 60: 36 -> 12, SSCNet's downsampling, 255 -> 0, then the rank.
    ssc::LabelVolume fine = scene.labels;
    ssc::map36to12_inplace(fine);
    ssc::LabelVolume gt = ssc::downsample_labels(fine, 4);
    for (uint8_t& l : gt.data) {
      if (l == 255) l = 0;
      if (l >= tax.num_classes[4]) ssc::fail(bin_path, "ground-truth class " + std::to_string(l) + " is outside the taxonomy");
      l = tax.cast(l, o.rank);
    }
    scores.push_back(ssc::score_scene(name, predictions[k], gt, codes, nc));
    ssc::LabelVolume().data.swap(predictions[k].data);  // free as we go
    ++k;
    progress.tick();
  }
  progress.finish();

  const ssc::EvalSummary summary = ssc::summarize(scores, names);
  const std::string method = o.method.empty() ? fs::path(o.pred).filename().string() : o.method;
  const std::string md = ssc::format_markdown(summary, method.empty() ? "prediction" : method);
  if (!o.json.empty()) ssc::write_file_atomic(o.json, ssc::format_json(summary, method));
  if (!o.csv.empty()) ssc::write_file_atomic(o.csv, ssc::format_csv(summary, method));
  if (!o.md.empty()) ssc::write_file_atomic(o.md, md);
  std::fputs(md.c_str(), stdout);
}

ssc::tools::Command reg(
    "eval", "Score 60x36x60 predictions against SSCNet ground truth (SC prec./recall/IoU, per-class SSC IoU, mIoU)",
    [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--pred", o->pred, "Directory of predictions NAME.npy (uint8 60x36x60 grid, array shape (z,y,x) = (60,36,60))")
          ->required();
      app.add_option("--gt", o->gt, "Directory of ground truth NAME.bin (and, unless --codes, depth NAME.png)")->required();
      app.add_option("--rank", o->rank, "Taxonomy rank: 4 = the 12 fine classes, 1..3 = coarse ranks")
          ->check(CLI::Range(1, 4))
          ->default_val(4);
      app.add_option("--taxonomy", o->taxonomy, "Taxonomy file (default: the CGS taxonomy 12 -> 6 -> 3 -> 2)");
      app.add_option("--codes", o->codes, "Directory of 60x36x60 float32 mask codes NAME.npy (default: computed from the depth)");
      app.add_option("--depth-dir", o->depth_dir, "Directory of depth NAME.png (default: --gt)");
      app.add_flag("--pred-fine", o->pred_fine, "Predictions hold fine (rank-4) ids: cast them to --rank");
      app.add_option("--json", o->json, "Write every number as JSON");
      app.add_option("--csv", o->csv, "Write the summary and per-scene values as CSV");
      app.add_option("--md", o->md, "Write the Markdown table (also printed)");
      app.add_option("--method", o->method, "Row label in the table (default: the --pred folder name)");
      app.add_flag("--no-match-check", o->no_check, "Do not refuse depth frames that do not fall into the room");
      app.add_flag("--quiet", o->quiet, "No progress bar");
      return [o] { run(*o); };
    });

}  // namespace
