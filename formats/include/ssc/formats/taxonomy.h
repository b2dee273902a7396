// Class maps: SSCNet's 36 -> 12 map and the CGS taxonomy 12 -> 6 -> 3 -> 2.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/volume.h"

namespace ssc {

// SSCNet's map indexed by raw id 0..36 (255 stays 255; ids 37..254, which no
// SSCNet file holds, map to 255).
uint8_t map36to12(uint8_t raw);
void map36to12_inplace(LabelVolume& labels);

// Rank 4 = the 12 fine classes; ranks 3, 2, 1 are coarse (6, 3, 2 by default).
// parent[r][c] gives the rank-r class of fine class c, so casting is one lookup.
struct Taxonomy {
  std::array<int, 5> num_classes{};                      // index 1..4
  std::array<std::vector<std::string>, 5> class_names;   // index 1..4
  std::array<std::array<uint8_t, 256>, 5> from_fine{};  // fine id -> rank-r id; 255 -> 255
  std::vector<std::array<uint8_t, 3>> palette;           // RGB per fine class

  static const Taxonomy& default_taxonomy();
  // A JSON or small text file naming each rank's classes and parents; it must
  // form a hierarchy (every fine class has exactly one parent at every rank,
  // empty maps to empty, coarser ranks are unions of finer ones).
  static Taxonomy load(const std::string& path);

  uint8_t cast(uint8_t fine, int rank) const { return from_fine[rank][fine]; }
  void cast_inplace(LabelVolume& labels, int rank) const;
};

// Label downsampling 240 -> 60 with SSCNet's rule and tie-breaking (protocol
// section 6); input in 12-class ids.
// Any grid divisible by `factor`; for each block SSCNet's mode rule: if more
// than 0.95 f^3 voxels are 0 or 255 the label is the mode of all values, else
// the mode of the values in 1..254; ties go to the first value in the block
// loop order (x outer, y, z inner); a mode needs a value seen twice, else 0.
LabelVolume downsample_labels(const LabelVolume& fine12, int factor = 4);

// The training/evaluation labels of a scene: raw 36-class ids -> 12 classes,
// downsampled by `factor` (1 = keep the 240 grid, 4 = 60), cast to `rank`.
LabelVolume scene_labels(const LabelVolume& raw36, int factor, int rank,
                         const Taxonomy& taxonomy = Taxonomy::default_taxonomy());

}  // namespace ssc
