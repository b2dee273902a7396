// ssc::train_model: data, steps, schedule, checkpoints, validation, log,
// freezing (trainer.h, docs/training.md).
#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "checkpoint.h"
#include "dataset.h"
#include "ssc/balancing.h"
#include "ssc/engine.h"
#include "ssc/eval.h"
#include "ssc/formats/error.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscm.h"
#include "ssc/models.h"
#include "ssc/trainer.h"
#include "train_step.h"

namespace fs = std::filesystem;

namespace ssc {

namespace {

using namespace ssc::train;

std::string num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

std::string short_num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

void check_options(const TrainOptions& o) {
  if (o.epochs < 1 || o.epochs > 1000000) throw Error("--epochs must be 1..1000000, got " + std::to_string(o.epochs));
  if (o.batch < 1 || o.batch > 4096) throw Error("--batch must be 1..4096, got " + std::to_string(o.batch));
  if (!(o.lr > 0) || !std::isfinite(o.lr)) throw Error("--lr must be a positive number");
  if (!(o.momentum >= 0 && o.momentum < 1)) throw Error("--momentum must be in [0, 1)");
  if (!(o.weight_decay >= 0) || !std::isfinite(o.weight_decay)) throw Error("--weight-decay must be >= 0");
  for (double w : o.rank_weights)
    if (!(w >= 0) || !std::isfinite(w)) throw Error("--rank-weights must be four numbers >= 0");
  if (!(o.empty_ratio >= 0) || !std::isfinite(o.empty_ratio)) throw Error("--empty-ratio must be >= 0");
  if (o.out.empty()) throw Error("--out is required");
  if (o.checkpoint_dir.empty()) throw Error("--checkpoint-dir is required");
  if (o.checkpoint_every < 0) throw Error("--checkpoint-every must be >= 0");
  if (o.val_every < 0) throw Error("--val-every must be >= 0");
}

std::vector<int64_t> epoch_order(uint64_t seed, int64_t epoch, int64_t scenes) {
  std::vector<int64_t> order(static_cast<size_t>(scenes));
  for (int64_t i = 0; i < scenes; ++i) order[size_t(i)] = i;
  SplitMix rng(derive_seed(seed, 0x0de5, uint64_t(epoch)));
  for (int64_t i = scenes - 1; i > 0; --i) std::swap(order[size_t(i)], order[size_t(rng.below(uint64_t(i + 1)))]);
  return order;
}

struct Log {
  std::string path;
  std::vector<std::string> header;
  // Keeps the rows of steps before `keep_below` (a resumed run rewrites what
  // the killed run logged past its last checkpoint).
  void open(const std::vector<std::string>& cols, int64_t keep_below) {
    header = cols;
    std::string text;
    for (size_t i = 0; i < cols.size(); ++i) text += (i ? "," : "") + cols[i];
    text += "\n";
    if (keep_below > 0 && fs::exists(path)) {
      std::ifstream f(path);
      std::string line;
      std::getline(f, line);  // header
      while (std::getline(f, line)) {
        const int64_t step = std::atoll(line.c_str());
        if (step >= 1 && step <= keep_below) text += line + "\n";
      }
    }
    write_file_atomic(path, text);
  }
  void row(const std::vector<std::string>& vals) {
    std::FILE* f = std::fopen(path.c_str(), "a");
    if (!f) fail(path, "cannot append to the training log");
    for (size_t i = 0; i < vals.size(); ++i) std::fprintf(f, "%s%s", i ? "," : "", vals[i].c_str());
    std::fprintf(f, "\n");
    std::fclose(f);
  }
};

ModelMetadata metadata(const ModelSpec& spec, const TrainOptions& o, int64_t steps, double loss) {
  ModelMetadata m;
  m.arch = spec.arch;
  m.input_grid = spec.input_grid;
  m.input_voxel_size = spec.input_voxel_size;
  m.truncation_voxels = spec.truncation_voxels;
  m.tsdf_variant = spec.tsdf_variant;
  m.output_grid = spec.output_grid;
  m.taxonomy = Taxonomy::default_taxonomy();
  for (int r : spec.cgs_ranks) m.cgs_ranks.push_back(r);
  m.dataset = fs::absolute(o.data_dir).lexically_normal().string();
  m.epochs = o.epochs;
  m.seed = o.seed;
  m.writer = kTrainerVersion;
  m.extra["steps"] = std::to_string(steps);
  m.extra["final_loss"] = num(loss);
  m.extra["lr"] = num(o.lr);
  m.extra["lr_policy"] = o.lr_policy;
  m.extra["batch"] = std::to_string(o.batch);
  m.extra["momentum"] = num(o.momentum);
  m.extra["weight_decay"] = num(o.weight_decay);
  return m;
}

SscmModel frozen(const ModelSpec& spec, const ParamTable<float>& p, const TrainOptions& o, int64_t steps, double loss) {
  SscmModel m;
  m.graph = spec.graph;
  m.weights = p.to_weights();
  freeze_graph(m.graph, m.weights);
  m.meta = metadata(spec, o, steps, loss);
  return m;
}

double validate(const ModelSpec& spec, const ParamTable<float>& p, const Dataset& val, int threads) {
  GraphDef g = spec.graph;
  WeightMap w = p.to_weights();
  freeze_graph(g, w);
  ModelInfo info;
  info.arch = spec.arch;
  info.input_grid = spec.input_grid;
  info.taxonomy = Taxonomy::default_taxonomy();
  const Model model = Model::compile(g, w, info);
  Workspace ws;
  RunOptions ro;
  ro.threads = threads;
  std::vector<SceneCounts> counts;
  for (const auto& s : val.scenes) {
    const auto& d = s.input.dims;
    model.run(s.input.data, {1, d.z, d.y, d.x}, ws, ro);
    LabelVolume gt = s.labels;
    for (auto& l : gt.data)
      if (l == 255) l = 0;
    counts.push_back(score_scene(s.name, ws.labels(), gt, s.eval_codes, 12));
  }
  return summarize(counts, {}).miou;
}

}  // namespace

TrainResult train_model(const TrainOptions& o) {
  check_options(o);
  const LrPolicy policy = parse_lr_policy(o.lr_policy);
  ModelOptions mo;
  mo.cgs_ranks = o.ranks;
  const ModelSpec spec = build_model(o.arch, mo);
  const int threads = o.threads > 0 ? o.threads : omp_get_max_threads();
  std::error_code ec;
  fs::create_directories(o.checkpoint_dir, ec);
  if (!fs::is_directory(o.checkpoint_dir)) fail(o.checkpoint_dir, "cannot create the checkpoint directory");
  const std::string ckpt_path = (fs::path(o.checkpoint_dir) / "checkpoint.bin").string();
  if (!o.resume && fs::exists(ckpt_path))
    fail(ckpt_path, "a checkpoint exists already: pass --resume to continue it, or use another --checkpoint-dir");

  TrainResult res;
  const Dataset data = load_dataset(o.data_dir, spec, false, threads, o.progress);
  res.skipped = data.skipped;
  Dataset val;
  const bool have_val = !o.val_dir.empty() && o.val_every > 0;
  if (have_val) {
    val = load_dataset(o.val_dir, spec, true, threads, o.progress);
    res.skipped.insert(res.skipped.end(), val.skipped.begin(), val.skipped.end());
  }
  const int64_t S = int64_t(data.scenes.size());
  const int64_t spe = (S + o.batch - 1) / o.batch;
  const int64_t total = o.epochs * spe;
  res.total_steps = total;

  // Everything that fixes the result (threads do not).
  std::ostringstream fp;
  fp << kTrainerVersion << "|" << o.arch << "|ranks";
  for (int r : spec.cgs_ranks) fp << "," << r;
  fp << "|scenes";
  for (const auto& s : data.scenes) fp << "," << s.name;
  fp << "|epochs " << o.epochs << "|batch " << o.batch << "|lr " << num(o.lr) << " " << o.lr_policy << "|m "
     << num(o.momentum) << "|wd " << num(o.weight_decay) << "|w";
  for (double w : o.rank_weights) fp << " " << num(w);
  fp << "|ratio " << num(o.empty_ratio) << "|seed " << o.seed;
  const std::string fingerprint = fp.str();

  ParamTable<float> params = init_params(o.arch, spec.graph, o.seed);
  Sgd sgd(params, {o.momentum, o.weight_decay});
  SplitMix rng(derive_seed(o.seed, 0x7a1e));
  int64_t step = 0;
  double last_loss = 0;
  if (o.resume && fs::exists(ckpt_path)) {
    const Checkpoint c = read_checkpoint(ckpt_path);
    if (c.fingerprint != fingerprint)
      fail(ckpt_path, "was written by a run with other options or data (" + c.fingerprint.substr(0, 200) +
                          "); resume needs the same --arch, --ranks, --data, --epochs, --batch, --lr, --lr-policy, "
                          "--momentum, --weight-decay, --rank-weights, --empty-ratio and --seed");
    if (c.total_steps != total || c.tensors.size() != params.size()) fail(ckpt_path, "does not match this model");
    for (size_t i = 0; i < params.size(); ++i) {
      const auto& t = c.tensors[i];
      if (t.name != params.names[i] || t.value.size() != params.values[i].size())
        fail(ckpt_path, "tensor " + std::to_string(i) + " ('" + t.name + "') does not match the model");
      params.values[i] = t.value;
      if (params.trainable(i)) {
        if (t.momentum.size() != t.value.size()) fail(ckpt_path, "tensor '" + t.name + "' lacks its momentum");
        sgd.buffers()[i] = t.momentum;
      }
    }
    sgd.started() = c.sgd_started;
    step = c.step;
    rng.set_state(c.rng_state);
    last_loss = c.last_loss;
    if (o.progress) std::fprintf(stderr, "resuming %s at step %lld of %lld\n", ckpt_path.c_str(), (long long)step,
                                 (long long)total);
  }

  auto save = [&](int64_t done) {
    Checkpoint c;
    c.fingerprint = fingerprint;
    c.step = done;
    c.total_steps = total;
    c.rng_state = rng.state();
    c.sgd_started = sgd.started();
    c.order = epoch_order(o.seed, std::min(done, total - 1) / spe, S);
    c.last_loss = last_loss;
    for (size_t i = 0; i < params.size(); ++i)
      c.tensors.push_back({params.names[i], params.values[i], params.trainable(i) ? sgd.buffers()[i] : std::vector<float>{}});
    write_checkpoint(ckpt_path, c);
  };

  TrainGraph<float> graph(spec.graph, spec.input_grid);
  graph.set_threads(threads);
  const auto terms = loss_terms(graph.output_roles(), o.rank_weights);
  if (terms.empty()) throw Error(o.arch + ": the model has no output to train");
  Schedule sched;
  sched.policy = policy;
  sched.lr = o.lr;
  sched.total_steps = total;

  Log log{(fs::path(o.checkpoint_dir) / "train.csv").string(), {}};
  std::vector<std::string> cols = {"step", "epoch", "lr", "loss"};
  for (const auto& t : terms) cols.push_back("loss_" + t.role);
  cols.push_back("steps_per_s");
  cols.push_back("val_miou");
  log.open(cols, step);

  const int64_t in_rows = spec.input_grid.count(), out_rows = spec.output_grid.count();
  std::vector<float> input, weights;
  std::vector<uint8_t> labels;
  ParamTable<float> grads;
  Progress progress("train " + o.arch, total, o.progress);
  progress.tick(step);
  const int64_t first = step;
  auto t0 = std::chrono::steady_clock::now();
  std::vector<int64_t> order;
  int64_t order_epoch = -1;
  while (step < total) {
    const int64_t epoch = step / spe, b = step % spe;
    if (epoch != order_epoch) {
      order = epoch_order(o.seed, epoch, S);
      order_epoch = epoch;
    }
    const int64_t i0 = b * o.batch, i1 = std::min(S, i0 + o.batch);
    const int n = int(i1 - i0);
    input.resize(size_t(n * in_rows));
    labels.resize(size_t(n * out_rows));
    weights.resize(size_t(n * out_rows));
    for (int j = 0; j < n; ++j) {
      const int64_t si = order[size_t(i0 + j)];
      const Scene& sc = data.scenes[size_t(si)];
      std::copy(sc.input.data.begin(), sc.input.data.end(), input.begin() + j * in_rows);
      std::copy(sc.labels.data.begin(), sc.labels.data.end(), labels.begin() + j * out_rows);
      BalanceOptions bo;
      bo.empty_ratio = float(o.empty_ratio);
      bo.seed = derive_seed(o.seed, uint64_t(epoch) + 1, uint64_t(si));
      const LossWeights lw = compute_loss_weights(sc.labels, sc.block_tsdf, bo);
      std::copy(lw.weight.data.begin(), lw.weight.data.end(), weights.begin() + j * out_rows);
    }
    rng.next();  // the run's RNG advances once per step (kept in checkpoints)
    const double lr = sched.lr_at(step);
    const StepResult r = train_step(graph, params, nullptr, input.data(), n, labels.data(), weights.data(), terms, lr,
                                    threads, grads);
    if (!std::isfinite(r.loss)) {
      std::string parts;
      for (size_t i = 0; i < terms.size(); ++i) parts += " " + terms[i].role + "=" + short_num(r.per_term[i]);
      throw Error("step " + std::to_string(step + 1) + " (epoch " + std::to_string(epoch + 1) +
                  "): loss is not finite (" + parts.substr(1) + ", lr " + short_num(lr) +
                  "); stopping, the last checkpoint is " + ckpt_path);
    }
    sgd.step(params, grads, lr, threads);
    last_loss = r.loss;
    ++step;
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double rate = secs > 0 ? double(step - first) / secs : 0;
    std::string suffix = "loss " + short_num(r.loss);
    for (size_t i = 0; i < terms.size(); ++i) suffix += " " + terms[i].role + " " + short_num(r.per_term[i]);
    suffix += " lr " + short_num(lr);
    progress.set_suffix(suffix);
    progress.tick();
    std::vector<std::string> row = {std::to_string(step), std::to_string(epoch + 1), num(lr), num(r.loss)};
    for (double l : r.per_term) row.push_back(num(l));
    row.push_back(short_num(rate));
    const bool epoch_end = step % spe == 0;
    std::string miou;
    if (epoch_end && have_val && ((epoch + 1) % o.val_every == 0 || step == total)) {
      res.last_val_miou = validate(spec, params, val, threads);
      miou = num(res.last_val_miou);
    }
    row.push_back(miou);
    log.row(row);
    const bool stop = o.stop_after > 0 && step - first >= o.stop_after;
    if (epoch_end || step == total || stop || (o.checkpoint_every > 0 && step % o.checkpoint_every == 0)) save(step);
    if (stop && step < total) break;
  }
  progress.finish();
  res.steps_done = step;
  res.last_loss = last_loss;
  if (step == total) {
    write_sscm(o.out, frozen(spec, params, o, step, last_loss));
    res.finished = true;
  }
  return res;
}

}  // namespace ssc
