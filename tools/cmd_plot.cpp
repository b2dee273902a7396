// ssc plot: learning curves of a training log (train.csv) to PNG.
#include <memory>

#include "command.h"
#include "ssc/trainer.h"

namespace {

struct Options {
  std::string log, out;
  int width = 960, height = 640;
};

ssc::tools::Command reg("plot", "Draw the learning curves of an ssc train log (train.csv) to a PNG", [](CLI::App& app) {
  auto o = std::make_shared<Options>();
  app.add_option("--log", o->log, "train.csv written by ssc train (in its --checkpoint-dir)")->required();
  app.add_option("--out", o->out, "PNG to write")->required();
  app.add_option("--width", o->width, "Width in pixels")->default_val(960);
  app.add_option("--height", o->height, "Height in pixels")->default_val(640);
  return [o] { ssc::plot_training_log(o->log, o->out, o->width, o->height); };
});

}  // namespace
