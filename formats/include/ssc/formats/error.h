// Errors and safe output files, shared by every ssc library.
#pragma once
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>

namespace ssc {

// Every failure ssc reports is an ssc::Error whose what() is one line that
// names the file (when there is one) and what is wrong with it, e.g.
//   "scene.bin: RLE runs sum to 8294401 voxels, past the volume (8294400)".
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

// Throws ssc::Error("<path>: <what>").
[[noreturn]] void fail(std::string_view path, std::string_view what);

// Reads a whole file; a missing or unreadable file is an ssc::Error.
std::string read_file(const std::string& path);

// Writes to "<path>.tmp.<pid>" and renames it over `path` only once every byte
// is on disk, so a failure never leaves a half-written or clobbered output.
void write_file_atomic(const std::string& path, std::span<const uint8_t> bytes);
void write_file_atomic(const std::string& path, std::string_view bytes);

}  // namespace ssc
