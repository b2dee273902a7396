// ssc train: train one of the six architectures on SSCNet .bin/.png scenes.
#include <cstdio>
#include <memory>
#include <sstream>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/trainer.h"

namespace {

std::vector<double> parse_list(const std::string& what, const std::string& text) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    char* end = nullptr;
    const double d = std::strtod(tok.c_str(), &end);
    if (tok.empty() || end == tok.c_str() || *end != '\0') throw ssc::Error(what + ": '" + tok + "' is not a number");
    v.push_back(d);
  }
  return v;
}

struct Options {
  ssc::TrainOptions t;
  std::string ranks = "1,2,3", rank_weights = "1,1,1,1";
};

ssc::tools::Command reg("train", "Train a model on SSCNet .bin/.png scenes; writes a frozen .sscm (data parallel under mpirun -np K)", [](CLI::App& app) {
  auto o = std::make_shared<Options>();
  auto& t = o->t;
  app.add_option("--arch", t.arch, "Architecture (ssc models lists them)")->required();
  app.add_option("--ranks", o->ranks, "CGS coarse ranks, e.g. 1,2,3 (cgs-* only)")->default_val("1,2,3");
  app.add_option("--data", t.data_dir, "Directory of training scenes (.bin + .png)")->required();
  app.add_option("--val", t.val_dir, "Directory of validation scenes (mIoU every --val-every epochs)");
  app.add_option("--epochs", t.epochs, "Epochs")->default_val(1);
  app.add_option("--batch", t.batch, "Scenes per step")->default_val(1);
  app.add_option("--lr", t.lr, "Learning rate (max lr for onecycle)")->default_val(0.01);
  app.add_option("--lr-policy", t.lr_policy, "onecycle | poly | constant")->default_val("onecycle");
  app.add_option("--momentum", t.momentum, "SGD momentum")->default_val(0.9);
  app.add_option("--weight-decay", t.weight_decay, "SGD weight decay")->default_val(5e-4);
  app.add_option("--rank-weights", o->rank_weights, "alpha,beta,gamma,delta of eq. 4 (ranks 1, 2, 3, fine)")
      ->default_val("1,1,1,1");
  app.add_option("--empty-ratio", t.empty_ratio, "Empty-occluded voxels sampled per occupied voxel")->default_val(2.0);
  app.add_option("--out", t.out, "Frozen model written at the end (.sscm)")->required();
  app.add_option("--checkpoint-dir", t.checkpoint_dir, "Directory for checkpoint.bin and train.csv")->required();
  app.add_option("--checkpoint-every", t.checkpoint_every, "Also checkpoint every N steps (0: epoch ends only)")
      ->default_val(0);
  app.add_flag("--resume", t.resume, "Continue from the checkpoint in --checkpoint-dir");
  app.add_option("--threads", t.threads, "Threads (0 = all cores); results do not depend on it")->default_val(0);
  app.add_option("--seed", t.seed, "Seed of initialisation, data order and sampling")->default_val(0);
  app.add_option("--val-every", t.val_every, "Validate every K epochs (0 = never)")->default_val(1);
  app.add_option("--stop-after", t.stop_after, "Stop after N steps of this invocation (checkpointed; resume later)")
      ->default_val(0);
  app.add_flag("--no-progress", [o](int64_t) { o->t.progress = false; }, "No progress bar");
  return [o] {
    ssc::TrainOptions opts = o->t;
    opts.ranks.clear();
    for (double r : parse_list("--ranks", o->ranks)) opts.ranks.push_back(int(r));
    const auto w = parse_list("--rank-weights", o->rank_weights);
    if (w.size() != 4) throw ssc::Error("--rank-weights needs four numbers (alpha,beta,gamma,delta)");
    for (size_t i = 0; i < 4; ++i) opts.rank_weights[i] = w[i];
    const ssc::TrainResult r = ssc::train_model(opts);
    if (r.rank != 0) return;  // data parallel: rank 0 reports for the run
    for (const auto& s : r.skipped) std::fprintf(stderr, "skipped: %s\n", s.c_str());
    std::printf("steps %lld/%lld loss %.6g%s%s\n", (long long)r.steps_done, (long long)r.total_steps, r.last_loss,
                r.finished ? (" wrote " + opts.out).c_str() : " (stopped; --resume continues)",
                r.last_val_miou >= 0 ? (" val mIoU " + std::to_string(r.last_val_miou)).c_str() : "");
  };
});

}  // namespace
