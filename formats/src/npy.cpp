// NumPy .npy reader/writer (format versions 1.0, 2.0, 3.0; little-endian; C order).
#include "ssc/formats/npy.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <string_view>

#include "ssc/formats/error.h"

namespace ssc {

namespace {

struct DTypeInfo {
  DType type;
  const char* name;
  size_t size;
  const char* descr;  // what we write
};

constexpr DTypeInfo kDTypes[] = {
    {DType::f32, "float32", 4, "<f4"}, {DType::u8, "uint8", 1, "|u1"},   {DType::i32, "int32", 4, "<i4"},
    {DType::i64, "int64", 8, "<i8"},   {DType::f64, "float64", 8, "<f8"}, {DType::f16, "float16", 2, "<f2"},
    {DType::bf16, "bfloat16", 2, "<V2"}, {DType::u16, "uint16", 2, "<u2"}, {DType::i16, "int16", 2, "<i2"},
    {DType::i8, "int8", 1, "|i1"},     {DType::boolean, "bool", 1, "|b1"},
};

const DTypeInfo& info(DType t) {
  for (const auto& d : kDTypes)
    if (d.type == t) return d;
  throw Error("internal: unknown dtype");
}

// Maps a numpy descr string to a DType. Byte order must be little-endian
// ('<'), or '|' / '=' for one-byte types; bfloat16 has no numpy descr and is
// never read from .npy.
bool parse_descr(std::string_view d, DType& out, std::string& why) {
  if (d.size() < 3) {
    why = "unsupported dtype '" + std::string(d) + "'";
    return false;
  }
  const char order = d[0];
  const std::string_view code = d.substr(1);
  static const struct {
    const char* code;
    DType type;
  } table[] = {{"f4", DType::f32}, {"u1", DType::u8},  {"i4", DType::i32}, {"i8", DType::i64},
               {"f8", DType::f64}, {"f2", DType::f16}, {"u2", DType::u16}, {"i2", DType::i16},
               {"i1", DType::i8},  {"b1", DType::boolean}};
  for (const auto& e : table) {
    if (code != e.code) continue;
    const bool one_byte = info(e.type).size == 1;
    if (order == '<' || order == '|' || (order == '=' && std::endian::native == std::endian::little)) {
      if (order == '|' && !one_byte) break;
      out = e.type;
      return true;
    }
    if (order == '>' && one_byte) {
      out = e.type;
      return true;
    }
    why = "big-endian dtype '" + std::string(d) + "' is not supported (save it little-endian)";
    return false;
  }
  why = "unsupported dtype '" + std::string(d) + "' (supported: float32, uint8, int32, int64, float64, float16, "
        "uint16, int16, int8, bool)";
  return false;
}

// A tiny parser for the header dict, e.g.
//   {'descr': '<f4', 'fortran_order': False, 'shape': (240, 144, 240), }
class HeaderParser {
 public:
  HeaderParser(const std::string& name, std::string_view text) : name_(name), s_(text) {}

  void parse(std::string& descr, bool& fortran, std::vector<int64_t>& shape) {
    bool have_descr = false, have_fortran = false, have_shape = false;
    skip_ws();
    expect('{');
    while (true) {
      skip_ws();
      if (peek() == '}') {
        ++i_;
        break;
      }
      const std::string key = parse_string();
      skip_ws();
      expect(':');
      skip_ws();
      if (key == "descr") {
        descr = parse_string();
        have_descr = true;
      } else if (key == "fortran_order") {
        fortran = parse_bool();
        have_fortran = true;
      } else if (key == "shape") {
        shape = parse_tuple();
        have_shape = true;
      } else {
        bad("unexpected key '" + key + "' in the header");
      }
      skip_ws();
      if (peek() == ',') {
        ++i_;
        continue;
      }
      skip_ws();
      expect('}');
      break;
    }
    if (!have_descr || !have_fortran || !have_shape)
      bad("header lacks one of 'descr', 'fortran_order', 'shape'");
  }

