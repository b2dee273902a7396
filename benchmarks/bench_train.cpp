// Training-step time of the trainer (forward, weighted cross-entropy of every
// rank, backward, SGD update) on dense grids, as `ssc train` runs it (default
// 60x36x60, Real-Time's input; --grid 240,144,240 for SSCNet and EdgeNet-D).
//
//   bench_train [--arch realtime|cgs-realtime|...] [--batch N] [--threads T]
//               [--steps S] [--warmup W] [--grid X,Y,Z]
//
// Prints one line per configuration: median and min..max of S timed steps
// after W warm-up steps (the warm-up fills the executor's buffer arena and the
// kernel-map caches), the median CPU time (user + system, all threads) per
// step, the peak resident set size of the process and the minor page faults
// per timed step, as `key value` pairs so a driver can parse them.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "autograd.h"
#include "optim.h"
#include "ssc/formats/error.h"
#include "ssc/models.h"
#include "train_step.h"

using namespace ssc;
using namespace ssc::train;

int main(int argc, char** argv) {
  try {
    std::string arch = "realtime";
    int batch = 2, threads = 2, steps = 5, warmup = 1;
    GridDims grid{60, 36, 60};
    for (int i = 1; i < argc; ++i) {
      const std::string a = argv[i];
      auto next = [&]() -> std::string {
        if (i + 1 >= argc) throw Error("bench_train: " + a + " needs a value");
        return argv[++i];
      };
      if (a == "--arch") arch = next();
      else if (a == "--batch") batch = std::stoi(next());
      else if (a == "--threads") threads = std::stoi(next());
      else if (a == "--steps") steps = std::stoi(next());
      else if (a == "--warmup") warmup = std::stoi(next());
      else if (a == "--grid") {
        const std::string g = next();
        if (std::sscanf(g.c_str(), "%d,%d,%d", &grid.x, &grid.y, &grid.z) != 3) throw Error("bench_train: bad --grid");
      } else throw Error("bench_train: unknown option " + a);
    }
    if (batch < 1 || steps < 1 || warmup < 0 || grid.count() <= 0 || grid.count() > 240 * 144 * 240)
      throw Error("bench_train: bad sizes");
    const ModelSpec spec = build_model(arch);
    TrainGraph<float> g(spec.graph, grid);
    ParamTable<float> p = init_params(arch, spec.graph, 7);
    Sgd sgd(p, {0.9, 5e-4});
    ParamTable<float> grads;
    const auto terms = loss_terms(g.output_roles(), {1, 1, 1, 1});
    GridDims out{0, 0, 0};
    for (const auto& r : g.output_roles()) out = g.grid_of(r);
    SplitMix rng(11);
    std::vector<float> input(size_t(batch * grid.count()));
    for (auto& v : input) v = float(rng.uniform(-1, 1));
    std::vector<uint8_t> labels(size_t(batch * out.count()));
    std::vector<float> weights(labels.size());
    for (size_t e = 0; e < labels.size(); ++e) {
      labels[e] = uint8_t(rng.below(12));
      weights[e] = float(rng.below(3));
    }
    std::vector<double> times, cpu_times;
    double loss = 0;
    auto usage = [] {
      rusage u{};
      getrusage(RUSAGE_SELF, &u);
      return u;
    };
    auto cpu_s = [](const rusage& u) {
      return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + 1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
    };
    int64_t faults = 0;
    for (int k = 0; k < warmup + steps; ++k) {
      const rusage u0 = usage();
      const auto t0 = std::chrono::steady_clock::now();
      loss = train_step(g, p, &sgd, input.data(), batch, labels.data(), weights.data(), terms, 0.01, threads, grads)
                 .loss;
      const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const rusage u1 = usage();
      if (k >= warmup) {
        times.push_back(s);
        cpu_times.push_back(cpu_s(u1) - cpu_s(u0));
        faults += int64_t(u1.ru_minflt - u0.ru_minflt);
      }
    }
    std::sort(times.begin(), times.end());
    std::sort(cpu_times.begin(), cpu_times.end());
    const double peak_rss_mb = double(usage().ru_maxrss) / 1024.0;  // Linux: ru_maxrss is in KiB
    std::printf("impl ssc arch %s batch %d threads %d grid %d,%d,%d median_s %.4f min_s %.4f max_s %.4f cpu_s %.4f "
                "steps %d loss %.6f page_faults_per_step %lld peak_rss_mb %.1f\n",
                arch.c_str(), batch, threads, grid.x, grid.y, grid.z, times[times.size() / 2], times.front(),
                times.back(), cpu_times[cpu_times.size() / 2], steps, loss, static_cast<long long>(faults / steps),
                peak_rss_mb);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
}
