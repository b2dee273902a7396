// .sscm reader and writer; the byte layout is docs/sscm-format.md.
#include "ssc/formats/sscm.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cereal/archives/portable_binary.hpp>
#include <cerrno>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <istream>
#include <limits>
#include <set>
#include <sstream>
#include <streambuf>

#include "crc32c.h"
#include "ssc/formats/error.h"

namespace ssc {

static_assert(std::endian::native == std::endian::little,
              ".sscm fixed-size fields are little-endian and read in place");

namespace {

// ---------------------------------------------------------------- fixed layout

struct Header {
  char magic[8];             //   0  "SSCMODEL"
  uint16_t version_major;    //   8
  uint16_t version_minor;    //  10
  uint32_t header_size;      //  12  128 in version 1.0
  uint64_t file_size;        //  16  total file size in bytes
  uint64_t table_offset;     //  24  tensor table: entries then names
  uint64_t table_size;       //  32
  uint32_t tensor_count;     //  40
  uint32_t flags;            //  44  0 in version 1.0
  uint64_t graph_offset;     //  48  cereal portable binary GraphDef
  uint64_t graph_size;       //  56
  uint64_t metadata_offset;  //  64  cereal portable binary ModelMetadata
  uint64_t metadata_size;    //  72
  uint64_t data_offset;      //  80  tensor data, every tensor 64-byte aligned
  uint64_t data_size;        //  88
  uint32_t table_crc32c;     //  96  over the whole table section
  uint32_t graph_crc32c;     // 100
  uint32_t metadata_crc32c;  // 104
  uint8_t reserved[16];      // 108  zero
  uint32_t header_crc32c;    // 124  over bytes [0, 124)
};
static_assert(sizeof(Header) == 128);
static_assert(offsetof(Header, file_size) == 16 && offsetof(Header, tensor_count) == 40 &&
              offsetof(Header, graph_offset) == 48 && offsetof(Header, table_crc32c) == 96 &&
              offsetof(Header, reserved) == 108 && offsetof(Header, header_crc32c) == 124);

struct TensorEntry {
  uint32_t name_offset;  //  0  into the names area (which follows the entries)
  uint32_t name_length;  //  4
  uint8_t dtype;         //  8  SscmDType
  uint8_t layout;        //  9  SscmLayout
  uint8_t rank;          // 10  0..8
  uint8_t reserved0;     // 11  zero
  uint32_t crc32c;       // 12  of the tensor's bytes
  uint64_t offset;       // 16  absolute, multiple of 64
  uint64_t byte_size;    // 24
  int64_t dims[8];       // 32  first `rank` used, the rest zero
};
static_assert(sizeof(TensorEntry) == 96);
static_assert(offsetof(TensorEntry, crc32c) == 12 && offsetof(TensorEntry, dims) == 32);

constexpr uint32_t kHeaderSize = sizeof(Header);
constexpr uint32_t kEntrySize = sizeof(TensorEntry);
constexpr int kMaxGridAxis = 4096;
constexpr size_t kMaxListLength = 1u << 20;

std::string hex32(uint32_t v) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%08x", v);
  return buf;
}

std::string range_text(uint64_t off, uint64_t size) {
  return "offset " + std::to_string(off) + ", " + std::to_string(size) + " bytes";
}

bool valid_tensor_name(std::string_view s) {
  if (s.empty() || s.size() > kSscmMaxNameLength) return false;
  return std::all_of(s.begin(), s.end(), [](char c) { return c >= 0x21 && c <= 0x7e; });
}

// --------------------------------------------------------- cereal helpers

// A read-only streambuf over a byte range (no copy) that reports its position.
class MemBuf : public std::streambuf {
 public:
  MemBuf(const uint8_t* p, size_t n) {
    char* b = reinterpret_cast<char*>(const_cast<uint8_t*>(p));
    setg(b, b, b + n);
  }
  pos_type seekoff(off_type off, std::ios_base::seekdir dir, std::ios_base::openmode) override {
    if (off != 0 || dir != std::ios_base::cur) return pos_type(off_type(-1));
    return pos_type(gptr() - eback());
  }
  size_t remaining() const { return static_cast<size_t>(egptr() - gptr()); }
};

struct Out {
  cereal::PortableBinaryOutputArchive& ar;
  void u8(uint8_t v) { ar(v); }
  void i32(int32_t v) { ar(v); }
  void i64(int64_t v) { ar(v); }
  void u64(uint64_t v) { ar(v); }
  void f32(float v) { ar(v); }
  void f64(double v) { ar(v); }
  void str(const std::string& s) {
    u64(s.size());
    ar(cereal::binary_data(s.data(), s.size()));
  }
  void strs(const std::vector<std::string>& v) {
    u64(v.size());
    for (const auto& s : v) str(s);
  }
};

// Reads with every count checked against a cap and against the bytes left in
// the section, so a crafted length never drives an allocation.
struct In {
  cereal::PortableBinaryInputArchive& ar;
  MemBuf& buf;
  const std::string& file;
  std::string section;

