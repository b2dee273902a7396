// `ssc convert`: a trained checkpoint (PyTorch .pt state_dict, safetensors or
// .npz) -> a frozen .sscm model. The checkpoint must hold exactly the tensors
// of the architecture's graph (names as in tools/pytorch/ssc_models.py), with
// their shapes; batch norm is folded, metadata filled, the file written atomically.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <memory>
#include <sstream>

#include "command.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscm.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/models.h"

namespace {

constexpr const char* kConverterVersion = "ssc convert 0.1.0";

struct Options {
  std::string arch, ranks = "1,2,3", in, out, dataset, strip_prefix;
  int64_t epochs = 0;
  uint64_t seed = 0;
  bool ranks_given = false;
};

std::vector<int> parse_ranks(const std::string& s) {
  std::vector<int> r;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    if (tok.size() != 1 || tok[0] < '1' || tok[0] > '3')
      throw ssc::Error("--ranks: '" + tok + "' is not a coarse rank (give a comma-separated subset of 1,2,3)");
    r.push_back(tok[0] - '0');
  }
  if (r.empty()) throw ssc::Error("--ranks: give a comma-separated subset of 1,2,3");
  return r;
}

std::string shape_str(const std::vector<int64_t>& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) r += (i ? "," : "") + std::to_string(s[i]);
  return r + "]";
}

// Every difference between the checkpoint and the graph's param list, in one line.
void check_against_graph(const std::string& path, const std::string& arch, const ssc::GraphDef& graph,
                         const ssc::WeightMap& weights) {
  std::vector<std::string> problems;
  for (const auto& p : graph.params) {
    auto it = weights.find(p.name);
    if (it == weights.end()) problems.push_back("missing '" + p.name + "' " + shape_str(p.shape));
    else if (it->second.shape != p.shape)
      problems.push_back("'" + p.name + "' has shape " + shape_str(it->second.shape) + ", expected " + shape_str(p.shape));
  }
  for (const auto& [name, t] : weights) {
    const bool known = std::any_of(graph.params.begin(), graph.params.end(), [&](const ssc::ParamSpec& p) { return p.name == name; });
    if (!known) problems.push_back("unexpected '" + name + "' " + shape_str(t.shape));
  }
  if (!problems.empty()) {
    std::string msg = "does not match architecture '" + arch + "' (" + std::to_string(problems.size()) + " problem" +
                      (problems.size() > 1 ? "s" : "") + "): ";
    const size_t shown = std::min<size_t>(problems.size(), 6);
    for (size_t i = 0; i < shown; ++i) msg += (i ? "; " : "") + problems[i];
    if (shown < problems.size()) msg += "; and " + std::to_string(problems.size() - shown) + " more";
    ssc::fail(path, msg);
  }
  for (const auto& [name, t] : weights)
    for (float v : t.values)
      if (!std::isfinite(v)) ssc::fail(path, "tensor '" + name + "' contains NaN or infinity");
}

void run(const Options& o) {
  ssc::ModelOptions mo;
  const bool cgs = o.arch.rfind("cgs-", 0) == 0;
  if (o.ranks_given && !cgs) throw ssc::Error("--ranks applies only to the cgs-* architectures, not '" + o.arch + "'");
  if (cgs) mo.cgs_ranks = parse_ranks(o.ranks);
  if (o.epochs < 0) throw ssc::Error("--epochs must not be negative");
  ssc::ModelSpec spec = ssc::build_model(o.arch, mo);

  ssc::Progress progress("convert", 4);
  const std::string bytes = ssc::read_file(o.in);
  const std::string sha = ssc::sha256_hex(bytes);
  ssc::WeightMap raw = ssc::read_checkpoint(o.in);
  progress.tick();

  ssc::WeightMap weights;
  for (auto& [name, t] : raw) {
    std::string n = name;
    if (!o.strip_prefix.empty()) {
      if (n.rfind(o.strip_prefix, 0) != 0)
        ssc::fail(o.in, "tensor '" + name + "' does not start with --strip-prefix '" + o.strip_prefix + "'");
      n = n.substr(o.strip_prefix.size());
    }
    if (!weights.emplace(n, std::move(t)).second) ssc::fail(o.in, "two tensors map to '" + n + "'");
  }
  check_against_graph(o.in, o.arch, spec.graph, weights);
  progress.tick();

  ssc::freeze_graph(spec.graph, weights);
  progress.tick();

  ssc::SscmModel model;
  model.graph = std::move(spec.graph);
  model.weights = std::move(weights);
  ssc::ModelMetadata& m = model.meta;
  m.arch = o.arch;
  m.arch_version = 1;
  m.input_grid = spec.input_grid;
  m.input_voxel_size = spec.input_voxel_size;
  m.truncation_voxels = spec.truncation_voxels;
  m.tsdf_variant = spec.tsdf_variant;
  m.output_grid = spec.output_grid;
  m.taxonomy = ssc::Taxonomy::default_taxonomy();
  m.cgs_ranks.assign(spec.cgs_ranks.begin(), spec.cgs_ranks.end());
  m.dataset = o.dataset;
  m.epochs = o.epochs;
  m.seed = o.seed;
  m.source_checkpoint = std::filesystem::path(o.in).filename().string();
  m.source_sha256 = sha;
  m.writer = kConverterVersion;
  m.extra["source_format"] = ssc::checkpoint_format_name(ssc::detect_checkpoint_format(o.in));
  ssc::write_sscm(o.out, model);
  progress.tick();
  progress.finish();

  int64_t params = 0;
  for (const auto& [n, t] : model.weights) params += static_cast<int64_t>(t.values.size());
  std::printf("wrote %s: %s%s, %zu nodes, %zu tensors, %lld parameters (source sha256 %s)\n", o.out.c_str(),
              o.arch.c_str(), cgs ? (" ranks " + o.ranks).c_str() : "", model.graph.nodes.size(), model.weights.size(),
              static_cast<long long>(params), sha.substr(0, 16).c_str());
}

ssc::tools::Command reg("convert", "Convert a PyTorch .pt / safetensors / .npz checkpoint into a frozen .sscm model",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("--arch", o->arch, "Architecture: sscnet, edgenet-d, realtime, cgs-sscnet, cgs-edgenet-d, cgs-realtime")
                              ->required();
                          auto* ranks = app.add_option("--ranks", o->ranks, "CGS coarse ranks present in the checkpoint (cgs-* only)");
                          app.add_option("--in", o->in, "Checkpoint: .pt state_dict (torch >= 1.6), .safetensors or .npz")->required();
                          app.add_option("--out", o->out, "Output .sscm file (written atomically)")->required();
                          app.add_option("--dataset", o->dataset, "Training dataset name recorded in the metadata");
                          app.add_option("--epochs", o->epochs, "Training epochs recorded in the metadata");
                          app.add_option("--seed", o->seed, "Training seed recorded in the metadata");
                          app.add_option("--strip-prefix", o->strip_prefix, "Remove this prefix from every tensor name (e.g. 'module.')");
                          return [o, ranks] {
                            o->ranks_given = ranks->count() > 0;
                            run(*o);
                          };
                        });

}  // namespace
