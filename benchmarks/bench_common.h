// What the benchmarks that run on the NYU sample share: where the sample and
// the shipped Real-Time model are, and the median of a series.
#pragma once

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

namespace ssc::bench {

// $SSC_NYU_SAMPLE, else the first of ../shared/data/nyu-sample,
// ../../shared/data/nyu-sample (from the working directory) and the one
// beside the source tree that holds NYU0001_0000.bin.
inline std::string find_sample() {
  namespace fs = std::filesystem;
  if (const char* env = std::getenv("SSC_NYU_SAMPLE")) return env;
  for (const fs::path& p : {fs::path("../shared/data/nyu-sample"), fs::path("../../shared/data/nyu-sample"),
                           fs::path(__FILE__).parent_path().parent_path().parent_path() / "shared/data/nyu-sample"})
    if (fs::exists(p / "NYU0001_0000.bin")) return p.string();
  return "../shared/data/nyu-sample";
}

// models/realtime.sscm from the working directory, its parent, or the source tree.
inline std::string find_model() {
  namespace fs = std::filesystem;
  for (const fs::path& p : {fs::path("models/realtime.sscm"), fs::path("../models/realtime.sscm"),
                           fs::path(__FILE__).parent_path().parent_path() / "models/realtime.sscm"})
    if (fs::exists(p)) return p.string();
  return "models/realtime.sscm";
}

inline double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

}  // namespace ssc::bench
