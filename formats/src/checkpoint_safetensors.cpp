// safetensors: u64 little-endian header length N, N bytes of JSON
//   {"name": {"dtype": "F32", "shape": [..], "data_offsets": [begin, end]}, ...,
//    "__metadata__": {"k": "v"}}
// then the data, which the tensors must cover exactly (no gaps, no overlaps).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>

#include "checkpoint_common.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"

namespace ssc {
namespace {

constexpr uint64_t kMaxHeaderBytes = 100ull << 20;  // the reference implementation's limit

struct Json {
  enum Kind { null, boolean, number, string, array, object } kind = null;
  bool b = false;
  double num = 0.0;
  bool integral = false;
  int64_t i = 0;
  std::string s;
  std::vector<Json> arr;
  std::vector<std::pair<std::string, Json>> obj;
};

// A strict JSON parser for the header: depth-limited, no trailing garbage.
class JsonParser {
 public:
  JsonParser(const std::string& file, std::string_view t) : file_(file), t_(t) {}
  Json parse() {
    Json v = value(0);
    ws();
    if (p_ != t_.size()) bad("unexpected text after the header object");
    return v;
  }

 private:
  [[noreturn]] void bad(const std::string& what) const {
    fail(file_, "safetensors header JSON: " + what + " (at byte " + std::to_string(p_) + ")");
  }
  void ws() {
    while (p_ < t_.size() && (t_[p_] == ' ' || t_[p_] == '\t' || t_[p_] == '\n' || t_[p_] == '\r')) ++p_;
  }
  char peek() {
    ws();
    if (p_ >= t_.size()) bad("unexpected end");
    return t_[p_];
  }
  void expect(char c) {
    if (peek() != c) bad(std::string("expected '") + c + "'");
    ++p_;
  }
  Json value(int depth) {
    if (depth > 16) bad("nested too deeply");
    const char c = peek();
    Json v;
    if (c == '{') {
      v.kind = Json::object;
      ++p_;
      if (peek() == '}') {
        ++p_;
        return v;
      }
      while (true) {
        if (peek() != '"') bad("expected a key string");
        std::string key = str();
        expect(':');
        for (const auto& e : v.obj)
          if (e.first == key) bad("key '" + key + "' appears twice");
        v.obj.emplace_back(std::move(key), value(depth + 1));
        if (peek() == ',') {
          ++p_;
          continue;
        }
        expect('}');
        return v;
      }
    }
    if (c == '[') {
      v.kind = Json::array;
      ++p_;
      if (peek() == ']') {
        ++p_;
        return v;
      }
      while (true) {
        v.arr.push_back(value(depth + 1));
        if (peek() == ',') {
          ++p_;
          continue;
        }
        expect(']');
        return v;
      }
    }
    if (c == '"') {
      v.kind = Json::string;
      v.s = str();
      return v;
    }
    if (t_.compare(p_, 4, "true") == 0) {
      p_ += 4;
      v.kind = Json::boolean;
      v.b = true;
      return v;
    }
    if (t_.compare(p_, 5, "false") == 0) {
      p_ += 5;
      v.kind = Json::boolean;
      return v;
    }
    if (t_.compare(p_, 4, "null") == 0) {
      p_ += 4;
      return v;
    }
    if (c == '-' || (c >= '0' && c <= '9')) {
      const size_t start = p_;
      if (t_[p_] == '-') ++p_;
      bool integral = true;
      while (p_ < t_.size() && ((t_[p_] >= '0' && t_[p_] <= '9') || t_[p_] == '.' || t_[p_] == 'e' || t_[p_] == 'E' ||
                                t_[p_] == '+' || t_[p_] == '-')) {
        if (!(t_[p_] >= '0' && t_[p_] <= '9')) integral = false;
        ++p_;
      }
      const std::string num(t_.substr(start, p_ - start));
      v.kind = Json::number;
      char* end = nullptr;
      v.num = std::strtod(num.c_str(), &end);
      if (end != num.c_str() + num.size() || num == "-") bad("malformed number '" + num + "'");
      if (integral && num.size() <= 18) {
        v.integral = true;
        v.i = std::strtoll(num.c_str(), nullptr, 10);
      }
      return v;
    }
    bad("unexpected character");
  }
  std::string str() {
    ++p_;  // opening quote
    std::string s;
    while (true) {
      if (p_ >= t_.size()) bad("unterminated string");
      const char c = t_[p_++];
      if (c == '"') return s;
      if (static_cast<unsigned char>(c) < 0x20) bad("control character in a string");
      if (c != '\\') {
        s += c;
        continue;
      }
      if (p_ >= t_.size()) bad("unterminated escape");
      const char e = t_[p_++];
      switch (e) {
        case '"': s += '"'; break;
        case '\\': s += '\\'; break;
        case '/': s += '/'; break;
        case 'b': s += '\b'; break;
        case 'f': s += '\f'; break;
        case 'n': s += '\n'; break;
        case 'r': s += '\r'; break;
        case 't': s += '\t'; break;
        case 'u': {
          if (p_ + 4 > t_.size()) bad("short \\u escape");
          const std::string hex(t_.substr(p_, 4));
          p_ += 4;
          char* end = nullptr;
          const unsigned long cp = std::strtoul(hex.c_str(), &end, 16);
          if (end != hex.c_str() + 4) bad("bad \\u escape");
          // Encode the BMP code point as UTF-8 (surrogate pairs are kept as is; names are ASCII in practice).
          if (cp < 0x80) s += static_cast<char>(cp);
          else if (cp < 0x800) {
            s += static_cast<char>(0xC0 | (cp >> 6));
            s += static_cast<char>(0x80 | (cp & 0x3F));
          } else {
            s += static_cast<char>(0xE0 | (cp >> 12));
            s += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
            s += static_cast<char>(0x80 | (cp & 0x3F));
          }
          break;
        }
        default: bad(std::string("bad escape '\\") + e + "'");
      }
    }
  }

