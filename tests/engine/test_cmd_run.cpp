// `ssc run` end to end: .sscm + .npy in, logits and labels out; bad inputs exit non-zero.
#include <doctest/doctest.h>

#include <cstring>
#include <filesystem>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/sscm.h"
#include "test_support.h"

using namespace ssc;

TEST_CASE("ssc_run_writes_the_engines_logits_and_labels_and_refuses_wrong_inputs") {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 8, 3, 2, 1, true);
  b.conv("fine", "c1", 8, 12, 1);
  b.conv("r1", "c1", 8, 2, 1);
  b.g.outputs = {{"fine", "fine"}, {"rank1", "r1"}};
  SscmModel sm;
  sm.meta.arch = "test-net";
  sm.meta.input_grid = GridDims{10, 6, 8};
  sm.meta.output_grid = GridDims{5, 3, 4};
  sm.meta.taxonomy = Taxonomy::default_taxonomy();
  sm.meta.cgs_ranks = {1};
  sm.graph = b.g;
  sm.weights = b.w;
  const std::string dir = test::temp_dir("cmd-run");
  write_sscm(dir + "/m.sscm", sm);
  FloatVolume x(GridDims{10, 6, 8}, 0.f);
  x.data = test::random_values(x.data.size(), 4);
  write_volume(dir + "/x.npy", x);

  auto r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/x.npy", "--out", dir + "/logits.npy",
                          "--labels", dir + "/labels.npy", "--ranks", "1", "--threads", "2"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  const NpyArray logits = read_npy(dir + "/logits.npy");
  CHECK(logits.shape == std::vector<int64_t>{12, 4, 3, 5});
  const Model m = Model::load(dir + "/m.sscm");
  Workspace ws;
  m.run(x.data, {8, 6, 10}, ws);
  const auto expect = ws.output("fine");
  CHECK(std::memcmp(logits.bytes.data(), expect.values.data(), logits.bytes.size()) == 0);
  CHECK(read_label_volume(dir + "/labels.npy").data == ws.labels().data);

  // Wrong grid, wrong dtype, unknown rank, unknown policy: non-zero exit, one-line message, no output.
  write_volume(dir + "/small.npy", FloatVolume(GridDims{9, 6, 8}, 0.f));
  r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/small.npy", "--out", dir + "/o1.npy"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("small.npy") != std::string::npos);
  CHECK(r.err.find("expects") != std::string::npos);
  CHECK_FALSE(std::filesystem::exists(dir + "/o1.npy"));
  write_volume(dir + "/labels_in.npy", LabelVolume(GridDims{10, 6, 8}, 0));
  r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/labels_in.npy", "--out", dir + "/o2.npy"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("float32") != std::string::npos);
  r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/x.npy", "--out", dir + "/o3.npy", "--labels",
                     dir + "/l3.npy", "--ranks", "2"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("rank 2") != std::string::npos);
  r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/x.npy", "--out", dir + "/o4.npy", "--policy",
                     "sparse"});
  CHECK(r.exit_code != 0);
  r = test::run_ssc({"run", "--model", dir + "/missing.sscm", "--input", dir + "/x.npy", "--out", dir + "/o5.npy"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("missing.sscm") != std::string::npos);
  // Frustum with a region: equal to dense inside it.
  LabelVolume region(GridDims{5, 3, 4}, 1);
  region.data[3] = 0;
  write_volume(dir + "/region.npy", region);
  r = test::run_ssc({"run", "--model", dir + "/m.sscm", "--input", dir + "/x.npy", "--out", dir + "/fr.npy", "--policy",
                     "frustum", "--region", dir + "/region.npy"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  const NpyArray fr = read_npy(dir + "/fr.npy");
  const float* f = reinterpret_cast<const float*>(fr.bytes.data());
  for (size_t e = 0; e < expect.values.size(); ++e)
    if (region.data[e % region.data.size()]) CHECK(std::abs(f[e] - expect.values[e]) < 1e-5f);
    else CHECK(f[e] == 0.f);
}
