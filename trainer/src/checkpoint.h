// Training checkpoints: everything a run needs to continue bit-identically
// (weights incl. running statistics, momentum buffers, schedule position, the
// epoch's data order, RNG state) plus a fingerprint of the options that fix
// the result, in one file written atomically (ssc::write_file_atomic).
//
// Layout (little-endian): "SSCTRAIN", u32 version, then length-prefixed
// fields, then a 64-bit FNV-1a hash of every byte before it. Any truncation,
// bit flip or unknown version is an ssc::Error naming the file.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace ssc::train {

inline constexpr uint32_t kCheckpointVersion = 1;

struct CheckpointTensor {
  std::string name;
  std::vector<float> value;
  std::vector<float> momentum;  // empty for buffers (running statistics)
};

struct Checkpoint {
  std::string fingerprint;  // options that must match on resume
  int64_t step = 0;         // steps done = index of the next step to run
  int64_t total_steps = 0;
  uint64_t rng_state = 0;
  bool sgd_started = false;
  std::vector<int64_t> order;  // the current epoch's scene order
  double last_loss = 0;
  std::vector<CheckpointTensor> tensors;
};

std::vector<uint8_t> serialize_checkpoint(const Checkpoint& c);
Checkpoint parse_checkpoint(const std::string& name, const std::vector<uint8_t>& bytes);
void write_checkpoint(const std::string& path, const Checkpoint& c);
Checkpoint read_checkpoint(const std::string& path);

}  // namespace ssc::train
