// The frozen-weights format `.sscm`: one file holding a model's graph, its fp32
// weights and everything needed to run it (grids, F-TSDF variant, taxonomy,
// provenance). The byte layout is specified in docs/sscm-format.md; this is the
// only reader and writer.
//
//   ssc::SscmModel m = ssc::read_sscm("model.sscm");     // owning copy
//   ssc::SscmView v = ssc::SscmView::open("model.sscm"); // memory-mapped, zero-copy
//   std::span<const float> w = v.tensor("conv1_1.weight");
//
// Every read validates the whole file (magic, version, header CRC, every offset
// and size against the file, overlaps, caps, per-tensor CRC32C, graph/metadata
// consistency, finite weights); any problem is an ssc::Error naming the file and
// the field.
#pragma once
#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "ssc/formats/graph.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "ssc/formats/volume.h"

namespace ssc {

inline constexpr char kSscmMagic[9] = "SSCMODEL";  // the first 8 bytes of every .sscm file
inline constexpr uint16_t kSscmVersionMajor = 1;   // a reader refuses any other major
inline constexpr uint16_t kSscmVersionMinor = 0;   // a reader accepts newer minors
inline constexpr uint64_t kSscmAlignment = 64;     // every tensor's offset is a multiple of this

// Element type and memory layout of a stored tensor. Version 1.0 writes only
// f32 in PyTorch's C-order layout (the shape in GraphDef::params).
enum class SscmDType : uint8_t { f32 = 0 };
enum class SscmLayout : uint8_t { c_order = 0 };

struct ModelMetadata {
  std::string arch;          // "sscnet", "cgs-edgenet-d", ... (see ssc::model_architectures())
  int32_t arch_version = 1;  // bumped when a builder changes the graph of an architecture

  GridDims input_grid = kGrid240;
  float input_voxel_size = 0.02f;  // metres
  int32_t truncation_voxels = 12;
  TsdfVariant tsdf_variant = TsdfVariant::sscnet;
  GridDims output_grid = kGrid60;

  Taxonomy taxonomy;  // all ranks, class names, palette (convert/train fill it from Taxonomy::default_taxonomy())
  std::vector<int32_t> cgs_ranks;                    // coarse ranks present in the graph; empty for base models

  // Training provenance.
  std::string dataset;            // e.g. "nyu", "suncg", "synthetic"; empty if unknown
  int64_t epochs = 0;             // 0 if unknown
  uint64_t seed = 0;              // 0 if unknown
  std::string source_checkpoint;  // file name of the converted checkpoint (no directory), empty if trained by ssc
  std::string source_sha256;      // lowercase hex SHA-256 of that file, empty if none

  std::string writer;                        // "ssc convert 0.1.0", "ssc train 0.1.0", ...
  std::map<std::string, std::string> extra;  // free-form key/values (e.g. training loss); ignored by the engine
};

struct SscmModel {
  ModelMetadata meta;
  GraphDef graph;   // frozen form: no batchnorm nodes
  WeightMap weights;  // exactly the tensors named in graph.params, with those shapes
};

// One row of the tensor table, as read from the file.
struct SscmTensorInfo {
  std::string name;
  SscmDType dtype = SscmDType::f32;
  SscmLayout layout = SscmLayout::c_order;
  std::vector<int64_t> dims;
  uint64_t offset = 0;     // absolute byte offset in the file, multiple of kSscmAlignment
  uint64_t byte_size = 0;  // dims.product() * 4
  uint32_t crc32c = 0;     // CRC32C (Castagnoli) of the tensor's bytes
};

// The fixed header's fields, as read from the file.
struct SscmHeaderInfo {
  uint16_t version_major = 0, version_minor = 0;
  uint32_t header_size = 0;
  uint64_t file_size = 0;
  uint64_t table_offset = 0, table_size = 0;
  uint32_t tensor_count = 0;
  uint64_t graph_offset = 0, graph_size = 0;
  uint64_t metadata_offset = 0, metadata_size = 0;
  uint64_t data_offset = 0, data_size = 0;
  uint32_t header_crc32c = 0;
};

// Caps enforced on read (and on write, so ssc never writes a file it would refuse).
inline constexpr uint32_t kSscmMaxTensors = 1u << 16;
inline constexpr uint32_t kSscmMaxNameLength = 1024;           // tensor, node, class names...
inline constexpr uint32_t kSscmMaxTensorRank = 8;
inline constexpr uint64_t kSscmMaxSectionBytes = 64ull << 20;  // graph, metadata and table sections
inline constexpr uint64_t kSscmMaxTensorBytes = 4ull << 30;

// A validated, memory-mapped .sscm file. Tensor spans point into the mapping
// and stay valid as long as the view lives. Movable, not copyable; immutable,
// so it can be shared between threads.
class SscmView {
 public:
  static SscmView open(const std::string& path);
  // Validates bytes already in memory (copied into the view); `name` is used in errors.
  static SscmView from_bytes(const std::string& name, std::vector<uint8_t> bytes);

  SscmView(SscmView&&) noexcept;
  SscmView& operator=(SscmView&&) noexcept;
  SscmView(const SscmView&) = delete;
  SscmView& operator=(const SscmView&) = delete;
  ~SscmView();

  const std::string& path() const;
  const SscmHeaderInfo& header() const;
  const ModelMetadata& meta() const;
  const GraphDef& graph() const;
  const std::vector<SscmTensorInfo>& tensors() const;  // in file order
  bool has_tensor(const std::string& name) const;
  // The tensor's fp32 values in the file (zero-copy); unknown name: ssc::Error.
  std::span<const float> tensor(const std::string& name) const;
  const SscmTensorInfo& tensor_info(const std::string& name) const;
  int64_t parameter_count() const;  // sum of all tensors' element counts

  SscmModel to_model() const;  // owning copy of everything

 private:
  struct Impl;
  explicit SscmView(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

SscmModel read_sscm(const std::string& path);
// Checks the model (graph consistency, every param present with its shape, finite
// weights, caps) and writes it atomically. Output is byte-for-byte deterministic.
void write_sscm(const std::string& path, const SscmModel& model);
std::vector<uint8_t> serialize_sscm(const SscmModel& model);

}  // namespace ssc