  [[noreturn]] void bad(const std::string& what) const { fail(file, section + ": " + what); }
  uint8_t u8() { uint8_t v; ar(v); return v; }
  int32_t i32() { int32_t v; ar(v); return v; }
  int64_t i64() { int64_t v; ar(v); return v; }
  uint64_t u64() { uint64_t v; ar(v); return v; }
  float f32() { float v; ar(v); return v; }
  double f64() { double v; ar(v); return v; }
  size_t count(const char* what, size_t cap, size_t min_element_bytes = 1) {
    const uint64_t n = u64();
    if (n > cap) bad(std::string(what) + " count " + std::to_string(n) + " exceeds the limit " + std::to_string(cap));
    if (n * min_element_bytes > buf.remaining())
      bad(std::string(what) + " count " + std::to_string(n) + " needs more bytes than the section has left (" +
          std::to_string(buf.remaining()) + ")");
    return static_cast<size_t>(n);
  }
  std::string str(const char* what, size_t cap = kSscmMaxNameLength) {
    const uint64_t n = u64();
    if (n > cap) bad(std::string(what) + " is " + std::to_string(n) + " bytes long, over the limit " + std::to_string(cap));
    if (n > buf.remaining()) bad(std::string(what) + " length " + std::to_string(n) + " runs past the end of the section");
    std::string s(static_cast<size_t>(n), '\0');
    ar(cereal::binary_data(s.data(), s.size()));
    return s;
  }
  std::vector<std::string> strs(const char* what, size_t cap = kMaxListLength) {
    std::vector<std::string> v(count(what, cap, 8));
    for (auto& s : v) s = str(what);
    return v;
  }
};

// ----------------------------------------------------------- graph section

void save_graph(Out& o, const GraphDef& g) {
  o.strs(g.inputs);
  o.u64(g.nodes.size());
  for (const auto& n : g.nodes) {
    o.str(n.name);
    o.str(n.op);
    o.strs(n.inputs);
    o.u64(n.attrs.size());
    for (const auto& [key, value] : n.attrs) {
      o.str(key);
      o.u8(static_cast<uint8_t>(value.index()));
      if (auto* i = std::get_if<int64_t>(&value)) o.i64(*i);
      else if (auto* d = std::get_if<double>(&value)) o.f64(*d);
      else if (auto* s = std::get_if<std::string>(&value)) o.str(*s);
      else if (auto* vi = std::get_if<std::vector<int64_t>>(&value)) {
        o.u64(vi->size());
        for (int64_t x : *vi) o.i64(x);
      } else {
        const auto& vd = std::get<std::vector<double>>(value);
        o.u64(vd.size());
        for (double x : vd) o.f64(x);
      }
    }
    o.strs(n.params);
  }
  o.u64(g.outputs.size());
  for (const auto& [role, node] : g.outputs) {
    o.str(role);
    o.str(node);
  }
  o.u64(g.params.size());
  for (const auto& p : g.params) {
    o.str(p.name);
    o.u64(p.shape.size());
    for (int64_t d : p.shape) o.i64(d);
  }
}

GraphDef load_graph(In& in) {
  GraphDef g;
  g.inputs = in.strs("graph input");
  g.nodes.resize(in.count("node", kMaxListLength, 40));
  for (auto& n : g.nodes) {
    n.name = in.str("node name");
    n.op = in.str("node op");
    n.inputs = in.strs("node input");
    const size_t nattrs = in.count("attribute", 4096, 10);
    for (size_t a = 0; a < nattrs; ++a) {
      std::string key = in.str("attribute name");
      const uint8_t kind = in.u8();
      AttrValue value;
      switch (kind) {
        case 0: value = in.i64(); break;
        case 1: value = in.f64(); break;
        case 2: value = in.str("attribute value"); break;
        case 3: {
          std::vector<int64_t> v(in.count("attribute list", 1u << 16, 8));
          for (auto& x : v) x = in.i64();
          value = std::move(v);
          break;
        }
        case 4: {
          std::vector<double> v(in.count("attribute list", 1u << 16, 8));
          for (auto& x : v) x = in.f64();
          value = std::move(v);
          break;
        }
        default: in.bad("attribute '" + key + "' of node '" + n.name + "' has unknown kind " + std::to_string(kind));
      }
      if (!n.attrs.emplace(key, std::move(value)).second)
        in.bad("node '" + n.name + "' repeats attribute '" + key + "'");
    }
    n.params = in.strs("node param");
  }
  const size_t nout = in.count("output", 64, 16);
  for (size_t i = 0; i < nout; ++i) {
    std::string role = in.str("output role");
    std::string node = in.str("output node");
    if (!g.outputs.emplace(role, node).second) in.bad("output role '" + role + "' appears twice");
  }
  g.params.resize(in.count("param", kSscmMaxTensors, 16));
  for (auto& p : g.params) {
    p.name = in.str("param name");
    p.shape.resize(in.count("param rank", kSscmMaxTensorRank, 8));
    for (auto& d : p.shape) d = in.i64();
  }
  return g;
}

// -------------------------------------------------------- metadata section

void save_grid(Out& o, const GridDims& g) {
  o.i32(g.x);
  o.i32(g.y);
  o.i32(g.z);
}
GridDims load_grid(In& in) {
  GridDims g;
  g.x = in.i32();
  g.y = in.i32();
  g.z = in.i32();
  return g;
}

void save_meta(Out& o, const ModelMetadata& m) {
  o.str(m.arch);
  o.i32(m.arch_version);
  save_grid(o, m.input_grid);
  o.f32(m.input_voxel_size);
  o.i32(m.truncation_voxels);
  o.u8(static_cast<uint8_t>(m.tsdf_variant));
  save_grid(o, m.output_grid);
  const Taxonomy& t = m.taxonomy;
  for (int r = 0; r < 5; ++r) o.i32(t.num_classes[static_cast<size_t>(r)]);
  for (int r = 0; r < 5; ++r) o.strs(t.class_names[static_cast<size_t>(r)]);
  for (int r = 0; r < 5; ++r) o.ar(cereal::binary_data(t.from_fine[static_cast<size_t>(r)].data(), 256));
  o.u64(t.palette.size());
  for (const auto& rgb : t.palette) o.ar(cereal::binary_data(rgb.data(), 3));
  o.u64(m.cgs_ranks.size());
  for (int32_t r : m.cgs_ranks) o.i32(r);
  o.str(m.dataset);
  o.i64(m.epochs);
  o.u64(m.seed);
  o.str(m.source_checkpoint);
  o.str(m.source_sha256);
  o.str(m.writer);
  o.u64(m.extra.size());
  for (const auto& [k, v] : m.extra) {
    o.str(k);
    o.str(v);
  }
}

ModelMetadata load_meta(In& in) {
  ModelMetadata m;
  m.arch = in.str("architecture name");
  m.arch_version = in.i32();
  m.input_grid = load_grid(in);
  m.input_voxel_size = in.f32();
  m.truncation_voxels = in.i32();
  const uint8_t variant = in.u8();
  if (variant > static_cast<uint8_t>(TsdfVariant::edgenet)) in.bad("unknown F-TSDF variant " + std::to_string(variant));
  m.tsdf_variant = static_cast<TsdfVariant>(variant);
  m.output_grid = load_grid(in);
  Taxonomy& t = m.taxonomy;
  for (int r = 0; r < 5; ++r) t.num_classes[static_cast<size_t>(r)] = in.i32();
  for (int r = 0; r < 5; ++r) t.class_names[static_cast<size_t>(r)] = in.strs("class name", 256);
  for (int r = 0; r < 5; ++r) in.ar(cereal::binary_data(t.from_fine[static_cast<size_t>(r)].data(), 256));
  t.palette.resize(in.count("palette entry", 256, 3));
  for (auto& rgb : t.palette) in.ar(cereal::binary_data(rgb.data(), 3));
  m.cgs_ranks.resize(in.count("CGS rank", 3, 4));
  for (auto& r : m.cgs_ranks) r = in.i32();
  m.dataset = in.str("dataset");
  m.epochs = in.i64();
  m.seed = in.u64();
  m.source_checkpoint = in.str("source checkpoint name", 4096);
  m.source_sha256 = in.str("source checkpoint SHA-256");
  m.writer = in.str("writer");
  const size_t nextra = in.count("extra entry", 4096, 16);
  for (size_t i = 0; i < nextra; ++i) {
    std::string k = in.str("extra key");
    std::string v = in.str("extra value", 1u << 16);
    if (!m.extra.emplace(k, std::move(v)).second) in.bad("extra key '" + k + "' appears twice");
  }
  return m;
}

// ------------------------------------------------------------- validation

// Checks that make a model safe to hand to the engine. `where` prefixes the
// message (the file name, or "write_sscm(<path>)").
void validate_meta(const std::string& file, const ModelMetadata& m) {
  auto bad = [&](const std::string& what) { fail(file, "metadata: " + what); };
  if (m.arch.empty()) bad("architecture name is empty");
  auto check_grid = [&](const GridDims& g, const char* which) {
    if (g.x < 1 || g.y < 1 || g.z < 1 || g.x > kMaxGridAxis || g.y > kMaxGridAxis || g.z > kMaxGridAxis)
      bad(std::string(which) + " grid " + dims_text(g) + " is outside 1.." + std::to_string(kMaxGridAxis) +
          " per axis");
  };
  check_grid(m.input_grid, "input");
  check_grid(m.output_grid, "output");
  if (!std::isfinite(m.input_voxel_size) || m.input_voxel_size <= 0.0f || m.input_voxel_size > 10.0f)
    bad("input voxel size " + std::to_string(m.input_voxel_size) + " is not in (0, 10] metres");
  if (m.truncation_voxels < 1 || m.truncation_voxels > 1000)
    bad("truncation " + std::to_string(m.truncation_voxels) + " voxels is not in 1..1000");
  const Taxonomy& t = m.taxonomy;
  const int fine = t.num_classes[4];
  for (size_t r = 1; r <= 4; ++r) {
    const int n = t.num_classes[r];
    if (n < 1 || n > 255) bad("taxonomy rank " + std::to_string(r) + " has " + std::to_string(n) + " classes (1..255 allowed)");
    if (t.class_names[r].size() != static_cast<size_t>(n))
      bad("taxonomy rank " + std::to_string(r) + " has " + std::to_string(n) + " classes but " +
          std::to_string(t.class_names[r].size()) + " class names");
    if (n > fine) bad("taxonomy rank " + std::to_string(r) + " has more classes than the fine rank");
    for (int c = 0; c < fine; ++c)
      if (t.from_fine[r][static_cast<size_t>(c)] >= n)
        bad("taxonomy maps fine class " + std::to_string(c) + " to rank-" + std::to_string(r) + " class " +
            std::to_string(t.from_fine[r][static_cast<size_t>(c)]) + ", past its " + std::to_string(n) + " classes");
  }
  if (!t.palette.empty() && t.palette.size() != static_cast<size_t>(fine))
    bad("palette has " + std::to_string(t.palette.size()) + " colours for " + std::to_string(fine) + " fine classes");
  std::set<int32_t> seen;
  for (int32_t r : m.cgs_ranks)
    if (r < 1 || r > 3 || !seen.insert(r).second) bad("CGS ranks must be distinct values in 1..3, got " + std::to_string(r));
  if (m.epochs < 0) bad("epochs " + std::to_string(m.epochs) + " is negative");
}

int64_t checked_numel(const std::vector<int64_t>& shape, const std::function<void(const std::string&)>& bad) {
  if (shape.size() > kSscmMaxTensorRank) bad("rank " + std::to_string(shape.size()) + " exceeds " + std::to_string(kSscmMaxTensorRank));
  int64_t n = 1;
  for (int64_t d : shape) {
    if (d < 1 || d > (int64_t(1) << 32)) bad("dimension " + std::to_string(d) + " is not in 1..2^32");
    if (n > static_cast<int64_t>(kSscmMaxTensorBytes / 4) / d) bad("has more than " + std::to_string(kSscmMaxTensorBytes / 4) + " elements");
    n *= d;
  }
  return n;
}

void validate_graph(const std::string& file, const GraphDef& g) {
  auto bad = [&](const std::string& what) { fail(file, "graph: " + what); };
  if (g.inputs.empty()) bad("has no inputs");
  std::set<std::string> defined, params;
  for (const auto& p : g.params) {
    if (!valid_tensor_name(p.name)) bad("param name '" + p.name.substr(0, 64) + "' is empty, too long or not printable ASCII");
    if (!params.insert(p.name).second) bad("param '" + p.name + "' is listed twice");
    checked_numel(p.shape, [&](const std::string& w) { bad("param '" + p.name + "' " + w); });
  }
  for (const auto& i : g.inputs) {
    if (i.empty()) bad("an input name is empty");
    if (!defined.insert(i).second) bad("input '" + i + "' is listed twice");
  }
  std::set<std::string> used_params;
  for (const auto& n : g.nodes) {
    if (n.name.empty()) bad("a node has an empty name");
    if (n.op.empty()) bad("node '" + n.name + "' has an empty op");
    for (const auto& in : n.inputs)
      if (!defined.count(in)) bad("node '" + n.name + "' reads '" + in + "', which is not a graph input or an earlier node");
    for (const auto& p : n.params) {
      if (!params.count(p)) bad("node '" + n.name + "' uses param '" + p + "', which is not in the param list");
      if (!used_params.insert(p).second) bad("param '" + p + "' is used by two nodes");
    }
    if (!defined.insert(n.name).second) bad("node name '" + n.name + "' is used twice");
  }
  if (g.outputs.empty()) bad("has no outputs");
  for (const auto& [role, node] : g.outputs) {
    if (role.empty()) bad("an output role is empty");
    if (!defined.count(node) || std::find(g.inputs.begin(), g.inputs.end(), node) != g.inputs.end())
      bad("output '" + role + "' names '" + node + "', which is not a node");
  }
}

// ------------------------------------------------------------------ write

template <class F>
std::vector<uint8_t> cereal_bytes(F&& f) {
  std::ostringstream os(std::ios::binary);
  {
    cereal::PortableBinaryOutputArchive ar(os);
    Out o{ar};
    f(o);
  }
  const std::string s = os.str();
  return {s.begin(), s.end()};
}

uint64_t align_up(uint64_t v) { return (v + kSscmAlignment - 1) / kSscmAlignment * kSscmAlignment; }

}  // namespace

