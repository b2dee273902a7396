// `ssc models`: the Table V columns (parameters, dense FLOPs) of each
// architecture, measured on the graphs ssc builds.
#include <cstdio>
#include <memory>
#include <sstream>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/models.h"

namespace {

struct Options {
  std::string arch, ranks = "1,2,3", json, csv;
};

struct Row {
  std::string arch;
  std::vector<int> ranks;
  ssc::GridDims grid;
  float voxel = 0;
  ssc::ModelCost cost;
  size_t nodes = 0;
};

// The paper's Table V (NYUCAD, its own re-implementations; params in k, GFLOP),
// printed beside ssc's measured numbers for comparison.
struct Paper {
  const char* arch;
  double kparams, gflop;
};
constexpr Paper kTableV[] = {{"sscnet", 930, 327},     {"cgs-sscnet", 1117, 363},   {"edgenet-d", 3440, 191},
                             {"cgs-edgenet-d", 3593, 231}, {"realtime", 79, 3.2}, {"cgs-realtime", 190, 32}};

std::vector<int> parse_ranks(const std::string& s) {
  std::vector<int> r;
  std::stringstream ss(s);
  std::string tok;
  while (std::getline(ss, tok, ',')) {
    if (tok.size() != 1 || tok[0] < '0' || tok[0] > '9')
      throw ssc::Error("--ranks: '" + tok + "' is not a rank (give a comma-separated subset of 1,2,3)");
    r.push_back(tok[0] - '0');
  }
  return r;
}

std::string join(const std::vector<int>& v, const char* sep) {
  std::string s;
  for (size_t i = 0; i < v.size(); ++i) s += (i ? sep : "") + std::to_string(v[i]);
  return s;
}

std::string fmt(double v, int prec) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}

void run(const Options& o) {
  std::vector<std::string> archs = o.arch.empty() ? ssc::model_architectures() : std::vector<std::string>{o.arch};
  ssc::ModelOptions mo;
  mo.cgs_ranks = parse_ranks(o.ranks);
  std::vector<Row> rows;
  for (const auto& a : archs) {
    const ssc::ModelSpec spec = ssc::build_model(a, mo);
    rows.push_back({a, spec.cgs_ranks, spec.input_grid, spec.input_voxel_size,
                    ssc::model_cost(spec.graph, spec.input_grid), spec.graph.nodes.size()});
  }

  std::printf("| arch | ranks | input (x,y,z) @ voxel | nodes | params | params (k) | GFLOP (dense) | Table V params (k) | Table V GFLOP |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|\n");
  for (const auto& r : rows) {
    std::string tk = "-", tg = "-";
    for (const auto& p : kTableV)
      if (r.arch == p.arch && (r.ranks.empty() || r.ranks.size() == 3)) {
        tk = fmt(p.kparams, 0);
        tg = fmt(p.gflop, 1);
      }
    std::printf("| %s | %s | %dx%dx%d @ %.2f m | %zu | %lld | %s | %s | %s | %s |\n", r.arch.c_str(),
                r.ranks.empty() ? "-" : join(r.ranks, ",").c_str(), r.grid.x, r.grid.y, r.grid.z, double(r.voxel),
                r.nodes, (long long)r.cost.params, fmt(double(r.cost.params) / 1e3, 1).c_str(),
                fmt(double(r.cost.flops_dense) / 1e9, 2).c_str(), tk.c_str(), tg.c_str());
  }

  if (!o.json.empty()) {
    std::string j = "[\n";
    for (size_t i = 0; i < rows.size(); ++i) {
      const Row& r = rows[i];
      j += "  {\"arch\": \"" + r.arch + "\", \"ranks\": [" + join(r.ranks, ", ") + "], \"input_grid\": [" +
           std::to_string(r.grid.x) + ", " + std::to_string(r.grid.y) + ", " + std::to_string(r.grid.z) +
           "], \"voxel_size\": " + fmt(r.voxel, 2) + ", \"nodes\": " + std::to_string(r.nodes) +
           ", \"params\": " + std::to_string(r.cost.params) + ", \"flops_dense\": " + std::to_string(r.cost.flops_dense) +
           "}" + (i + 1 < rows.size() ? "," : "") + "\n";
    }
    j += "]\n";
    ssc::write_file_atomic(o.json, j);
  }
  if (!o.csv.empty()) {
    std::string c = "arch,ranks,input_x,input_y,input_z,voxel_size,nodes,params,flops_dense\n";
    for (const auto& r : rows)
      c += r.arch + "," + join(r.ranks, ";") + "," + std::to_string(r.grid.x) + "," + std::to_string(r.grid.y) + "," +
           std::to_string(r.grid.z) + "," + fmt(r.voxel, 2) + "," + std::to_string(r.nodes) + "," +
           std::to_string(r.cost.params) + "," + std::to_string(r.cost.flops_dense) + "\n";
    ssc::write_file_atomic(o.csv, c);
  }
}

ssc::tools::Command reg("models", "Print parameters and dense FLOPs (Table V columns) of the model architectures",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("--arch", o->arch, "One architecture (default: all six)");
                          app.add_option("--ranks", o->ranks, "CGS ranks for the cgs-* architectures, e.g. 1,3")
                              ->default_str("1,2,3");
                          app.add_option("--json", o->json, "Also write the rows as JSON");
                          app.add_option("--csv", o->csv, "Also write the rows as CSV");
                          return [o] { run(*o); };
                        });

}  // namespace
