// Readers for trained weights from other frameworks, into ssc::WeightMap (fp32):
//   - PyTorch `.pt` state_dict files (torch >= 1.6 zip format) through a
//     whitelisting unpickler that executes nothing;
//   - safetensors;
//   - NumPy `.npz` (stored or deflated members, ZIP64).
// f16, bf16 and f64 tensors are converted to fp32; integer/bool tensors are
// refused except the ignorable int64 `*.num_batches_tracked`, which is dropped.
// Legacy (pre-1.6) `.pt` files and TorchScript archives are refused with a
// message saying how to re-save them. Every problem is an ssc::Error naming the
// file and what is wrong.
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <string_view>

#include "ssc/formats/graph.h"

namespace ssc {

enum class CheckpointFormat { pytorch, safetensors, npz };
const char* checkpoint_format_name(CheckpointFormat f);  // "pytorch", "safetensors", "npz"

// By content (zip magic + member names, safetensors header), not by extension.
CheckpointFormat detect_checkpoint_format(const std::string& path);

// Dispatches on detect_checkpoint_format.
WeightMap read_checkpoint(const std::string& path);
WeightMap read_pytorch_checkpoint(const std::string& path);
WeightMap read_safetensors(const std::string& path);
WeightMap read_npz_weights(const std::string& path);

// SHA-256 (FIPS 180-4) as 64 lowercase hex digits; used for the source
// checkpoint hash recorded in .sscm metadata.
std::string sha256_hex(std::string_view bytes);
std::array<uint8_t, 32> sha256(std::string_view bytes);

}  // namespace ssc
