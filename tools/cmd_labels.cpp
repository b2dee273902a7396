// `ssc labels`: the ground-truth labels of an SSCNet .bin as a uint8 .npy.
#include <cstdio>
#include <memory>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"

namespace {

struct Options {
  std::string bin, out, taxonomy;
  int res = 60, rank = 4;
  bool raw = false;
};

void run(const Options& o) {
  if (o.res != 240 && o.res != 60) throw ssc::Error("--res must be 240 or 60, got " + std::to_string(o.res));
  if (o.rank < 1 || o.rank > 4) throw ssc::Error("--rank must be 1..4, got " + std::to_string(o.rank));
  if (o.raw && (o.res != 240 || o.rank != 4 || !o.taxonomy.empty()))
    throw ssc::Error("--raw gives the 36-class ids at --res 240 and takes no --rank or --taxonomy");
  const ssc::Taxonomy taxonomy = o.taxonomy.empty() ? ssc::Taxonomy::default_taxonomy() : ssc::Taxonomy::load(o.taxonomy);
  if (taxonomy.num_classes[4] != 12)
    throw ssc::Error(o.taxonomy + ": the taxonomy's fine rank has " + std::to_string(taxonomy.num_classes[4]) +
                     " classes; SSCNet labels have 12");
  const ssc::SceneBin scene = ssc::read_scene_bin(o.bin);
  ssc::LabelVolume labels = o.raw ? scene.labels : ssc::scene_labels(scene.labels, o.res == 60 ? 4 : 1, o.rank, taxonomy);
  ssc::write_volume(o.out, labels);
  int64_t outside = 0, occupied = 0;
  for (uint8_t v : labels.data) {
    outside += v == 255;
    occupied += v > 0 && v < 255;
  }
  std::printf("%s: uint8 (%d, %d, %d) %s labels%s: %lld occupied, %lld outside the room (255)\n", o.out.c_str(),
              labels.dims.z, labels.dims.y, labels.dims.x, o.raw ? "raw 36-class" : o.rank == 4 ? "12-class" : "coarse",
              o.raw || o.rank == 4 ? "" : (" at rank " + std::to_string(o.rank)).c_str(),
              static_cast<long long>(occupied), static_cast<long long>(outside));
}

ssc::tools::Command reg("labels", "Write the ground-truth labels of an SSCNet .bin as a uint8 .npy (z, y, x)",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("--bin", o->bin, "SSCNet ground-truth .bin")->required();
                          app.add_option("--res", o->res, "240 (the input grid) or 60 (SSCNet's label downsampling)")
                              ->default_val(60);
                          app.add_option("--rank", o->rank,
                                         "4 = the 12 classes; 3, 2, 1 = coarse taxonomy ranks (6, 3, 2 by default)")
                              ->default_val(4);
                          app.add_option("--taxonomy", o->taxonomy, "taxonomy file replacing the default (docs/formats.md)");
                          app.add_flag("--raw", o->raw, "write the raw 36-class ids (only with --res 240)");
                          app.add_option("--out", o->out, "output .npy")->required();
                          return [o] { run(*o); };
                        });

}  // namespace
