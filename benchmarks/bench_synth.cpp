// Throughput of `ssc synth` scene generation and the class histogram of the
// generated ground truth.
//
//   bench_synth [--scenes N] [--repeats R] [--threads T] [--style nyu|nyucad] [--write DIR] [--hist N]
//
// Each repeat generates N scenes in parallel over T threads (in memory, or
// through write_dataset into DIR with --write, which adds RLE/PNG encoding and
// fsync'd atomic writes); the median of the R repeats is reported in scenes/s.
// --hist N prints the 12-class voxel histogram (and occupied-only shares) over
// N scenes.
#include <omp.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "ssc/formats/taxonomy.h"
#include "ssc/synth.h"

int main(int argc, char** argv) {
  int scenes = 8, repeats = 5, threads = 2, hist_n = 0;
  std::string style = "nyu", write_dir;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--scenes") scenes = std::atoi(argv[i + 1]);
    else if (a == "--repeats") repeats = std::atoi(argv[i + 1]);
    else if (a == "--threads") threads = std::atoi(argv[i + 1]);
    else if (a == "--style") style = argv[i + 1];
    else if (a == "--write") write_dir = argv[i + 1];
    else if (a == "--hist") hist_n = std::atoi(argv[i + 1]);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 2;
    }
  }
  const ssc::synth::Style st = ssc::synth::parse_style(style);
  if (scenes > 0 && repeats > 0) {
    std::vector<double> rates;
    for (int r = 0; r < repeats; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      if (!write_dir.empty()) {
        ssc::synth::DatasetOptions o;
        o.out_dir = write_dir;
        o.count = scenes;
        o.seed = static_cast<uint64_t>(r);
        o.style = st;
        o.threads = threads;
        o.progress = false;
        ssc::synth::write_dataset(o);
      } else {
        int64_t sink = 0;
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads) reduction(+ : sink)
        for (int i = 0; i < scenes; ++i) {
          const ssc::synth::Scene s = ssc::synth::generate_scene(static_cast<uint64_t>(r), i + 1, st);
          sink += s.bin.labels.data[static_cast<size_t>(i)] + static_cast<int64_t>(s.depth.metres[1000] > 0);
        }
        if (sink < 0) std::puts("");
      }
      const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      rates.push_back(scenes / sec);
      std::printf("repeat %d: %d scenes in %.3f s = %.2f scenes/s\n", r, scenes, sec, scenes / sec);
    }
    std::sort(rates.begin(), rates.end());
    std::printf("median: %.2f scenes/s (%s, %d threads, %s)\n", rates[rates.size() / 2], style.c_str(), threads,
                write_dir.empty() ? "in memory" : "written to disk");
  }
  if (hist_n > 0) {
    std::array<int64_t, 256> h{};
    std::array<int64_t, 37> raw{};
#pragma omp parallel num_threads(threads)
    {
      std::array<int64_t, 256> local{};
      std::array<int64_t, 37> local_raw{};
#pragma omp for schedule(static)
      for (int i = 1; i <= hist_n; ++i) {
        const ssc::synth::Layout L = ssc::synth::make_layout(ssc::synth::scene_seed(1, i));
        const ssc::LabelVolume v = ssc::synth::voxelise(L, ssc::synth::volume_origin(ssc::synth::camera_pose(L.camera)));
        for (uint8_t l : v.data) {
          local[ssc::map36to12(l)]++;
          if (l <= 36) local_raw[l]++;
        }
      }
#pragma omp critical
      for (size_t k = 0; k < 256; ++k) h[k] += local[k], k < 37 ? raw[k] += local_raw[k] : 0;
    }
    static const char* names[12] = {"empty", "ceiling", "floor", "wall", "window", "chair",
                                    "bed", "sofa", "table", "tvs", "furniture", "objects"};
    int64_t occ = 0;
    for (int c = 1; c <= 11; ++c) occ += h[static_cast<size_t>(c)];
    std::printf("12-class histogram over %d scenes (seed 1), 240x144x240 voxels:\n", hist_n);
    std::printf("| class | voxels | share of occupied |\n|---|---|---|\n");
    for (int c = 0; c < 12; ++c)
      std::printf("| %d %s | %lld | %s |\n", c, names[c], static_cast<long long>(h[static_cast<size_t>(c)]),
                  c == 0 ? "-" : (std::to_string(100.0 * h[static_cast<size_t>(c)] / occ).substr(0, 5) + "%").c_str());
    std::printf("| 255 outside | %lld | - |\n", static_cast<long long>(h[255]));
    std::printf("raw ids present:");
    for (int k = 1; k <= 36; ++k)
      if (raw[static_cast<size_t>(k)]) std::printf(" %d", k);
    std::printf("\n");
  }
  return 0;
}
