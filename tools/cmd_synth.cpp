// ssc synth: SUNCG-style synthetic scenes in SSCNet's .bin/.png format.
#include <memory>

#include "command.h"
#include "ssc/synth.h"

namespace {

struct Options {
  std::string out, style = "nyu";
  int64_t count = 0, start = 1;
  uint64_t seed = 0;
  int threads = 0;
};

ssc::tools::Command reg(
    "synth", "Generate synthetic indoor scenes (SSCNet .bin + depth .png, manifest.json)", [](CLI::App& app) {
      auto o = std::make_shared<Options>();
      app.add_option("--out", o->out, "Output directory (created if missing)")->required();
      app.add_option("--count", o->count, "Number of scenes (1..99999)")->required();
      app.add_option("--seed", o->seed, "Dataset seed; scene i uses a stream derived from (seed, i)")
          ->default_val(0);
      app.add_option("--style", o->style, "nyucad: clean depth; nyu: Kinect-like noise")
          ->check(CLI::IsMember({"nyu", "nyucad"}))
          ->default_val("nyu");
      app.add_option("--threads", o->threads, "Threads (0 = all cores); output is the same for any value")
          ->default_val(0);
      app.add_option("--start", o->start, "Index of the first scene (names SYN<index>_0000)")->default_val(1);
      return [o] {
        ssc::synth::DatasetOptions d;
        d.out_dir = o->out;
        d.count = o->count;
        d.seed = o->seed;
        d.start = o->start;
        d.style = ssc::synth::parse_style(o->style);
        d.threads = o->threads;
        ssc::synth::write_dataset(d);
      };
    });

}  // namespace
