#include "ssc/eval.h"

#include <cmath>
#include <cstdio>
#include <limits>
#include <sstream>

#include "ssc/formats/error.h"

namespace ssc {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double ratio_or_nan(int64_t num, int64_t den) { return den > 0 ? double(num) / double(den) : kNaN; }

std::string json_number(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

std::string csv_field(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string out = "\"";
  for (char c : s) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

std::string pct(double v) {
  if (!std::isfinite(v)) return "-";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", 100.0 * v);
  return buf;
}

std::string csv_number(double v) {
  if (!std::isfinite(v)) return "";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.6f", v);
  return buf;
}

}  // namespace

const std::vector<std::string>& paper_class_heads() {
  static const std::vector<std::string> heads = {"empty", "ceil.", "floor", "wall",  "win.",  "chair",
                                                 "bed",   "sofa",  "table", "tv",    "furn.", "objs."};
  return heads;
}

SceneCounts score_scene(const std::string& name, const LabelVolume& pred, const LabelVolume& gt,
                        const FloatVolume& codes, int num_classes) {
  if (num_classes < 2 || num_classes > 255) fail(name, "number of classes must be 2..255, got " + std::to_string(num_classes));
  if (!(pred.dims == gt.dims)) fail(name, "prediction is " + dims_text(pred.dims) + " but the ground truth is " + dims_text(gt.dims));
  if (!(codes.dims == gt.dims)) fail(name, "mask codes are " + dims_text(codes.dims) + " but the ground truth is " + dims_text(gt.dims));
  const size_t n = static_cast<size_t>(gt.dims.count());
  if (pred.data.size() != n || gt.data.size() != n || codes.data.size() != n) fail(name, "volume data does not match its dimensions");

  SceneCounts s;
  s.name = name;
  s.tp.assign(size_t(num_classes), 0);
  s.fp.assign(size_t(num_classes), 0);
  s.fn.assign(size_t(num_classes), 0);
  for (size_t i = 0; i < n; ++i) {
    const int p = pred.data[i], g = gt.data[i];
    if (p >= num_classes)
      fail(name, "prediction has class id " + std::to_string(p) + " at voxel " + std::to_string(i) + ", outside 0.." +
                     std::to_string(num_classes - 1));
    if (g >= num_classes)
      fail(name, "ground truth has class id " + std::to_string(g) + " at voxel " + std::to_string(i) + ", outside 0.." +
                     std::to_string(num_classes - 1));
    const float c = codes.data[i];
    if (std::isnan(c)) fail(name, "mask code is NaN at voxel " + std::to_string(i));
    if (sc_region(c)) {
      ++s.sc_voxels;
      if (g > 0 && p > 0) ++s.sc_tp;
      else if (g == 0 && p > 0) ++s.sc_fp;
      else if (g > 0 && p == 0) ++s.sc_fn;
    }
    if (ssc_region(c)) {
      ++s.ssc_voxels;
      if (p == g) {
        ++s.tp[size_t(p)];
      } else {
        ++s.fp[size_t(p)];
        ++s.fn[size_t(g)];
      }
    }
  }
  // Class 0 is never evaluated; keep its entries at zero so sums stay meaningful.
  s.tp[0] = s.fp[0] = s.fn[0] = 0;
  s.precision = s.sc_tp > 0 ? double(s.sc_tp) / double(s.sc_tp + s.sc_fp) : 0.0;
  s.recall = (s.sc_tp + s.sc_fn) > 0 ? double(s.sc_tp) / double(s.sc_tp + s.sc_fn) : 0.0;
  s.iou = ratio_or_nan(s.sc_tp, s.sc_tp + s.sc_fp + s.sc_fn);
  return s;
}

EvalSummary summarize(const std::vector<SceneCounts>& scenes, const std::vector<std::string>& class_names) {
  if (scenes.empty()) fail("", "evaluation: no scenes to summarize");
  EvalSummary s;
  s.num_classes = static_cast<int>(scenes.front().tp.size());
  if (!class_names.empty() && class_names.size() != size_t(s.num_classes))
    fail("", "evaluation: " + std::to_string(class_names.size()) + " class names for " + std::to_string(s.num_classes) +
                 " classes");
  s.class_names = class_names;
  if (s.class_names.empty())
    for (int c = 0; c < s.num_classes; ++c) s.class_names.push_back(std::string("c").append(std::to_string(c)));
  s.scenes = static_cast<int64_t>(scenes.size());
  s.tp.assign(size_t(s.num_classes), 0);
  s.fp.assign(size_t(s.num_classes), 0);
  s.fn.assign(size_t(s.num_classes), 0);
  double sum_p = 0, sum_r = 0, sum_iou = 0;
  int64_t iou_count = 0;
  for (const SceneCounts& sc : scenes) {
    if (sc.tp.size() != size_t(s.num_classes) || sc.fp.size() != size_t(s.num_classes) || sc.fn.size() != size_t(s.num_classes))
      fail(sc.name, "evaluation: scenes scored with different class counts");
    sum_p += sc.precision;
    sum_r += sc.recall;
    if (std::isfinite(sc.iou)) {
      sum_iou += sc.iou;
      ++iou_count;
    }
    for (int c = 1; c < s.num_classes; ++c) {
      s.tp[size_t(c)] += sc.tp[size_t(c)];
      s.fp[size_t(c)] += sc.fp[size_t(c)];
      s.fn[size_t(c)] += sc.fn[size_t(c)];
    }
  }
  s.sc_precision = sum_p / double(s.scenes);
  s.sc_recall = sum_r / double(s.scenes);
  s.sc_iou = iou_count > 0 ? sum_iou / double(iou_count) : kNaN;
  s.sc_iou_undefined_scenes = s.scenes - iou_count;
  s.class_iou.assign(size_t(s.num_classes), kNaN);
  s.class_precision.assign(size_t(s.num_classes), kNaN);
  s.class_recall.assign(size_t(s.num_classes), kNaN);
  double sum_class = 0;
  int64_t defined = 0;
  for (int c = 1; c < s.num_classes; ++c) {
    const size_t k = size_t(c);
    s.class_iou[k] = ratio_or_nan(s.tp[k], s.tp[k] + s.fp[k] + s.fn[k]);
    s.class_precision[k] = ratio_or_nan(s.tp[k], s.tp[k] + s.fp[k]);
    s.class_recall[k] = ratio_or_nan(s.tp[k], s.tp[k] + s.fn[k]);
    if (std::isfinite(s.class_iou[k])) {
      sum_class += s.class_iou[k];
      ++defined;
    }
  }
  s.undefined_classes = (s.num_classes - 1) - defined;
  s.miou = defined > 0 ? sum_class / double(defined) : kNaN;
  s.per_scene = scenes;
  return s;
}

std::string format_markdown(const EvalSummary& s, const std::string& method) {
  std::ostringstream o;
  const int nc = s.num_classes;
  o << "| Methods | scene completion | | | semantic scene completion |";
  for (int c = 2; c < nc; ++c) o << " |";
  o << " |\n";
  o << "|---|---|---|---|";
  for (int c = 1; c < nc; ++c) o << "---|";
  o << "---|\n";
  o << "| | prec. | recall | IoU |";
  for (int c = 1; c < nc; ++c) o << ' ' << s.class_names[size_t(c)] << " |";
  o << " avg. |\n";
  o << "| " << method << " | " << pct(s.sc_precision) << " | " << pct(s.sc_recall) << " | " << pct(s.sc_iou) << " |";
  for (int c = 1; c < nc; ++c) o << ' ' << pct(s.class_iou[size_t(c)]) << " |";
  o << ' ' << pct(s.miou) << " |\n";
  o << "\n" << s.scenes << " scenes. Scene completion: per-scene precision, recall and IoU on occluded voxels, averaged "
    << "over scenes. Semantic scene completion: per-class IoU over surface and occluded voxels, tp/fp/fn summed over "
    << "scenes; avg. = mean over classes 1.." << (nc - 1) << ".";
  if (s.sc_iou_undefined_scenes > 0)
    o << " " << s.sc_iou_undefined_scenes << " scene(s) with an empty SC union are left out of the IoU mean.";
  if (s.undefined_classes > 0) o << " " << s.undefined_classes << " class(es) absent everywhere (-) are left out of avg.";
  o << "\n";
  return o.str();
}

std::string format_json(const EvalSummary& s, const std::string& method) {
  std::ostringstream o;
  const auto arr_i = [&](const std::vector<int64_t>& v) {
    std::string t = "[";
    for (size_t i = 0; i < v.size(); ++i) t += (i ? ", " : "") + std::to_string(v[i]);
    return t + "]";
  };
  o << "{\n  \"method\": " << json_string(method) << ",\n  \"scenes\": " << s.scenes << ",\n  \"num_classes\": " << s.num_classes
    << ",\n  \"scene_completion\": {\"precision\": " << json_number(s.sc_precision) << ", \"recall\": " << json_number(s.sc_recall)
    << ", \"iou\": " << json_number(s.sc_iou) << ", \"iou_undefined_scenes\": " << s.sc_iou_undefined_scenes << "},\n";
  o << "  \"semantic_completion\": {\"miou\": " << json_number(s.miou) << ", \"undefined_classes\": " << s.undefined_classes
    << ", \"classes\": [\n";
  for (int c = 1; c < s.num_classes; ++c) {
    const size_t k = size_t(c);
    o << "    {\"id\": " << c << ", \"name\": " << json_string(s.class_names[k]) << ", \"iou\": " << json_number(s.class_iou[k])
      << ", \"precision\": " << json_number(s.class_precision[k]) << ", \"recall\": " << json_number(s.class_recall[k])
      << ", \"tp\": " << s.tp[k] << ", \"fp\": " << s.fp[k] << ", \"fn\": " << s.fn[k] << "}" << (c + 1 < s.num_classes ? "," : "")
      << "\n";
  }
  o << "  ]},\n  \"per_scene\": [\n";
  for (size_t i = 0; i < s.per_scene.size(); ++i) {
    const SceneCounts& sc = s.per_scene[i];
    o << "    {\"name\": " << json_string(sc.name) << ", \"sc_voxels\": " << sc.sc_voxels << ", \"sc_tp\": " << sc.sc_tp
      << ", \"sc_fp\": " << sc.sc_fp << ", \"sc_fn\": " << sc.sc_fn << ", \"precision\": " << json_number(sc.precision)
      << ", \"recall\": " << json_number(sc.recall) << ", \"iou\": " << json_number(sc.iou) << ", \"ssc_voxels\": " << sc.ssc_voxels
      << ", \"tp\": " << arr_i(sc.tp) << ", \"fp\": " << arr_i(sc.fp) << ", \"fn\": " << arr_i(sc.fn) << "}"
      << (i + 1 < s.per_scene.size() ? "," : "") << "\n";
  }
  o << "  ]\n}\n";
  return o.str();
}

std::string format_csv(const EvalSummary& s, const std::string& method) {
  std::ostringstream o;
  o << "name,precision,recall,iou";
  for (int c = 1; c < s.num_classes; ++c) o << "," << csv_field("iou_" + s.class_names[size_t(c)]);
  o << ",miou\n";
  o << csv_field(method.empty() ? "summary" : method) << "," << csv_number(s.sc_precision) << "," << csv_number(s.sc_recall) << ","
    << csv_number(s.sc_iou);
  for (int c = 1; c < s.num_classes; ++c) o << "," << csv_number(s.class_iou[size_t(c)]);
  o << "," << csv_number(s.miou) << "\n";
  // Per scene: SC values and the scene's own class IoUs (for inspection; the
  // summary's class IoUs come from summed counts, not from these).
  for (const SceneCounts& sc : s.per_scene) {
    o << csv_field(sc.name) << "," << csv_number(sc.precision) << "," << csv_number(sc.recall) << "," << csv_number(sc.iou);
    for (int c = 1; c < s.num_classes; ++c) {
      const size_t k = size_t(c);
      o << "," << csv_number(ratio_or_nan(sc.tp[k], sc.tp[k] + sc.fp[k] + sc.fn[k]));
    }
    o << ",\n";
  }
  return o.str();
}

}  // namespace ssc
