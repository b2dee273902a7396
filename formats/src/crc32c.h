// CRC32C (Castagnoli, reflected polynomial 0x82F63B78), as used by the .sscm
// format for its header, sections and tensors. Private to ssc::formats.
#pragma once
#include <cstddef>
#include <cstdint>

namespace ssc::detail {

// crc32c("123456789") == 0xE3069283. `crc` continues a previous value.
uint32_t crc32c(const void* data, size_t size, uint32_t crc = 0);

}  // namespace ssc::detail
