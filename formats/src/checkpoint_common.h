// Shared by the checkpoint readers: dtype policy and strided fp32 conversion.
// Private to ssc::formats.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/npy.h"

namespace ssc::detail {

inline constexpr size_t kMaxCheckpointRank = 8;

// True for names PyTorch's BatchNorm adds that carry no weights.
bool ignorable_integer_tensor(const std::string& name);

// Converts a (possibly strided) tensor to a C-order fp32 HostTensor and adds it
// to `out`. `base` points at the storage's first element; offsets and strides
// are in elements and must already be checked against the storage size.
// f32/f16/bf16/f64 are converted; an int64 `*num_batches_tracked` is dropped;
// any other dtype is refused naming the tensor. A duplicate name is refused.
void add_weight(WeightMap& out, const std::string& file, const std::string& name, DType dtype,
                const std::vector<int64_t>& shape, const uint8_t* base, int64_t offset,
                const std::vector<int64_t>& strides);

// C-order strides of `shape`.
std::vector<int64_t> contiguous_strides(const std::vector<int64_t>& shape);

// Element count of `shape`, refusing negative dims, rank > 8 and overflow past
// `max_elems` (naming the tensor).
int64_t checked_element_count(const std::string& file, const std::string& name, const std::vector<int64_t>& shape,
                              int64_t max_elems);

}  // namespace ssc::detail
