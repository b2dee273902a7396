// `ssc run`: one forward pass of a frozen model on a given input volume.
#include <omp.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <memory>
#include <sstream>

#include "cli_util.h"
#include "command.h"
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"

namespace {

using ssc::tools::float_array;
using ssc::tools::parse_ranks;

struct Options {
  std::string model, input, out, ranks, labels, policy = "dense", region, rank_out;
  int threads = 0;
};

void run(const Options& o) {
  if (o.threads < 0 || o.threads > 1024) throw ssc::Error("--threads must be 0 (default) to 1024");
  ssc::RunOptions ro;
  ro.policy = ssc::parse_policy(o.policy);
  ro.ranks = parse_ranks(o.ranks);
  ro.threads = o.threads;
  ro.labels = !o.labels.empty();
  if (ro.ranks && o.labels.empty()) throw ssc::Error("--ranks only affects --labels; give --labels too");

  ssc::Progress progress("run", 4);
  const ssc::Model model = ssc::Model::load(o.model);
  progress.tick();
  const ssc::NpyArray in = ssc::read_npy(o.input);
  if (in.dtype != ssc::DType::f32)
    ssc::fail(o.input, std::string("the input must be float32, not ") + ssc::dtype_name(in.dtype));
  ssc::LabelVolume region;
  if (ro.policy == ssc::Policy::frustum) {
    if (o.region.empty()) throw ssc::Error("--policy frustum needs --region (a uint8 .npy mask at the output grid)");
    region = ssc::read_label_volume(o.region, model.output_grid(model.info().input_grid));
    ro.region = &region;
  } else if (!o.region.empty()) {
    throw ssc::Error("--region is only used with --policy frustum");
  }
  progress.tick();
  ssc::Workspace ws;
  const auto t0 = std::chrono::steady_clock::now();
  try {
    model.run(std::span<const float>(reinterpret_cast<const float*>(in.bytes.data()), size_t(in.numel())), in.shape,
              ws, ro);
  } catch (const ssc::Error& e) {
    ssc::fail(o.input, e.what());
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  progress.tick();
  const ssc::OutputView fine = ws.output("fine");
  ssc::write_npy(o.out, float_array(fine.shape, fine.values));
  if (!o.rank_out.empty()) {
    for (int r : model.ranks()) {
      const ssc::OutputView v = ws.output("rank" + std::to_string(r));
      std::string path = o.rank_out;
      const auto pos = path.find("{r}");
      if (pos == std::string::npos) throw ssc::Error("--rank-out must contain {r}, e.g. rank{r}.npy");
      path.replace(pos, 3, std::to_string(r));
      ssc::write_npy(path, float_array(v.shape, v.values));
    }
  }
  if (!o.labels.empty()) ssc::write_volume(o.labels, ws.labels());
  progress.tick();
  progress.finish();
  std::printf("%s: %s logits (%lld, %lld, %lld, %lld), %s policy, %d thread(s), forward %.3f s\n", o.out.c_str(),
              model.info().arch.c_str(), (long long)fine.shape[0], (long long)fine.shape[1], (long long)fine.shape[2],
              (long long)fine.shape[3], ssc::policy_name(ro.policy), o.threads > 0 ? o.threads : omp_get_max_threads(),
              secs);
}

ssc::tools::Command reg("run", "One forward pass of a .sscm model on an F-TSDF volume (.npy)", [](CLI::App& app) {
  auto o = std::make_shared<Options>();
  app.add_option("--model", o->model, "frozen model (.sscm)")->required();
  app.add_option("--input", o->input, "float32 .npy of shape (z, y, x), (C, z, y, x) or (1, C, z, y, x)")->required();
  app.add_option("--out", o->out, "fine logits, float32 .npy (C, z, y, x)")->required();
  app.add_option("--labels", o->labels, "refined argmax labels, uint8 .npy (z, y, x)");
  app.add_option("--ranks", o->ranks, "coarse ranks used by the refinement, e.g. 1,2,3 or none (default: all the model has)");
  app.add_option("--rank-out", o->rank_out, "also write each coarse rank's logits, path with {r}");
  app.add_option("--threads", o->threads, "OpenMP threads (default: all)");
  app.add_option("--policy", o->policy, "dense or frustum")->default_val("dense");
  app.add_option("--region", o->region, "frustum: uint8 .npy (z, y, x) at the output grid, non-zero = evaluated");
  return [o] { run(*o); };
});

}  // namespace
