#include "checkpoint_zip.h"

#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <limits>
#include <set>

#include "ssc/formats/error.h"

namespace ssc::detail {
namespace {

constexpr uint32_t kLocalSig = 0x04034b50, kCentralSig = 0x02014b50, kEocdSig = 0x06054b50;
constexpr uint32_t kEocd64Sig = 0x06064b50, kEocd64LocatorSig = 0x07064b50;
constexpr uint64_t kMaxEntries = 1u << 20;
constexpr uint64_t kMaxMemberBytes = 16ull << 30;
constexpr uint64_t kMaxDeflateRatio = 1100;  // deflate cannot exceed ~1032:1

template <class T>
T le(std::string_view b, uint64_t off) {
  T v;
  std::memcpy(&v, b.data() + off, sizeof v);
  return v;
}

}  // namespace

ZipArchive::ZipArchive(std::string path, std::string_view bytes) : path_(std::move(path)), bytes_(bytes) {
  const uint64_t n = bytes.size();
  auto bad = [&](const std::string& what) { fail(path_, "zip: " + what); };
  auto need = [&](uint64_t off, uint64_t len, const char* what) {
    if (off > n || len > n - off) bad(std::string(what) + " runs past the end of the file (truncated?)");
  };
  if (n < 22) bad("too short for an end-of-central-directory record (truncated?)");
  // The EOCD is the last record; a trailing comment of up to 65535 bytes may follow it.
  uint64_t eocd = std::numeric_limits<uint64_t>::max();
  const uint64_t lowest = n >= 22 + 65535 ? n - 22 - 65535 : 0;
  for (uint64_t p = n - 22 + 1; p-- > lowest;) {
    if (le<uint32_t>(bytes, p) == kEocdSig && p + 22 + le<uint16_t>(bytes, p + 20) == n) {
      eocd = p;
      break;
    }
  }
  if (eocd == std::numeric_limits<uint64_t>::max()) bad("no end-of-central-directory record (truncated or not a zip)");
  uint64_t count = le<uint16_t>(bytes, eocd + 10);
  uint64_t cd_size = le<uint32_t>(bytes, eocd + 12);
  uint64_t cd_offset = le<uint32_t>(bytes, eocd + 16);
  if (le<uint16_t>(bytes, eocd + 4) != 0 || le<uint16_t>(bytes, eocd + 6) != 0) bad("multi-disk archives are not supported");
  if (eocd >= 20 && le<uint32_t>(bytes, eocd - 20) == kEocd64LocatorSig) {
    const uint64_t rec = le<uint64_t>(bytes, eocd - 20 + 8);
    need(rec, 56, "ZIP64 end-of-central-directory record");
    if (le<uint32_t>(bytes, rec) != kEocd64Sig) bad("bad ZIP64 end-of-central-directory signature");
    count = le<uint64_t>(bytes, rec + 32);
    cd_size = le<uint64_t>(bytes, rec + 40);
    cd_offset = le<uint64_t>(bytes, rec + 48);
  }
  if (count > kMaxEntries) bad("claims " + std::to_string(count) + " members, over the limit");
  need(cd_offset, cd_size, "central directory");
  if (count * 46 > cd_size) bad("central directory is too small for its " + std::to_string(count) + " members");

  std::set<std::string> names;
  uint64_t p = cd_offset;
  const uint64_t cd_end = cd_offset + cd_size;
  for (uint64_t i = 0; i < count; ++i) {
    if (p + 46 > cd_end) bad("central directory entry " + std::to_string(i) + " runs past the directory");
    if (le<uint32_t>(bytes, p) != kCentralSig) bad("bad central directory signature at entry " + std::to_string(i));
    Entry e;
    e.flags = le<uint16_t>(bytes, p + 8);
    e.method = le<uint16_t>(bytes, p + 10);
    e.crc32 = le<uint32_t>(bytes, p + 16);
    e.compressed_size = le<uint32_t>(bytes, p + 20);
    e.size = le<uint32_t>(bytes, p + 24);
    const uint16_t name_len = le<uint16_t>(bytes, p + 28), extra_len = le<uint16_t>(bytes, p + 30),
                   comment_len = le<uint16_t>(bytes, p + 32);
    e.local_header_offset = le<uint32_t>(bytes, p + 42);
    if (p + 46 + name_len + extra_len + comment_len > cd_end) bad("central directory entry " + std::to_string(i) + " is truncated");
    e.name.assign(bytes.data() + p + 46, name_len);
    // ZIP64 extended information: the 64-bit values, in order, for fields saturated at 0xFFFFFFFF.
    uint64_t x = p + 46 + name_len;
    const uint64_t x_end = x + extra_len;
    while (x + 4 <= x_end) {
      const uint16_t id = le<uint16_t>(bytes, x), len = le<uint16_t>(bytes, x + 2);
      if (x + 4 + len > x_end) bad("member '" + e.name + "': extra field runs past its entry");
      if (id == 0x0001) {
        uint64_t q = x + 4;
        auto take = [&](uint64_t& field) {
          if (field != 0xFFFFFFFFu) return;
          if (q + 8 > x + 4 + len) bad("member '" + e.name + "': ZIP64 extra field is too short");
          field = le<uint64_t>(bytes, q);
          q += 8;
        };
        take(e.size);
        take(e.compressed_size);
        take(e.local_header_offset);
      }
      x += 4 + len;
    }
    p += 46 + name_len + extra_len + comment_len;

    if (e.flags & 0x1) bad("member '" + e.name + "' is encrypted");
    if (e.method != 0 && e.method != 8)
      bad("member '" + e.name + "' uses compression method " + std::to_string(e.method) + " (only stored and deflate are supported)");
    if (e.size > kMaxMemberBytes) bad("member '" + e.name + "' claims " + std::to_string(e.size) + " bytes, over the limit");
    if (e.method == 0 && e.size != e.compressed_size) bad("stored member '" + e.name + "' has different sizes");
    if (e.method == 8 && e.size > e.compressed_size * kMaxDeflateRatio + 1024)
      bad("member '" + e.name + "' claims an impossible compression ratio");
    need(e.local_header_offset, 30, "local header");
    if (le<uint32_t>(bytes, e.local_header_offset) != kLocalSig) bad("member '" + e.name + "': bad local header signature");
    const uint64_t data = e.local_header_offset + 30 + le<uint16_t>(bytes, e.local_header_offset + 26) +
                          le<uint16_t>(bytes, e.local_header_offset + 28);
    if (data > n || e.compressed_size > n - data) bad("member '" + e.name + "' runs past the end of the file (truncated?)");
    e.data_offset = data;
    if (!names.insert(e.name).second) bad("member '" + e.name + "' appears twice");
    entries_.push_back(std::move(e));
  }
}

const ZipArchive::Entry* ZipArchive::find(std::string_view name) const {
  for (const auto& e : entries_)
    if (e.name == name) return &e;
  return nullptr;
}

std::string ZipArchive::read(const Entry& e) const {
  auto bad = [&](const std::string& what) { fail(path_, "zip member '" + e.name + "': " + what); };
  std::string out;
  const char* src = bytes_.data() + e.data_offset;
  if (e.method == 0) {
    out.assign(src, static_cast<size_t>(e.size));
  } else {
    out.resize(static_cast<size_t>(e.size));
    z_stream zs{};
    if (inflateInit2(&zs, -MAX_WBITS) != Z_OK) bad("cannot initialise zlib");
    uint64_t in_left = e.compressed_size, out_done = 0;
    int rc = Z_OK;
    zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(src));
    while (rc == Z_OK) {
      // zlib counts in uInt; feed at most 1 GiB at a time.
      if (zs.avail_in == 0 && in_left > 0) {
        zs.avail_in = static_cast<uInt>(std::min<uint64_t>(in_left, 1u << 30));
        in_left -= zs.avail_in;
      }
      const uint64_t out_room = e.size - out_done;
      zs.next_out = reinterpret_cast<Bytef*>(out.data() + out_done);
      zs.avail_out = static_cast<uInt>(std::min<uint64_t>(out_room, 1u << 30));
      const uInt before = zs.avail_out;
      const uInt in_before = zs.avail_in;
      rc = inflate(&zs, Z_NO_FLUSH);
      out_done += before - zs.avail_out;
      if (rc == Z_BUF_ERROR || (rc == Z_OK && before == zs.avail_out && in_before == zs.avail_in)) {
        // No progress: either output is full (stream longer than declared) or input ran out.
        inflateEnd(&zs);
        bad(out_done == e.size ? "inflates to more bytes than its declared size" : "deflate stream is truncated");
      }
    }
    inflateEnd(&zs);
    if (rc != Z_STREAM_END) bad(std::string("corrupt deflate stream") + (zs.msg ? std::string(" (") + zs.msg + ")" : ""));
    if (out_done != e.size)
      bad("inflates to " + std::to_string(out_done) + " bytes, declared " + std::to_string(e.size));
  }
  uLong crc = crc32(0L, Z_NULL, 0);
  for (size_t off = 0; off < out.size();) {
    const size_t chunk = std::min<size_t>(out.size() - off, 1u << 30);
    crc = crc32(crc, reinterpret_cast<const Bytef*>(out.data() + off), static_cast<uInt>(chunk));
    off += chunk;
  }
  if (static_cast<uint32_t>(crc) != e.crc32) bad("CRC-32 mismatch (corrupt member)");
  return out;
}

}  // namespace ssc::detail
