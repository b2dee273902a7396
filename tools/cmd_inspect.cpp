// `ssc inspect M.sscm [--json F]`: everything a frozen model file holds: header,
// metadata, graph (nodes with op, inputs, attrs, params), tensor table and the
// parameter count. The file is fully validated first (SscmView::open).
#include <cinttypes>
#include <cstdio>
#include <memory>
#include <sstream>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"

namespace {

struct Options {
  std::string model, json;
};

std::string join_dims(const std::vector<int64_t>& d) {
  std::string s = "[";
  for (size_t i = 0; i < d.size(); ++i) s += (i ? "," : "") + std::to_string(d[i]);
  return s + "]";
}

std::string num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

std::string attr_text(const ssc::AttrValue& v) {
  if (auto* i = std::get_if<int64_t>(&v)) return std::to_string(*i);
  if (auto* d = std::get_if<double>(&v)) return num(*d);
  if (auto* s = std::get_if<std::string>(&v)) return "\"" + *s + "\"";
  if (auto* vi = std::get_if<std::vector<int64_t>>(&v)) return join_dims(*vi);
  const auto& vd = std::get<std::vector<double>>(v);
  std::string s = "[";
  for (size_t i = 0; i < vd.size(); ++i) s += (i ? "," : "") + num(vd[i]);
  return s + "]";
}

const char* variant_name(ssc::TsdfVariant v) { return v == ssc::TsdfVariant::sscnet ? "sscnet" : "edgenet"; }

// ------------------------------------------------------------------ JSON
std::string jstr(const std::string& s) {
  std::string o = "\"";
  for (unsigned char c : s) {
    if (c == '"' || c == '\\') {
      o += '\\';
      o += static_cast<char>(c);
    } else if (c < 0x20) {
      char b[8];
      std::snprintf(b, sizeof b, "\\u%04x", c);
      o += b;
    } else {
      o += static_cast<char>(c);
    }
  }
  return o + "\"";
}

std::string jattr(const ssc::AttrValue& v) {
  if (auto* s = std::get_if<std::string>(&v)) return jstr(*s);
  return attr_text(v);  // numbers and lists print as JSON already
}

template <class T, class F>
std::string jarr(const std::vector<T>& v, F&& f) {
  std::string s = "[";
  for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + f(v[i]);
  return s + "]";
}

std::string to_json(const ssc::SscmView& v) {
  const auto& h = v.header();
  const auto& m = v.meta();
  const auto& g = v.graph();
  std::ostringstream o;
  o << "{\n  \"file\": " << jstr(v.path()) << ",\n";
  o << "  \"header\": {\"version\": \"" << h.version_major << "." << h.version_minor << "\", \"file_size\": " << h.file_size
    << ", \"tensor_count\": " << h.tensor_count << ", \"table\": [" << h.table_offset << ", " << h.table_size
    << "], \"graph\": [" << h.graph_offset << ", " << h.graph_size << "], \"metadata\": [" << h.metadata_offset << ", "
    << h.metadata_size << "], \"data\": [" << h.data_offset << ", " << h.data_size << "], \"header_crc32c\": " << h.header_crc32c
    << "},\n";
  auto grid = [](const ssc::GridDims& d) { return "[" + std::to_string(d.x) + ", " + std::to_string(d.y) + ", " + std::to_string(d.z) + "]"; };
  o << "  \"metadata\": {\"arch\": " << jstr(m.arch) << ", \"arch_version\": " << m.arch_version
    << ", \"input_grid\": " << grid(m.input_grid) << ", \"input_voxel_size\": " << num(m.input_voxel_size)
    << ", \"truncation_voxels\": " << m.truncation_voxels << ", \"tsdf_variant\": " << jstr(variant_name(m.tsdf_variant))
    << ", \"output_grid\": " << grid(m.output_grid) << ", \"cgs_ranks\": "
    << jarr(m.cgs_ranks, [](int32_t r) { return std::to_string(r); }) << ", \"dataset\": " << jstr(m.dataset)
    << ", \"epochs\": " << m.epochs << ", \"seed\": " << m.seed << ", \"source_checkpoint\": " << jstr(m.source_checkpoint)
    << ", \"source_sha256\": " << jstr(m.source_sha256) << ", \"writer\": " << jstr(m.writer) << ", \"extra\": {";
  bool first = true;
  for (const auto& [k, val] : m.extra) {
    o << (first ? "" : ", ") << jstr(k) << ": " << jstr(val);
    first = false;
  }
  o << "},\n    \"taxonomy\": {";
  for (size_t r = 1; r <= 4; ++r) {
    o << (r > 1 ? ", " : "") << "\"rank" << r << "\": {\"classes\": " << jarr(m.taxonomy.class_names[r], jstr)
      << ", \"from_fine\": [";
    for (int c = 0; c < m.taxonomy.num_classes[4]; ++c) o << (c ? ", " : "") << int(m.taxonomy.from_fine[r][static_cast<size_t>(c)]);
    o << "]}";
  }
  o << ", \"palette\": " << jarr(m.taxonomy.palette, [](const std::array<uint8_t, 3>& p) {
    return "[" + std::to_string(p[0]) + ", " + std::to_string(p[1]) + ", " + std::to_string(p[2]) + "]";
  }) << "}},\n";
  o << "  \"graph\": {\"inputs\": " << jarr(g.inputs, jstr) << ", \"outputs\": {";
  first = true;
  for (const auto& [role, node] : g.outputs) {
    o << (first ? "" : ", ") << jstr(role) << ": " << jstr(node);
    first = false;
  }
  o << "}, \"nodes\": [\n";
  for (size_t i = 0; i < g.nodes.size(); ++i) {
    const auto& n = g.nodes[i];
    o << "    {\"name\": " << jstr(n.name) << ", \"op\": " << jstr(n.op) << ", \"inputs\": " << jarr(n.inputs, jstr)
      << ", \"attrs\": {";
    first = true;
    for (const auto& [k, val] : n.attrs) {
      o << (first ? "" : ", ") << jstr(k) << ": " << jattr(val);
      first = false;
    }
    o << "}, \"params\": " << jarr(n.params, jstr) << "}" << (i + 1 < g.nodes.size() ? "," : "") << "\n";
  }
  o << "  ]},\n  \"tensors\": [\n";
  const auto& ts = v.tensors();
  for (size_t i = 0; i < ts.size(); ++i) {
    const auto& t = ts[i];
    o << "    {\"name\": " << jstr(t.name) << ", \"dtype\": \"float32\", \"layout\": \"c_order\", \"dims\": " << join_dims(t.dims)
      << ", \"offset\": " << t.offset << ", \"byte_size\": " << t.byte_size << ", \"crc32c\": " << t.crc32c << "}"
      << (i + 1 < ts.size() ? "," : "") << "\n";
  }
  o << "  ],\n  \"parameter_count\": " << v.parameter_count() << "\n}\n";
  return o.str();
}

void run(const Options& o) {
  const ssc::SscmView v = ssc::SscmView::open(o.model);
  const auto& h = v.header();
  const auto& m = v.meta();
  const auto& g = v.graph();
  std::printf("%s: .sscm version %u.%u, %" PRIu64 " bytes\n", o.model.c_str(), h.version_major, h.version_minor, h.file_size);
  std::printf("  sections: table @%" PRIu64 " (%" PRIu64 " B), graph @%" PRIu64 " (%" PRIu64 " B), metadata @%" PRIu64
              " (%" PRIu64 " B), data @%" PRIu64 " (%" PRIu64 " B), header crc32c 0x%08x\n",
              h.table_offset, h.table_size, h.graph_offset, h.graph_size, h.metadata_offset, h.metadata_size,
              h.data_offset, h.data_size, h.header_crc32c);
  std::printf("metadata:\n  arch %s (version %d)\n", m.arch.c_str(), m.arch_version);
  std::printf("  input grid %s @ %.4g m, truncation %d voxels, F-TSDF %s\n", ssc::dims_text(m.input_grid).c_str(),
              double(m.input_voxel_size), m.truncation_voxels, variant_name(m.tsdf_variant));
  std::printf("  output grid %s\n", ssc::dims_text(m.output_grid).c_str());
  std::string ranks;
  for (int32_t r : m.cgs_ranks) ranks += (ranks.empty() ? "" : ",") + std::to_string(r);
  std::printf("  CGS ranks %s\n", ranks.empty() ? "none" : ranks.c_str());
  for (size_t r = 1; r <= 4; ++r) {
    std::string names;
    for (const auto& n : m.taxonomy.class_names[r]) names += (names.empty() ? "" : " ") + n;
    std::printf("  taxonomy rank %zu (%d classes): %s\n", r, m.taxonomy.num_classes[r], names.c_str());
  }
  std::printf("  palette %zu colours\n", m.taxonomy.palette.size());
  std::printf("  dataset %s, epochs %" PRId64 ", seed %" PRIu64 "\n", m.dataset.empty() ? "-" : m.dataset.c_str(), m.epochs, m.seed);
  std::printf("  source %s sha256 %s\n", m.source_checkpoint.empty() ? "-" : m.source_checkpoint.c_str(),
              m.source_sha256.empty() ? "-" : m.source_sha256.c_str());
  std::printf("  written by %s\n", m.writer.c_str());
  for (const auto& [k, val] : m.extra) std::printf("  %s = %s\n", k.c_str(), val.c_str());

  std::string ins, outs;
  for (const auto& i : g.inputs) ins += (ins.empty() ? "" : ", ") + i;
  for (const auto& [role, node] : g.outputs) outs += (outs.empty() ? "" : ", ") + role + " <- " + node;
  std::printf("graph: %zu nodes, inputs %s, outputs %s\n", g.nodes.size(), ins.c_str(), outs.c_str());
  for (const auto& n : g.nodes) {
    std::string in, at, pa;
    for (const auto& x : n.inputs) in += (in.empty() ? "" : ",") + x;
    for (const auto& [k, val] : n.attrs) at += (at.empty() ? "" : " ") + k + "=" + attr_text(val);
    for (const auto& p : n.params) pa += (pa.empty() ? "" : ",") + p;
    std::printf("  %-24s %-10s <- %-24s %s%s%s\n", n.name.c_str(), n.op.c_str(), in.c_str(), at.c_str(),
                pa.empty() ? "" : "  params ", pa.c_str());
  }
  std::printf("tensors: %zu\n", v.tensors().size());
  for (const auto& t : v.tensors())
    std::printf("  %-32s float32 %-18s @%-10" PRIu64 " %10" PRIu64 " B  crc32c 0x%08x\n", t.name.c_str(),
                join_dims(t.dims).c_str(), t.offset, t.byte_size, t.crc32c);
  std::printf("parameters: %" PRId64 "\n", v.parameter_count());
  if (!o.json.empty()) ssc::write_file_atomic(o.json, to_json(v));
}

ssc::tools::Command reg("inspect", "Show a .sscm model's header, metadata, graph, tensors and parameter count",
                        [](CLI::App& app) {
                          auto o = std::make_shared<Options>();
                          app.add_option("model", o->model, "The .sscm file")->required();
                          app.add_option("--json", o->json, "Also write everything as JSON to this file");
                          return [o] { run(*o); };
                        });

}  // namespace