std::vector<uint8_t> serialize_sscm(const SscmModel& model) {
  const std::string where = "write_sscm";
  validate_meta(where, model.meta);
  validate_graph(where, model.graph);
  if (model.graph.params.size() > kSscmMaxTensors) fail(where, "too many tensors");
  for (const auto& [name, t] : model.weights) {
    const bool listed = std::any_of(model.graph.params.begin(), model.graph.params.end(),
                                    [&](const ParamSpec& p) { return p.name == name; });
    if (!listed) fail(where, "weight '" + name + "' is not a param of the graph");
  }

  const std::vector<uint8_t> graph = cereal_bytes([&](Out& o) { save_graph(o, model.graph); });
  const std::vector<uint8_t> meta = cereal_bytes([&](Out& o) { save_meta(o, model.meta); });
  if (graph.size() > kSscmMaxSectionBytes) fail(where, "graph section exceeds the size limit");
  if (meta.size() > kSscmMaxSectionBytes) fail(where, "metadata section exceeds the size limit");

  // Table: fixed entries, then the names back to back.
  const size_t n = model.graph.params.size();
  std::vector<TensorEntry> entries(n);
  std::string names;
  for (size_t i = 0; i < n; ++i) {
    const ParamSpec& p = model.graph.params[i];
    auto it = model.weights.find(p.name);
    if (it == model.weights.end()) fail(where, "param '" + p.name + "' has no weight");
    if (it->second.shape != p.shape) fail(where, "weight '" + p.name + "' has a different shape from its param spec");
    const int64_t numel = checked_numel(p.shape, [&](const std::string& w) { fail(where, "param '" + p.name + "' " + w); });
    if (static_cast<int64_t>(it->second.values.size()) != numel)
      fail(where, "weight '" + p.name + "' has " + std::to_string(it->second.values.size()) + " values for its shape's " +
                      std::to_string(numel));
    for (float v : it->second.values)
      if (!std::isfinite(v)) fail(where, "weight '" + p.name + "' contains NaN or infinity");
    TensorEntry& e = entries[i];
    std::memset(&e, 0, sizeof e);
    e.name_offset = static_cast<uint32_t>(names.size());
    e.name_length = static_cast<uint32_t>(p.name.size());
    names += p.name;
    e.dtype = static_cast<uint8_t>(SscmDType::f32);
    e.layout = static_cast<uint8_t>(SscmLayout::c_order);
    e.rank = static_cast<uint8_t>(p.shape.size());
    for (size_t d = 0; d < p.shape.size(); ++d) e.dims[d] = p.shape[d];
    e.byte_size = static_cast<uint64_t>(numel) * 4;
    e.crc32c = detail::crc32c(it->second.values.data(), e.byte_size);
  }
  const uint64_t table_size = n * kEntrySize + names.size();
  if (table_size > kSscmMaxSectionBytes) fail(where, "tensor table exceeds the size limit");

  Header h;
  std::memset(&h, 0, sizeof h);
  std::memcpy(h.magic, kSscmMagic, 8);
  h.version_major = kSscmVersionMajor;
  h.version_minor = kSscmVersionMinor;
  h.header_size = kHeaderSize;
  h.table_offset = kHeaderSize;
  h.table_size = table_size;
  h.tensor_count = static_cast<uint32_t>(n);
  h.graph_offset = h.table_offset + h.table_size;
  h.graph_size = graph.size();
  h.metadata_offset = h.graph_offset + h.graph_size;
  h.metadata_size = meta.size();
  h.data_offset = align_up(h.metadata_offset + h.metadata_size);
  uint64_t cursor = h.data_offset;
  for (auto& e : entries) {
    cursor = align_up(cursor);
    e.offset = cursor;
    cursor += e.byte_size;
  }
  h.data_size = cursor - h.data_offset;
  h.file_size = cursor;

  std::vector<uint8_t> out(static_cast<size_t>(h.file_size), 0);
  std::memcpy(out.data() + h.table_offset, entries.data(), n * kEntrySize);
  std::memcpy(out.data() + h.table_offset + n * kEntrySize, names.data(), names.size());
  std::memcpy(out.data() + h.graph_offset, graph.data(), graph.size());
  std::memcpy(out.data() + h.metadata_offset, meta.data(), meta.size());
  for (size_t i = 0; i < n; ++i) {
    const auto& values = model.weights.at(model.graph.params[i].name).values;
    std::memcpy(out.data() + entries[i].offset, values.data(), entries[i].byte_size);
  }
  h.table_crc32c = detail::crc32c(out.data() + h.table_offset, h.table_size);
  h.graph_crc32c = detail::crc32c(graph.data(), graph.size());
  h.metadata_crc32c = detail::crc32c(meta.data(), meta.size());
  h.header_crc32c = detail::crc32c(&h, offsetof(Header, header_crc32c));
  std::memcpy(out.data(), &h, sizeof h);
  return out;
}

