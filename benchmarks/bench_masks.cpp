// bench_masks: time of one 240x144x240 mask-code volume (ssc::compute_mask_codes,
// BVH build included) on the NYU sample, or on a synthetic full-room scene
// where every voxel is inside the room (the worst case: a ray per voxel).
//   bench_masks [--sample DIR] [--repeat N]
// Prints min and median wall time and the minimum process CPU time per volume.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "ssc/formats/sscnet.h"
#include "ssc/visibility.h"

using namespace ssc;

// Wall time of one volume; `cpu` gets the process CPU time (all threads) it took,
// which stays meaningful when other jobs share the two cores.
static double time_one(const DepthImage& d, const SceneBin& s, std::array<int64_t, 7>& counts, double& cpu) {
  const std::clock_t c0 = std::clock();
  const auto t0 = std::chrono::steady_clock::now();
  const FloatVolume c = compute_mask_codes(d, Intrinsics{}, s.pose, s.origin, s.labels);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  cpu = double(std::clock() - c0) / CLOCKS_PER_SEC;
  counts = count_codes(c);
  return secs;
}

static void report(const char* what, std::vector<double> t, std::vector<double> cpu, const std::array<int64_t, 7>& n) {
  std::sort(t.begin(), t.end());
  std::sort(cpu.begin(), cpu.end());
  std::printf("%-34s threads %d  wall min %.3f s median %.3f s  cpu min %.3f s  (codes 0:%lld 1:%lld -1:%lld -2:%lld -3:%lld -4:%lld -5:%lld)\n",
              what, omp_get_max_threads(), t.front(), t[t.size() / 2], cpu.front(), (long long)n[0], (long long)n[1], (long long)n[2],
              (long long)n[3], (long long)n[4], (long long)n[5], (long long)n[6]);
}

int main(int argc, char** argv) {
  // Default: the sample beside the source tree (../shared/data/nyu-sample), or SSC_NYU_SAMPLE.
  std::string dir = (std::filesystem::path(__FILE__).parent_path().parent_path().parent_path() / "shared/data/nyu-sample").string();
  if (const char* env = std::getenv("SSC_NYU_SAMPLE")) dir = env;
  int repeat = 5;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--sample")) dir = argv[i + 1];
    else if (!std::strcmp(argv[i], "--repeat")) repeat = std::max(1, std::atoi(argv[i + 1]));
  }
  try {
    const SceneBin scene = read_scene_bin(dir + "/NYU0001_0000.bin");
    const DepthImage depth = read_depth(dir + "/NYU0001_0000.png");
    std::array<int64_t, 7> n{};
    std::vector<double> t, cpu;
    double c = 0;
    for (int r = 0; r < repeat; ++r) {
      t.push_back(time_one(depth, scene, n, c));
      cpu.push_back(c);
    }
    report("NYU0001_0000 (real room mask)", t, cpu, n);
    // Worst case: the same frame with every voxel inside the room.
    SceneBin full = scene;
    for (auto& l : full.labels.data)
      if (l == 255) l = 0;
    t.clear();
    cpu.clear();
    for (int r = 0; r < repeat; ++r) {
      t.push_back(time_one(depth, full, n, c));
      cpu.push_back(c);
    }
    report("NYU0001_0000, no voxel outside", t, cpu, n);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_masks: %s\n", e.what());
    return 1;
  }
  return 0;
}
