// F-TSDF speed: a 640x480 depth frame to a 240x144x240 F-TSDF (issue 2 target:
// <= 150 ms median on 2 cores). Usage:
//   bench_tsdf [SAMPLE_DIR] [--runs N] [--threads T]
// SAMPLE_DIR holds NYU0001_0000.{png,bin} (default: $SSC_NYU_SAMPLE, else
// ../shared/data/nyu-sample relative to the working directory).
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"

int main(int argc, char** argv) {
  std::string dir;
  if (const char* env = std::getenv("SSC_NYU_SAMPLE")) dir = env;
  else dir = "../shared/data/nyu-sample";
  int runs = 15, threads = 2;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--runs" && i + 1 < argc) runs = std::max(1, std::atoi(argv[++i]));
    else if (a == "--threads" && i + 1 < argc) threads = std::max(1, std::atoi(argv[++i]));
    else dir = a;
  }
  try {
    const ssc::SceneBin bin = ssc::read_scene_bin_header(dir + "/NYU0001_0000.bin");
    const ssc::DepthImage depth = ssc::read_depth(dir + "/NYU0001_0000.png", ssc::DepthEncoding::sscnet_png, 640, 480);
    omp_set_num_threads(threads);
    ssc::compute_tsdf(depth, ssc::Intrinsics{}, bin.pose, bin.origin);  // warm-up
    // Two ways a caller uses it: a fresh result per frame (compute_tsdf), and
    // a streaming caller that reuses its result volumes (compute_tsdf_into).
    for (const bool reuse : {false, true}) {
      std::vector<double> ms;
      ssc::TsdfResult kept;
      for (int r = 0; r < runs; ++r) {
        const auto t0 = std::chrono::steady_clock::now();
        size_t n;
        if (reuse) {
          ssc::compute_tsdf_into(kept, depth, ssc::Intrinsics{}, bin.pose, bin.origin);
          n = kept.tsdf.data.size();
        } else {
          const auto res = ssc::compute_tsdf(depth, ssc::Intrinsics{}, bin.pose, bin.origin);
          n = res.tsdf.data.size();
        }
        const auto t1 = std::chrono::steady_clock::now();
        if (n != size_t(ssc::kGrid240.count())) return 3;
        ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
      }
      std::sort(ms.begin(), ms.end());
      std::printf("bench_tsdf: 640x480 -> 240x144x240 F-TSDF (%s), %d threads, %d runs: median %.1f ms, min %.1f ms, "
                  "max %.1f ms\n",
                  reuse ? "reused output" : "fresh output", threads, runs, ms[ms.size() / 2], ms.front(), ms.back());
    }
  } catch (const ssc::Error& e) {
    std::fprintf(stderr, "bench_tsdf: %s\n", e.what());
    return 1;
  }
  return 0;
}