void write_sscm(const std::string& path, const SscmModel& model) {
  std::vector<uint8_t> bytes;
  try {
    bytes = serialize_sscm(model);
  } catch (const Error& e) {
    // Re-label with the destination so the message names the file being written.
    std::string msg = e.what();
    const std::string prefix = "write_sscm: ";
    if (msg.rfind(prefix, 0) == 0) msg = msg.substr(prefix.size());
    fail(path, "cannot write: " + msg);
  }
  write_file_atomic(path, std::span<const uint8_t>(bytes));
}

// ------------------------------------------------------------------- read

struct SscmView::Impl {
  std::string path;
  std::vector<uint8_t> owned;
  void* map = nullptr;
  size_t map_size = 0;
  const uint8_t* data = nullptr;
  size_t size = 0;
  SscmHeaderInfo header;
  ModelMetadata meta;
  GraphDef graph;
  std::vector<SscmTensorInfo> tensors;
  std::map<std::string, size_t> index;

  ~Impl() {
    if (map) ::munmap(map, map_size);
  }
  void parse();
};

void SscmView::Impl::parse() {
  const std::string& file = path;
  if (size < 8) fail(file, "not an .sscm file: only " + std::to_string(size) + " bytes");
  if (std::memcmp(data, kSscmMagic, 8) != 0) fail(file, "not an .sscm file: the magic is not \"SSCMODEL\"");
  if (size < kHeaderSize)
    fail(file, "truncated: " + std::to_string(size) + " bytes, shorter than the " + std::to_string(kHeaderSize) + "-byte header");
  Header h;
  std::memcpy(&h, data, sizeof h);
  if (h.version_major != kSscmVersionMajor)
    fail(file, "format version " + std::to_string(h.version_major) + "." + std::to_string(h.version_minor) +
                   " is not supported (this build reads version " + std::to_string(kSscmVersionMajor) + ".x, up to " +
                   std::to_string(kSscmVersionMajor) + "." + std::to_string(kSscmVersionMinor) + ")");
  const uint32_t crc = detail::crc32c(data, offsetof(Header, header_crc32c));
  if (crc != h.header_crc32c)
    fail(file, "header checksum mismatch (stored " + hex32(h.header_crc32c) + ", computed " + hex32(crc) + ")");
  if (h.file_size != size)
    fail(file, "header says the file is " + std::to_string(h.file_size) + " bytes but it is " + std::to_string(size) +
                   (size < h.file_size ? " (truncated)" : ""));
  // A newer minor may grow the header; the same minor must match exactly.
  if (h.header_size < kHeaderSize || (h.version_minor <= kSscmVersionMinor && h.header_size != kHeaderSize) ||
      h.header_size > 4096)
    fail(file, "header: header_size " + std::to_string(h.header_size) + " is invalid");
  if (h.version_minor <= kSscmVersionMinor) {
    if (h.flags != 0) fail(file, "header: unknown flags " + hex32(h.flags));
    for (uint8_t b : h.reserved)
      if (b != 0) fail(file, "header: reserved bytes are not zero");
  }
  header = {h.version_major, h.version_minor, h.header_size, h.file_size, h.table_offset, h.table_size,
            h.tensor_count, h.graph_offset, h.graph_size, h.metadata_offset, h.metadata_size, h.data_offset,
            h.data_size, h.header_crc32c};

  // Sections: inside the file, within caps, no overlaps (checked below with the tensors).
  auto check_section = [&](const char* name, uint64_t off, uint64_t len, uint64_t cap) {
    if (len > cap) fail(file, std::string("header: ") + name + " size " + std::to_string(len) + " exceeds the limit " + std::to_string(cap));
    if (off > size || len > size - off)
      fail(file, std::string("header: ") + name + " (" + range_text(off, len) + ") runs past the end of the file (" +
                     std::to_string(size) + " bytes)");
  };
  check_section("tensor table", h.table_offset, h.table_size, kSscmMaxSectionBytes);
  check_section("graph section", h.graph_offset, h.graph_size, kSscmMaxSectionBytes);
  check_section("metadata section", h.metadata_offset, h.metadata_size, kSscmMaxSectionBytes);
  check_section("data section", h.data_offset, h.data_size, std::numeric_limits<uint64_t>::max());
  if (h.data_offset % kSscmAlignment != 0)
    fail(file, "header: data section offset " + std::to_string(h.data_offset) + " is not 64-byte aligned");
  if (h.tensor_count > kSscmMaxTensors)
    fail(file, "header: tensor count " + std::to_string(h.tensor_count) + " exceeds the limit " + std::to_string(kSscmMaxTensors));
  if (uint64_t(h.tensor_count) * kEntrySize > h.table_size)
    fail(file, "header: tensor table (" + std::to_string(h.table_size) + " bytes) is too small for " +
                   std::to_string(h.tensor_count) + " entries");

  // Checksums before parsing anything inside the sections.
  auto check_crc = [&](const char* name, uint64_t off, uint64_t len, uint32_t stored) {
    const uint32_t c = detail::crc32c(data + off, static_cast<size_t>(len));
    if (c != stored)
      fail(file, std::string(name) + " checksum mismatch (stored " + hex32(stored) + ", computed " + hex32(c) + ")");
  };
  check_crc("tensor table", h.table_offset, h.table_size, h.table_crc32c);
  check_crc("graph section", h.graph_offset, h.graph_size, h.graph_crc32c);
  check_crc("metadata section", h.metadata_offset, h.metadata_size, h.metadata_crc32c);

  // Tensor table.
  const uint8_t* table = data + h.table_offset;
  const uint64_t names_size = h.table_size - uint64_t(h.tensor_count) * kEntrySize;
  const uint8_t* names = table + uint64_t(h.tensor_count) * kEntrySize;
  tensors.resize(h.tensor_count);
  for (uint32_t i = 0; i < h.tensor_count; ++i) {
    TensorEntry e;
    std::memcpy(&e, table + uint64_t(i) * kEntrySize, sizeof e);
    const std::string at = "tensor table entry " + std::to_string(i);
    if (e.name_length == 0 || e.name_length > kSscmMaxNameLength)
      fail(file, at + ": name length " + std::to_string(e.name_length) + " is not in 1.." + std::to_string(kSscmMaxNameLength));
    if (e.name_offset > names_size || e.name_length > names_size - e.name_offset)
      fail(file, at + ": name (offset " + std::to_string(e.name_offset) + ", " + std::to_string(e.name_length) +
                     " bytes) runs past the names area (" + std::to_string(names_size) + " bytes)");
    SscmTensorInfo& t = tensors[i];
    t.name.assign(reinterpret_cast<const char*>(names + e.name_offset), e.name_length);
    if (!valid_tensor_name(t.name)) fail(file, at + ": name is not printable ASCII");
    const std::string tn = at + " ('" + t.name + "')";
    if (e.dtype != static_cast<uint8_t>(SscmDType::f32)) fail(file, tn + ": unknown dtype " + std::to_string(e.dtype));
    if (e.layout != static_cast<uint8_t>(SscmLayout::c_order)) fail(file, tn + ": unknown layout " + std::to_string(e.layout));
    if (e.rank > kSscmMaxTensorRank) fail(file, tn + ": rank " + std::to_string(e.rank) + " exceeds " + std::to_string(kSscmMaxTensorRank));
    t.dims.assign(e.dims, e.dims + e.rank);
    const int64_t numel = checked_numel(t.dims, [&](const std::string& w) { fail(file, tn + ": " + w); });
    if (e.byte_size != static_cast<uint64_t>(numel) * 4)
      fail(file, tn + ": byte size " + std::to_string(e.byte_size) + " does not match its dims (" + std::to_string(numel * 4) + ")");
    if (e.offset % kSscmAlignment != 0) fail(file, tn + ": offset " + std::to_string(e.offset) + " is not 64-byte aligned");
    if (e.offset < h.data_offset || e.offset - h.data_offset > h.data_size ||
        e.byte_size > h.data_size - (e.offset - h.data_offset))
      fail(file, tn + ": data (" + range_text(e.offset, e.byte_size) + ") lies outside the data section (" +
                     range_text(h.data_offset, h.data_size) + ")");
    t.dtype = SscmDType::f32;
    t.layout = SscmLayout::c_order;
    t.offset = e.offset;
    t.byte_size = e.byte_size;
    t.crc32c = e.crc32c;
    if (!index.emplace(t.name, i).second) fail(file, tn + ": duplicate tensor name");
  }

  // No two ranges overlap, and every byte between them is zero padding, so
  // that any corruption anywhere in the file is detected.
  struct Range {
    uint64_t off, len;
    std::string what;
  };
  std::vector<Range> ranges = {{0, h.header_size, "header"},
                               {h.table_offset, h.table_size, "tensor table"},
                               {h.graph_offset, h.graph_size, "graph section"},
                               {h.metadata_offset, h.metadata_size, "metadata section"}};
  for (const auto& t : tensors) ranges.push_back({t.offset, t.byte_size, "tensor '" + t.name + "'"});
  std::stable_sort(ranges.begin(), ranges.end(), [](const Range& a, const Range& b) { return a.off < b.off; });
  uint64_t end = 0;
  std::string prev = "start of file";
  for (const auto& r : ranges) {
    if (r.off < end) fail(file, r.what + " (" + range_text(r.off, r.len) + ") overlaps " + prev);
    for (uint64_t b = end; b < r.off; ++b)
      if (data[b] != 0) fail(file, "padding byte at offset " + std::to_string(b) + " after " + prev + " is not zero");
    if (r.off + r.len > end || r.len == 0) {
      end = std::max(end, r.off + r.len);
      prev = r.what;
    }
  }
  for (uint64_t b = end; b < size; ++b)
    if (data[b] != 0) fail(file, "padding byte at offset " + std::to_string(b) + " after " + prev + " is not zero");

  // Graph and metadata, through cereal; any cereal failure names the section.
  auto parse_section = [&](const char* section, uint64_t off, uint64_t len, auto&& body) {
    MemBuf buf(data + off, static_cast<size_t>(len));
    std::istream is(&buf);
    try {
      cereal::PortableBinaryInputArchive ar(is);
      In in{ar, buf, file, section};
      body(in);
      // Trailing bytes are allowed only from a newer minor (appended fields).
      if (buf.remaining() != 0 && h.version_minor <= kSscmVersionMinor)
        in.bad(std::to_string(buf.remaining()) + " unexpected bytes after the last field");
    } catch (const cereal::Exception& e) {
      fail(file, std::string(section) + ": cannot decode (" + e.what() + ")");
    }
  };
  parse_section("graph section", h.graph_offset, h.graph_size, [&](In& in) { graph = load_graph(in); });
  parse_section("metadata section", h.metadata_offset, h.metadata_size, [&](In& in) { meta = load_meta(in); });
  validate_graph(file, graph);
  validate_meta(file, meta);

  // Tensors against the graph's params, then their checksums and values.
  if (graph.params.size() != tensors.size())
    fail(file, "graph lists " + std::to_string(graph.params.size()) + " params but the tensor table has " +
                   std::to_string(tensors.size()) + " tensors");
  for (const auto& p : graph.params) {
    auto it = index.find(p.name);
    if (it == index.end()) fail(file, "graph param '" + p.name + "' has no tensor in the tensor table");
    if (tensors[it->second].dims != p.shape) fail(file, "tensor '" + p.name + "' has dims that differ from its graph param");
  }
  for (const auto& t : tensors) {
    const uint32_t c = detail::crc32c(data + t.offset, static_cast<size_t>(t.byte_size));
    if (c != t.crc32c)
      fail(file, "tensor '" + t.name + "' checksum mismatch (stored " + hex32(t.crc32c) + ", computed " + hex32(c) + ")");
    const auto* f = reinterpret_cast<const float*>(data + t.offset);
    for (uint64_t k = 0; k < t.byte_size / 4; ++k)
      if (!std::isfinite(f[k])) fail(file, "tensor '" + t.name + "' element " + std::to_string(k) + " is NaN or infinite");
  }
}

