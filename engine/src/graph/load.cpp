// Model::load: a .sscm file -> a compiled model.
#include "ssc/engine.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"

namespace ssc {

Model Model::load(const std::string& path) {
  const SscmView view = SscmView::open(path);
  const ModelMetadata& meta = view.meta();
  WeightMap weights;
  for (const SscmTensorInfo& t : view.tensors()) {
    const auto values = view.tensor(t.name);
    HostTensor h;
    h.shape = t.dims;
    h.values.assign(values.begin(), values.end());
    weights.emplace(t.name, std::move(h));
  }
  ModelInfo info;
  info.arch = meta.arch;
  info.input_grid = meta.input_grid;
  info.output_grid = meta.output_grid;
  info.input_voxel_size = meta.input_voxel_size;
  info.truncation_voxels = meta.truncation_voxels;
  info.tsdf_variant = meta.tsdf_variant;
  if (meta.taxonomy.num_classes[4] > 0) info.taxonomy = meta.taxonomy;
  try {
    Model m = compile(view.graph(), weights, std::move(info));
    const GridDims out = m.output_grid(meta.input_grid);
    if (meta.output_grid.count() > 0 && !(out == meta.output_grid))
      fail(path, "the graph maps the input grid to " + dims_text(out) + ", the metadata says " +
                     dims_text(meta.output_grid));
    return m;
  } catch (const Error& e) {
    const std::string msg = e.what();
    if (msg.rfind(path + ":", 0) == 0) throw;
    fail(path, msg);
  }
}

}  // namespace ssc
