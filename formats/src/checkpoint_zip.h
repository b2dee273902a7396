// A small read-only ZIP reader (stored and deflated members, ZIP64) for .pt and
// .npz checkpoints. Private to ssc::formats.
#pragma once
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace ssc::detail {

inline bool looks_like_zip(std::string_view bytes) {
  return bytes.size() >= 4 && bytes.substr(0, 4) == std::string_view("PK\x03\x04", 4);
}

class ZipArchive {
 public:
  struct Entry {
    std::string name;
    uint16_t method = 0;  // 0 stored, 8 deflated
    uint16_t flags = 0;
    uint32_t crc32 = 0;
    uint64_t compressed_size = 0, size = 0, local_header_offset = 0;
    uint64_t data_offset = 0;  // start of the member's bytes, resolved from the local header
  };

  // Parses the central directory of `bytes` (kept by reference: it must outlive
  // the archive). `path` names the file in errors.
  ZipArchive(std::string path, std::string_view bytes);

  const std::vector<Entry>& entries() const { return entries_; }
  const Entry* find(std::string_view name) const;
  // The member's uncompressed bytes, CRC-checked.
  std::string read(const Entry& e) const;
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::string_view bytes_;
  std::vector<Entry> entries_;
};

}  // namespace ssc::detail