SscmView::SscmView(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SscmView::SscmView(SscmView&&) noexcept = default;
SscmView& SscmView::operator=(SscmView&&) noexcept = default;
SscmView::~SscmView() = default;

SscmView SscmView::open(const std::string& path) {
  auto impl = std::make_unique<Impl>();
  impl->path = path;
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) fail(path, std::string("cannot open: ") + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd, &st) != 0) {
    const int err = errno;
    ::close(fd);
    fail(path, std::string("cannot stat: ") + std::strerror(err));
  }
  if (!S_ISREG(st.st_mode)) {
    ::close(fd);
    fail(path, "is not a regular file");
  }
  const size_t size = static_cast<size_t>(st.st_size);
  if (size > 0) {
    void* m = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
    if (m == MAP_FAILED) {
      const int err = errno;
      ::close(fd);
      fail(path, std::string("cannot map: ") + std::strerror(err));
    }
    impl->map = m;
    impl->map_size = size;
    impl->data = static_cast<const uint8_t*>(m);
  }
  ::close(fd);
  impl->size = size;
  impl->parse();
  return SscmView(std::move(impl));
}

SscmView SscmView::from_bytes(const std::string& name, std::vector<uint8_t> bytes) {
  auto impl = std::make_unique<Impl>();
  impl->path = name;
  impl->owned = std::move(bytes);
  impl->data = impl->owned.data();
  impl->size = impl->owned.size();
  impl->parse();
  return SscmView(std::move(impl));
}

