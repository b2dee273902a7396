// A progress bar for long-running commands: "label [#####.....] 12/40 3.1/s ETA 9s".
// Draws to stderr, at most ~10 times a second, and only when stderr is a terminal
// unless forced; thread-safe tick().
#pragma once
#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace ssc {

class Progress {
 public:
  Progress(std::string label, int64_t total, bool enabled = true);
  ~Progress();  // finishes the line
  void tick(int64_t n = 1);
  void set_suffix(const std::string& suffix);  // e.g. "loss 0.83 lr 0.01"
  void finish();

 private:
  void draw(bool final_line);
  std::string label_, suffix_;
  int64_t total_;
  std::atomic<int64_t> done_{0};
  bool enabled_, finished_ = false;
  std::chrono::steady_clock::time_point start_, last_draw_;
  std::mutex mutex_;
};

}  // namespace ssc
