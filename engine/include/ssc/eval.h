// The field's SSC metrics, exactly as SSCNet's evaluation scripts compute them
// (../shared/reference/sscnet-protocol.md sections 8-9; docs/evaluation.md).
//
//   auto s1 = ssc::score_scene("NYU0001_0000", pred60, gt60, codes60, 12);
//   ...
//   ssc::EvalSummary sum = ssc::summarize({s1, s2, ...}, class_names);
//   std::string table = ssc::format_markdown(sum, "my model");
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc {

// Scene completion region: occluded voxels, `-1 <= code < 0` (SSCNet's
// evaluate_completion.m: vol<0 & vol>=-1).
inline bool sc_region(float code) { return code >= -1.0f && code < 0.0f; }
// Semantic completion region: surface and occluded, `|code| < 1 or code == -1`
// (SSCNet's evaluation_script.m: abs(vol)<1 | vol==-1).
inline bool ssc_region(float code) { return (code < 1.0f && code > -1.0f) || code == -1.0f; }

// The counts of one scene. Class vectors are indexed by class id 0..C-1
// (entry 0, empty, is kept at zero and never evaluated).
struct SceneCounts {
  std::string name;
  int64_t sc_voxels = 0;  // voxels in the SC region
  int64_t sc_tp = 0, sc_fp = 0, sc_fn = 0;
  // SSCNet's per-scene values: precision is 0 when tp == 0, recall is 0 when
  // tp + fn == 0, IoU is NaN when the union is empty (MATLAB's 0/0).
  double precision = 0, recall = 0, iou = 0;
  int64_t ssc_voxels = 0;  // voxels in the SSC region
  std::vector<int64_t> tp, fp, fn;
};

// Scores one scene. `pred` and `gt` hold class ids 0..num_classes-1 of the same
// grid (the ground truth with 255 already turned into 0), `codes` the mask codes
// of that grid. Sizes that differ, or ids >= num_classes, are ssc::Error naming
// `name`.
SceneCounts score_scene(const std::string& name, const LabelVolume& pred, const LabelVolume& gt,
                        const FloatVolume& codes, int num_classes);

struct EvalSummary {
  int num_classes = 0;
  std::vector<std::string> class_names;  // 0..C-1 (0 = empty)
  int64_t scenes = 0;
  // Scene completion: per-scene values averaged over scenes. A scene whose IoU
  // is undefined (empty union) is left out of the IoU mean only (count below).
  double sc_precision = 0, sc_recall = 0, sc_iou = 0;
  int64_t sc_iou_undefined_scenes = 0;
  // Semantic completion: tp/fp/fn summed over scenes, then per class.
  std::vector<int64_t> tp, fp, fn;
  std::vector<double> class_iou;        // NaN where tp+fp+fn == 0
  std::vector<double> class_precision;  // NaN where tp+fp == 0
  std::vector<double> class_recall;     // NaN where tp+fn == 0
  double miou = 0;                      // mean of the defined class IoUs 1..C-1
  int64_t undefined_classes = 0;
  std::vector<SceneCounts> per_scene;
};

// Combines scenes; `class_names` must have num_classes entries (or be empty:
// then names are "c0", "c1", ...). No scenes is an ssc::Error.
EvalSummary summarize(const std::vector<SceneCounts>& scenes, const std::vector<std::string>& class_names);

// Reports. Markdown: one table laid out like the paper's Table I (values in %,
// one decimal); JSON: every number, per class and per scene; CSV: one header
// line and one line of the summary values, then one line per scene.
std::string format_markdown(const EvalSummary& s, const std::string& method);
std::string format_json(const EvalSummary& s, const std::string& method);
std::string format_csv(const EvalSummary& s, const std::string& method);

// Short column heads of the paper for the 12 fine classes.
const std::vector<std::string>& paper_class_heads();

}  // namespace ssc