const std::string& SscmView::path() const { return impl_->path; }
const SscmHeaderInfo& SscmView::header() const { return impl_->header; }
const ModelMetadata& SscmView::meta() const { return impl_->meta; }
const GraphDef& SscmView::graph() const { return impl_->graph; }
const std::vector<SscmTensorInfo>& SscmView::tensors() const { return impl_->tensors; }
bool SscmView::has_tensor(const std::string& name) const { return impl_->index.count(name) != 0; }

const SscmTensorInfo& SscmView::tensor_info(const std::string& name) const {
  auto it = impl_->index.find(name);
  if (it == impl_->index.end()) fail(impl_->path, "has no tensor '" + name + "'");
  return impl_->tensors[it->second];
}

std::span<const float> SscmView::tensor(const std::string& name) const {
  const SscmTensorInfo& t = tensor_info(name);
  return {reinterpret_cast<const float*>(impl_->data + t.offset), static_cast<size_t>(t.byte_size / 4)};
}

int64_t SscmView::parameter_count() const {
  int64_t n = 0;
  for (const auto& t : impl_->tensors) n += static_cast<int64_t>(t.byte_size / 4);
  return n;
}

SscmModel SscmView::to_model() const {
  SscmModel m;
  m.meta = impl_->meta;
  m.graph = impl_->graph;
  for (const auto& t : impl_->tensors) {
    HostTensor h;
    h.shape = t.dims;
    auto s = tensor(t.name);
    h.values.assign(s.begin(), s.end());
    m.weights.emplace(t.name, std::move(h));
  }
  return m;
}

SscmModel read_sscm(const std::string& path) { return SscmView::open(path).to_model(); }

}  // namespace ssc