 private:
  [[noreturn]] void bad(const std::string& what) { fail(name_, "invalid .npy header: " + what); }
  char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
  void skip_ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  void expect(char c) {
    if (peek() != c) bad(std::string("expected '") + c + "'");
    ++i_;
  }
  std::string parse_string() {
    const char q = peek();
    if (q != '\'' && q != '"') bad("expected a quoted string");
    ++i_;
    const size_t start = i_;
    while (i_ < s_.size() && s_[i_] != q) ++i_;
    if (i_ >= s_.size()) bad("unterminated string");
    std::string out(s_.substr(start, i_ - start));
    ++i_;
    return out;
  }
  bool parse_bool() {
    if (s_.substr(i_, 4) == "True") {
      i_ += 4;
      return true;
    }
    if (s_.substr(i_, 5) == "False") {
      i_ += 5;
      return false;
    }
    bad("fortran_order is neither True nor False");
  }
  std::vector<int64_t> parse_tuple() {
    std::vector<int64_t> dims;
    expect('(');
    while (true) {
      skip_ws();
      if (peek() == ')') {
        ++i_;
        break;
      }
      if (peek() < '0' || peek() > '9') bad("shape holds something that is not a non-negative integer");
      int64_t v = 0;
      while (peek() >= '0' && peek() <= '9') {
        if (v > (std::numeric_limits<int64_t>::max() - 9) / 10) bad("shape dimension is absurdly large");
        v = v * 10 + (peek() - '0');
        ++i_;
      }
      if (peek() == 'L') ++i_;  // Python 2 longs
      dims.push_back(v);
      if (dims.size() > 32) bad("shape has more than 32 dimensions");
      skip_ws();
      if (peek() == ',') {
        ++i_;
        continue;
      }
      skip_ws();
      expect(')');
      break;
    }
    return dims;
  }

