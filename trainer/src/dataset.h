// Training data: a directory of SSCNet .bin/.png scene pairs (e.g. from
// `ssc synth`), each precomputed once per run into what a training step needs:
// the network input F-TSDF at the model's grid, the 60^3 12-class labels and
// the block-mean TSDF that decides which empty voxels are occluded (the loss
// weights are drawn from it per epoch, protocol section 7).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/volume.h"
#include "ssc/models.h"

namespace ssc::train {

struct Scene {
  std::string name;          // file stem, e.g. "SYN00001_0000"
  FloatVolume input;         // flipped F-TSDF at the model's input grid
  LabelVolume labels;        // 12-class ids at the output grid (255 = outside the room)
  FloatVolume block_tsdf;    // block-mean unflipped TSDF at the output grid
  FloatVolume eval_codes;    // SSCNet evaluation codes at the output grid (validation sets only)
};

struct Dataset {
  std::string dir;
  std::vector<Scene> scenes;
  std::vector<std::string> skipped;  // one line per unusable scene: "<file>: <why>"
};

// Lists the .bin files of `dir` (sorted by name), pairs each with its depth
// .png (same stem) and precomputes every scene. A scene whose files are
// missing, truncated or corrupt is skipped and its reason recorded (and
// printed to stderr when `report`); a directory without any usable scene is
// an ssc::Error. `with_codes` also computes the evaluation codes (validation).
Dataset load_dataset(const std::string& dir, const ModelSpec& spec, bool with_codes, int threads, bool report);

// Same, for one scene (throws ssc::Error naming the file).
Scene load_scene(const std::string& bin_path, const std::string& png_path, const ModelSpec& spec, bool with_codes);

}  // namespace ssc::train
