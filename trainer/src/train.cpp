// ssc::train_model: data, steps, schedule, checkpoints, validation, log,
// freezing (trainer.h, docs/training.md).
#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "checkpoint.h"
#include "dataset.h"
#include "dist.h"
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
  bool writes = true;  // rank 0 of a data-parallel run alone writes the log
  // Keeps the rows of steps before `keep_below` (a resumed run rewrites what
  // the killed run logged past its last checkpoint).
  void open(const std::vector<std::string>& cols, int64_t keep_below) {
    header = cols;
    if (!writes) return;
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
    if (!writes) return;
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

// SceneCounts as a fixed row of doubles (every count is far below 2^53, so
// the round trip is exact), for summing disjoint shards over the processes.
constexpr int kValClasses = 12;
constexpr size_t kCountsWidth = 8 + 3 * kValClasses;

void pack_counts(const SceneCounts& c, double* row) {
  const double head[8] = {double(c.sc_voxels), double(c.sc_tp), double(c.sc_fp), double(c.sc_fn),
                          c.precision,         c.recall,        c.iou,           double(c.ssc_voxels)};
  std::copy(head, head + 8, row);
  for (int k = 0; k < kValClasses; ++k) {
    row[8 + k] = double(c.tp.at(size_t(k)));
    row[8 + kValClasses + k] = double(c.fp.at(size_t(k)));
    row[8 + 2 * kValClasses + k] = double(c.fn.at(size_t(k)));
  }
}

SceneCounts unpack_counts(const std::string& name, const double* row) {
  SceneCounts c;
  c.name = name;
  c.sc_voxels = int64_t(row[0]);
  c.sc_tp = int64_t(row[1]);
  c.sc_fp = int64_t(row[2]);
  c.sc_fn = int64_t(row[3]);
  c.precision = row[4];
  c.recall = row[5];
  c.iou = row[6];
  c.ssc_voxels = int64_t(row[7]);
  for (int k = 0; k < kValClasses; ++k) {
    c.tp.push_back(int64_t(row[8 + k]));
    c.fp.push_back(int64_t(row[8 + kValClasses + k]));
    c.fn.push_back(int64_t(row[8 + 2 * kValClasses + k]));
  }
  return c;
}

// Data parallel: process r scores the validation scenes i with i % K == r and
// the counts are summed over the processes (every other row is zero), so every
// process gets the same mIoU as one process scoring them all.
double validate(const ModelSpec& spec, const ParamTable<float>& p, const Dataset& val, int threads,
                const dist::Comm& comm) {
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
  const size_t nval = val.scenes.size();
  std::vector<double> rows(comm.distributed() ? nval * kCountsWidth : 0, 0.0);
  for (size_t i = 0; i < nval; ++i) {
    if (comm.distributed() && int(i % size_t(comm.size())) != comm.rank()) continue;
    const auto& s = val.scenes[i];
    const auto& d = s.input.dims;
    model.run(s.input.data, {1, d.z, d.y, d.x}, ws, ro);
    LabelVolume gt = s.labels;
    for (auto& l : gt.data)
      if (l == 255) l = 0;
    counts.push_back(score_scene(s.name, ws.labels(), gt, s.eval_codes, kValClasses));
    if (comm.distributed()) pack_counts(counts.back(), rows.data() + i * kCountsWidth);
  }
  if (comm.distributed()) {
    comm.allreduce_sum(rows.data(), rows.size());
    counts.clear();
    for (size_t i = 0; i < nval; ++i) counts.push_back(unpack_counts(val.scenes[i].name, rows.data() + i * kCountsWidth));
  }
  return summarize(counts, {}).miou;
}

// 64-bit FNV-1a of every parameter's bytes (the processes of a data-parallel
// run must hold identical weights).
uint64_t params_hash(const ParamTable<float>& p) {
  uint64_t h = 1469598103934665603ull;
  for (const auto& v : p.values) {
    const auto* b = reinterpret_cast<const uint8_t*>(v.data());
    for (size_t i = 0; i < v.size() * sizeof(float); ++i) h = (h ^ b[i]) * 1099511628211ull;
  }
  return h;
}

// The same value on every process? (Sums of its two 32-bit halves, exact in double.)
bool same_everywhere(const dist::Comm& comm, uint64_t v) {
  double x[2] = {double(v >> 32), double(v & 0xffffffffu)};
  comm.allreduce_sum(x, 2);
  return x[0] == double(v >> 32) * comm.size() && x[1] == double(v & 0xffffffffu) * comm.size();
}

TrainResult train_model_here(const TrainOptions& o, const dist::Comm& comm) {
  check_options(o);
  const bool root = comm.rank() == 0;
  const int K = comm.size();
  const LrPolicy policy = parse_lr_policy(o.lr_policy);
  ModelOptions mo;
  mo.cgs_ranks = o.ranks;
  const ModelSpec spec = build_model(o.arch, mo);
  int threads = o.threads > 0 ? o.threads : omp_get_max_threads();
  // Processes sharing a machine share its cores, unless the launcher bound
  // each to its own (then OpenMP already sees fewer than all of them).
  if (o.threads <= 0 && comm.local_size() > 1 && threads >= int(std::thread::hardware_concurrency()))
    threads = std::max(1, threads / comm.local_size());
  const std::string ckpt_path = (fs::path(o.checkpoint_dir) / "checkpoint.bin").string();
  if (root) {  // rank 0 alone owns the checkpoint directory
    std::error_code ec;
    fs::create_directories(o.checkpoint_dir, ec);
    if (!fs::is_directory(o.checkpoint_dir)) fail(o.checkpoint_dir, "cannot create the checkpoint directory");
    if (!o.resume && fs::exists(ckpt_path))
      fail(ckpt_path, "a checkpoint exists already: pass --resume to continue it, or use another --checkpoint-dir");
  }
  if (o.batch % K != 0)
    throw Error("--batch " + std::to_string(o.batch) + " must be a multiple of the " + std::to_string(K) +
                " processes of this run (each takes batch/processes scenes of every step)");

  TrainResult res;
  res.rank = comm.rank();
  res.processes = K;
  const bool report = o.progress && root;
  const Dataset data = load_dataset(o.data_dir, spec, false, threads, report);
  res.skipped = data.skipped;
  Dataset val;
  const bool have_val = !o.val_dir.empty() && o.val_every > 0;
  if (have_val) {
    val = load_dataset(o.val_dir, spec, true, threads, report);
    res.skipped.insert(res.skipped.end(), val.skipped.begin(), val.skipped.end());
  }
  const int64_t S = int64_t(data.scenes.size());
  const int64_t spe = (S + o.batch - 1) / o.batch;
  const int64_t total = o.epochs * spe;
  res.total_steps = total;
  // The last batch of an epoch holds S % batch scenes, split as evenly as the
  // full ones; every process needs at least one (batch norm over no sample).
  if (K > 1 && S % o.batch != 0 && S % o.batch < K)
    fail(o.data_dir, "the last batch of every epoch holds " + std::to_string(S % o.batch) + " of the " +
                         std::to_string(S) + " scenes, fewer than the " + std::to_string(K) +
                         " processes: use a --batch that divides the scene count or leaves at least " +
                         std::to_string(K) + " over");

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
  // Every process must train on the same scenes with the same options.
  {
    std::string theirs = fingerprint;
    comm.broadcast(theirs);
    const bool same = theirs == fingerprint;
    double bad = same ? 0 : 1;
    comm.allreduce_sum(&bad, 1);
    if (!same) fail(o.data_dir, "process " + std::to_string(comm.rank()) + " of " + std::to_string(K) +
                                     " read other scenes or options than process 0 (every process needs the same data)");
    if (bad > 0) throw Error("process " + std::to_string(comm.rank()) + ": another process read other scenes or options");
  }

  ParamTable<float> params = init_params(o.arch, spec.graph, o.seed);
  Sgd sgd(params, {o.momentum, o.weight_decay});
  SplitMix rng(derive_seed(o.seed, 0x7a1e));
  int64_t step = 0;
  double last_loss = 0;
  // Rank 0 reads the checkpoint and sends it to the others (the directory
  // need not be shared between machines).
  std::vector<uint8_t> ckpt_bytes;
  if (root && o.resume && fs::exists(ckpt_path)) {
    const std::string bytes = read_file(ckpt_path);
    ckpt_bytes.assign(bytes.begin(), bytes.end());
  }
  comm.broadcast(ckpt_bytes);
  if (!ckpt_bytes.empty()) {
    const Checkpoint c = parse_checkpoint(ckpt_path, ckpt_bytes);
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
    if (report) std::fprintf(stderr, "resuming %s at step %lld of %lld\n", ckpt_path.c_str(), (long long)step,
                                 (long long)total);
  }

  auto save = [&](int64_t done) {
    if (K > 1 && !same_everywhere(comm, params_hash(params)))
      throw Error("step " + std::to_string(done) + ": the weights of the " + std::to_string(K) +
                  " processes differ (internal error); not checkpointing");
    if (!root) return;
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

  Log log{(fs::path(o.checkpoint_dir) / "train.csv").string(), {}, root};
  std::vector<std::string> cols = {"step", "epoch", "lr", "loss"};
  for (const auto& t : terms) cols.push_back("loss_" + t.role);
  cols.push_back("steps_per_s");
  cols.push_back("val_miou");
  log.open(cols, step);

  const int64_t in_rows = spec.input_grid.count(), out_rows = spec.output_grid.count();
  std::vector<float> input, weights;
  std::vector<uint8_t> labels;
  ParamTable<float> grads;
  Progress progress("train " + o.arch, total, report);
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
    const int64_t g0 = b * o.batch, g1 = std::min(S, g0 + o.batch), gn = g1 - g0;
    // This process's contiguous share of the global batch [g0, g1): the
    // shares in rank order are the batch in order.
    const int64_t me = comm.rank();
    const int64_t i0 = g0 + me * (gn / K) + std::min<int64_t>(me, gn % K);
    const int n = int(gn / K + (me < gn % K ? 1 : 0));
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
                                    threads, grads, Taxonomy::default_taxonomy(), &comm);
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
      res.last_val_miou = validate(spec, params, val, threads, comm);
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
    if (root) write_sscm(o.out, frozen(spec, params, o, step, last_loss));
    res.finished = true;
  }
  comm.barrier();  // the run ends when rank 0 has written everything
  return res;
}

}  // namespace

TrainResult train_model(const TrainOptions& o) {
  const dist::Comm& comm = dist::Comm::world();
  if (!comm.distributed()) return train_model_here(o, comm);
  try {
    return train_model_here(o, comm);
  } catch (const std::exception& e) {
    // The other processes may be waiting in a collective: end them all (with
    // this message) rather than leave them hanging.
    comm.abort("process " + std::to_string(comm.rank()) + " of " + std::to_string(comm.size()) + ": " + e.what());
  }
}

}  // namespace ssc