  const std::string& name_;
  std::string_view s_;
  size_t i_ = 0;
};

std::string shape_str(const std::vector<int64_t>& shape) {
  std::string s = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ",";
  return s + ")";
}

std::vector<int64_t> volume_shape(GridDims d) { return {d.z, d.y, d.x}; }

template <class T>
Volume<T> read_volume(const std::string& path, DType want, GridDims expect) {
  NpyArray a = read_npy(path);
  if (a.dtype != want)
    fail(path, std::string("dtype is ") + dtype_name(a.dtype) + ", expected " + dtype_name(want));
  if (a.shape.size() != 3) fail(path, "shape is " + shape_str(a.shape) + ", expected a volume (z, y, x)");
  for (int64_t s : a.shape)
    if (s <= 0 || s > 4096) fail(path, "shape " + shape_str(a.shape) + " is not a plausible volume");
  GridDims dims{static_cast<int>(a.shape[2]), static_cast<int>(a.shape[1]), static_cast<int>(a.shape[0])};
  if (expect.count() != 0 && !(dims == expect))
    fail(path, "shape is " + shape_str(a.shape) + ", expected " + shape_str(volume_shape(expect)));
  Volume<T> v;
  v.dims = dims;
  v.data.resize(static_cast<size_t>(dims.count()));
  std::memcpy(v.data.data(), a.bytes.data(), a.bytes.size());
  return v;
}

template <class T>
void write_volume_impl(const std::string& path, const Volume<T>& v, DType t) {
  if (v.data.size() != static_cast<size_t>(v.dims.count()))
    fail(path, "internal: volume data size does not match its dims");
  NpyArray a;
  a.dtype = t;
  a.shape = volume_shape(v.dims);
  a.bytes.resize(v.data.size() * sizeof(T));
  std::memcpy(a.bytes.data(), v.data.data(), a.bytes.size());
  write_npy(path, a);
}

}  // namespace

const char* dtype_name(DType t) { return info(t).name; }
size_t dtype_size(DType t) { return info(t).size; }

int64_t NpyArray::numel() const {
  int64_t n = 1;
  for (int64_t s : shape) n *= s;
  return n;
}

NpyArray parse_npy(const std::string& name, const uint8_t* data, size_t size) {
  static const uint8_t kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
  if (size < 10) fail(name, "truncated .npy: " + std::to_string(size) + " bytes, shorter than the preamble");
  if (std::memcmp(data, kMagic, 6) != 0) fail(name, "not a .npy file (bad magic)");
  const int major = data[6], minor = data[7];
  size_t header_len = 0, pos = 0;
  if (major == 1) {
    header_len = size_t(data[8]) | size_t(data[9]) << 8;
    pos = 10;
  } else if (major == 2 || major == 3) {
    if (size < 12) fail(name, "truncated .npy preamble");
    header_len = size_t(data[8]) | size_t(data[9]) << 8 | size_t(data[10]) << 16 | size_t(data[11]) << 24;
    pos = 12;
  } else {
    fail(name, "unsupported .npy format version " + std::to_string(major) + "." + std::to_string(minor));
  }
  if (header_len > size - pos)
    fail(name, "truncated .npy: header of " + std::to_string(header_len) + " bytes runs past the end of the file");
  const std::string_view header(reinterpret_cast<const char*>(data + pos), header_len);
  pos += header_len;

  std::string descr;
  bool fortran = false;
  std::vector<int64_t> shape;
  HeaderParser(name, header).parse(descr, fortran, shape);
  if (fortran) fail(name, "fortran_order arrays are not supported (save with C order)");
  NpyArray a;
  std::string why;
  if (!parse_descr(descr, a.dtype, why)) fail(name, why);
  a.shape = shape;

  // Overflow-checked element and byte counts before any allocation.
  const size_t elem = dtype_size(a.dtype);
  uint64_t n = 1;
  for (int64_t s : shape) {
    if (s != 0 && n > std::numeric_limits<uint64_t>::max() / static_cast<uint64_t>(s) / elem)
      fail(name, "shape " + shape_str(shape) + " is absurdly large");
    n *= static_cast<uint64_t>(s);
  }
  const uint64_t want = n * elem, have = size - pos;
  if (have < want)
    fail(name, "truncated .npy: shape " + shape_str(shape) + " needs " + std::to_string(want) + " data bytes, file has " +
                   std::to_string(have));
  if (have > want)
    fail(name, "corrupt .npy: " + std::to_string(have - want) + " bytes past the data of shape " + shape_str(shape));
  a.bytes.assign(data + pos, data + pos + want);
  return a;
}

NpyArray read_npy(const std::string& path) {
  const std::string bytes = read_file(path);
  return parse_npy(path, reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
}

std::vector<uint8_t> serialize_npy(const NpyArray& a) {
  if (a.dtype == DType::bf16) throw Error("bfloat16 arrays cannot be stored as .npy (numpy has no bfloat16)");
  for (int64_t s : a.shape)
    if (s < 0) throw Error("serialize_npy: negative dimension in shape " + shape_str(a.shape));
  if (static_cast<uint64_t>(a.numel()) * dtype_size(a.dtype) != a.bytes.size())
    throw Error("serialize_npy: " + std::to_string(a.bytes.size()) + " bytes do not match shape " +
                shape_str(a.shape) + " of " + dtype_name(a.dtype));
  std::string dict = std::string("{'descr': '") + info(a.dtype).descr + "', 'fortran_order': False, 'shape': " +
                     shape_str(a.shape) + ", }";
  // Pad with spaces so that the data starts on a 64-byte boundary, as numpy does.
  int major = 1;
  size_t preamble = 10;
  size_t total = preamble + dict.size() + 1;
  if (total + 63 > 65535 + preamble) {
    major = 2;
    preamble = 12;
    total = preamble + dict.size() + 1;
  }
  const size_t padded = (total + 63) / 64 * 64;
  dict.append(padded - total, ' ');
  dict.push_back('\n');
  const size_t header_len = dict.size();
  std::vector<uint8_t> out(preamble + header_len + a.bytes.size());
  const uint8_t magic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
  std::memcpy(out.data(), magic, 6);
  out[6] = static_cast<uint8_t>(major);
  out[7] = 0;
  for (size_t i = 0; i + 8 < preamble; ++i) out[8 + i] = static_cast<uint8_t>((header_len >> (8 * i)) & 0xFF);
  std::memcpy(out.data() + preamble, dict.data(), header_len);
  if (!a.bytes.empty()) std::memcpy(out.data() + preamble + header_len, a.bytes.data(), a.bytes.size());
  return out;
}

void write_npy(const std::string& path, const NpyArray& a) {
  std::vector<uint8_t> bytes;
  try {
    bytes = serialize_npy(a);
  } catch (const Error& e) {
    fail(path, e.what());
  }
  write_file_atomic(path, bytes);
}

FloatVolume read_float_volume(const std::string& path, GridDims expect) {
  return read_volume<float>(path, DType::f32, expect);
}
LabelVolume read_label_volume(const std::string& path, GridDims expect) {
  return read_volume<uint8_t>(path, DType::u8, expect);
}
void write_volume(const std::string& path, const FloatVolume& v) { write_volume_impl(path, v, DType::f32); }
void write_volume(const std::string& path, const LabelVolume& v) { write_volume_impl(path, v, DType::u8); }

}  // namespace ssc