  const std::string& file_;
  std::string_view t_;
  size_t p_ = 0;
};

const Json* member(const Json& o, const char* key) {
  for (const auto& [k, v] : o.obj)
    if (k == key) return &v;
  return nullptr;
}

bool dtype_from_safetensors(const std::string& s, DType& out) {
  static const std::map<std::string, DType> m = {{"F32", DType::f32}, {"F16", DType::f16},   {"BF16", DType::bf16},
                                                 {"F64", DType::f64}, {"I64", DType::i64},   {"I32", DType::i32},
                                                 {"I16", DType::i16}, {"I8", DType::i8},     {"U8", DType::u8},
                                                 {"U16", DType::u16}, {"BOOL", DType::boolean}};
  auto it = m.find(s);
  if (it == m.end()) return false;
  out = it->second;
  return true;
}

}  // namespace

WeightMap read_safetensors(const std::string& path) {
  const std::string bytes = read_file(path);
  if (bytes.size() < 8) fail(path, "safetensors: file is too short for the header length (truncated?)");
  uint64_t n;
  std::memcpy(&n, bytes.data(), 8);
  if (n > kMaxHeaderBytes) fail(path, "safetensors: header length " + std::to_string(n) + " exceeds the limit");
  if (n > bytes.size() - 8) fail(path, "safetensors: header length " + std::to_string(n) + " runs past the end of the file (truncated?)");
  const std::string_view header(bytes.data() + 8, static_cast<size_t>(n));
  const Json root = JsonParser(path, header).parse();
  if (root.kind != Json::object) fail(path, "safetensors: header is not a JSON object");
  const uint64_t data_start = 8 + n;
  const uint64_t data_size = bytes.size() - data_start;

  struct Item {
    std::string name;
    DType dtype;
    std::vector<int64_t> shape;
    uint64_t begin, end;
  };
  std::vector<Item> items;
  for (const auto& [name, v] : root.obj) {
    if (name == "__metadata__") {
      if (v.kind != Json::object) fail(path, "safetensors: __metadata__ is not an object");
      for (const auto& [mk, mv] : v.obj)
        if (mv.kind != Json::string) fail(path, "safetensors: __metadata__ value '" + mk + "' is not a string");
      continue;
    }
    const std::string at = "safetensors: tensor '" + name + "'";
    if (v.kind != Json::object) fail(path, at + " is not an object");
    const Json* dt = member(v, "dtype");
    const Json* shape = member(v, "shape");
    const Json* offs = member(v, "data_offsets");
    if (!dt || dt->kind != Json::string) fail(path, at + " has no dtype string");
    if (!shape || shape->kind != Json::array) fail(path, at + " has no shape array");
    if (!offs || offs->kind != Json::array || offs->arr.size() != 2) fail(path, at + " has no [begin, end] data_offsets");
    Item it;
    it.name = name;
    if (!dtype_from_safetensors(dt->s, it.dtype)) fail(path, at + " has unknown dtype '" + dt->s + "'");
    for (const auto& d : shape->arr) {
      if (d.kind != Json::number || !d.integral || d.i < 0) fail(path, at + " has a shape entry that is not a non-negative integer");
      it.shape.push_back(d.i);
    }
    for (const auto& o : offs->arr)
      if (o.kind != Json::number || !o.integral || o.i < 0) fail(path, at + " has data_offsets that are not non-negative integers");
    it.begin = static_cast<uint64_t>(offs->arr[0].i);
    it.end = static_cast<uint64_t>(offs->arr[1].i);
    if (it.begin > it.end || it.end > data_size)
      fail(path, at + " data_offsets [" + std::to_string(it.begin) + ", " + std::to_string(it.end) +
                     "] lie outside the " + std::to_string(data_size) + "-byte data area (truncated?)");
    const int64_t numel = detail::checked_element_count(path, name, it.shape, static_cast<int64_t>(data_size));
    if (static_cast<uint64_t>(numel) * dtype_size(it.dtype) != it.end - it.begin)
      fail(path, at + " has " + std::to_string(it.end - it.begin) + " bytes but its shape and dtype need " +
                     std::to_string(static_cast<uint64_t>(numel) * dtype_size(it.dtype)));
    items.push_back(std::move(it));
  }
  // The data area must be covered exactly, in order, without holes or overlaps.
  std::vector<const Item*> sorted;
  for (const auto& it : items) sorted.push_back(&it);
  std::sort(sorted.begin(), sorted.end(), [](const Item* a, const Item* b) { return a->begin < b->begin || (a->begin == b->begin && a->end < b->end); });
  uint64_t cursor = 0;
  for (const Item* it : sorted) {
    if (it->begin != cursor)
      fail(path, "safetensors: tensor '" + it->name + "' starts at byte " + std::to_string(it->begin) + " but the previous data ends at " +
                     std::to_string(cursor) + (it->begin < cursor ? " (overlap)" : " (gap)"));
    cursor = it->end;
  }
  if (cursor != data_size)
    fail(path, "safetensors: tensors cover " + std::to_string(cursor) + " of the " + std::to_string(data_size) + " data bytes");

  WeightMap out;
  const auto* data = reinterpret_cast<const uint8_t*>(bytes.data() + data_start);
  for (const auto& it : items)
    detail::add_weight(out, path, it.name, it.dtype, it.shape, data + it.begin, 0, detail::contiguous_strides(it.shape));
  if (out.empty()) fail(path, "holds no floating-point tensors");
  return out;
}

}  // namespace ssc
