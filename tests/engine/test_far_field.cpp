// RunOptions::skip_far_field: voxels the F-TSDF's exact far field fixes are
// written as constants instead of computed. On a real F-TSDF (the NYU frame
// at 96x48x96) every architecture gives bitwise the same outputs and labels
// with and without it, in dense and frustum, fp32 and bf16, and the models
// with a 240-grid-style input stage really compute fewer voxels.
#include <doctest/doctest.h>

#include <cstring>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/models.h"
#include "test_support.h"

using namespace ssc;

TEST_CASE("skipping_the_far_field_changes_no_output_bit_on_any_architecture") {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const SceneBin scene = read_scene_bin(*dir + "/NYU0001_0000.bin");
  const DepthImage depth = read_depth(*dir + "/NYU0001_0000.png");
  TsdfOptions to;
  to.dims = GridDims{96, 48, 96};
  to.voxel_size = 0.05f;
  to.truncation_voxels = 5;
  const TsdfResult t = compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  int64_t far = 0;
  for (float v : t.tsdf.data) far += v == 0.001f || v == -0.001f;
  REQUIRE(far > int64_t(t.tsdf.data.size()) / 2);  // the input really has a far field
  const GridDims d = to.dims;
  std::vector<Precision> precisions = {Precision::fp32};
  if (bf16_supported()) precisions.push_back(Precision::bf16);
  uint32_t seed = 40;
  for (const std::string& arch : model_architectures()) {
    CAPTURE(arch);
    const ModelSpec spec = build_model(arch);
    ModelInfo info;
    info.taxonomy = Taxonomy::default_taxonomy();
    const Model m = Model::compile(spec.graph, test::random_weights(spec.graph, ++seed), info);
    const GridDims od = m.output_grid(d);
    LabelVolume region(od, 0);  // a wedge, as a camera frustum gives
    for (int z = 0; z < od.z; ++z)
      for (int y = 0; y < od.y; ++y)
        for (int x = 0; x < od.x; ++x) region.at(x, y, z) = x <= z + 2;
    for (Precision pr : precisions)
      for (Policy policy : {Policy::dense, Policy::frustum}) {
        CAPTURE(precision_name(pr));
        CAPTURE(policy_name(policy));
        RunProfile prof[2];
        Workspace ws[2];
        for (int skip = 0; skip < 2; ++skip) {
          RunOptions o;
          o.policy = policy;
          o.region = policy == Policy::frustum ? &region : nullptr;
          o.precision = pr;
          o.threads = 2;
          o.skip_far_field = skip;
          o.profile = &prof[skip];
          m.run(t.tsdf.data, {d.z, d.y, d.x}, ws[skip], o);
        }
        for (const std::string& role : m.output_roles()) {
          CAPTURE(role);
          const auto a = ws[0].output(role).values, b = ws[1].output(role).values;
          REQUIRE(a.size() == b.size());
          CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
        }
        CHECK(ws[0].labels().data == ws[1].labels().data);
        int64_t rows[2] = {0, 0};
        for (int s = 0; s < 2; ++s)
          for (const auto& l : prof[s].layers) rows[s] += l.rows_active;
        CHECK(rows[1] < rows[0]);
      }
  }
}
