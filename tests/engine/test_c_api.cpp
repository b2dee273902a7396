// The C API: load a .sscm, run, read outputs and labels; every failure is a
// status code with a message, never an exception or a crash.
#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/sscm.h"
#include "ssc/ssc.h"
#include "test_support.h"

using namespace ssc;

namespace {

// A small CGS-like net with fine + rank1 + rank2 outputs on a 16x8x12 grid.
std::string write_test_model(const std::string& dir) {
  test::GraphBuilder b;
  b.g.inputs = {"tsdf"};
  b.conv("c1", "tsdf", 1, 8, 3, 2, 1, true);
  b.conv("c2", "c1", 8, 8, 3, 1, 2, true);
  b.conv("fine", "c2", 8, 12, 1);
  b.conv("r1", "c2", 8, 2, 1);
  b.conv("r2", "c2", 8, 3, 1);
  b.g.outputs = {{"fine", "fine"}, {"rank1", "r1"}, {"rank2", "r2"}};
  SscmModel m;
  m.meta.arch = "test-net";
  m.meta.input_grid = GridDims{16, 8, 12};
  m.meta.output_grid = GridDims{8, 4, 6};
  m.meta.taxonomy = Taxonomy::default_taxonomy();
  m.meta.cgs_ranks = {1, 2};
  m.meta.writer = "test_c_api";
  m.graph = b.g;
  m.weights = b.w;
  const std::string path = dir + "/net.sscm";
  write_sscm(path, m);
  return path;
}

}  // namespace

TEST_CASE("c_api_loads_runs_and_matches_the_cpp_api") {
  const std::string dir = test::temp_dir("capi");
  const std::string path = write_test_model(dir);
  ssc_model* m = nullptr;
  REQUIRE_MESSAGE(ssc_model_load(path.c_str(), &m) == SSC_OK, ssc_last_error());
  int64_t grid[3];
  int channels = 0;
  REQUIRE(ssc_model_input(m, grid, &channels) == SSC_OK);
  CHECK(grid[0] == 16);
  CHECK(grid[1] == 8);
  CHECK(grid[2] == 12);
  CHECK(channels == 1);
  ssc_workspace* ws = nullptr;
  REQUIRE(ssc_workspace_create(&ws) == SSC_OK);
  auto x = test::random_values(16 * 8 * 12, 3);
  const int64_t shape[4] = {1, 12, 8, 16};
  ssc_run_options o;
  ssc_run_options_init(&o);
  o.threads = 2;
  REQUIRE_MESSAGE(ssc_run(m, ws, x.data(), shape, 4, &o) == SSC_OK, ssc_last_error());
  const float* fine = nullptr;
  int64_t fs[4];
  REQUIRE(ssc_output(ws, "fine", &fine, fs) == SSC_OK);
  CHECK(fs[0] == 12);
  CHECK(fs[1] == 6);
  CHECK(fs[2] == 4);
  CHECK(fs[3] == 8);
  const uint8_t* labels = nullptr;
  int64_t ls[3];
  REQUIRE(ssc_labels(ws, &labels, ls) == SSC_OK);

  Model cm = Model::load(path);
  Workspace cws;
  cm.run(x, {1, 12, 8, 16}, cws);
  const auto expect = cws.output("fine");
  CHECK(std::equal(expect.values.begin(), expect.values.end(), fine));
  CHECK(std::equal(cws.labels().data.begin(), cws.labels().data.end(), labels));

  // Ranks chosen at run time.
  const int only1[1] = {1};
  o.ranks = only1;
  o.num_ranks = 1;
  o.ranks_set = 1;
  CHECK(ssc_run(m, ws, x.data(), shape, 4, &o) == SSC_OK);
  const int bad_rank[1] = {3};
  o.ranks = bad_rank;
  CHECK(ssc_run(m, ws, x.data(), shape, 4, &o) == SSC_ERROR_BAD_INPUT);
  CHECK(std::string(ssc_last_error()).find("rank 3") != std::string::npos);

  ssc_workspace_free(ws);
  ssc_model_free(m);
}

TEST_CASE("c_api_reports_errors_as_status_codes_with_messages") {
  ssc_model* m = reinterpret_cast<ssc_model*>(0x1);
  CHECK(ssc_model_load("/nonexistent/model.sscm", &m) == SSC_ERROR_BAD_INPUT);
  CHECK(m == nullptr);
  CHECK(std::string(ssc_last_error()).find("/nonexistent/model.sscm") != std::string::npos);
  CHECK(ssc_model_load(nullptr, &m) == SSC_ERROR_INVALID_ARGUMENT);
  CHECK(ssc_model_load("x", nullptr) == SSC_ERROR_INVALID_ARGUMENT);

  const std::string dir = test::temp_dir("capi-bad");
  {
    std::ofstream f(dir + "/junk.sscm", std::ios::binary);
    f << "SSCMODEL but truncated";
  }
  CHECK(ssc_model_load((dir + "/junk.sscm").c_str(), &m) == SSC_ERROR_BAD_INPUT);
  CHECK(std::string(ssc_last_error()).find("junk.sscm") != std::string::npos);

  const std::string path = write_test_model(dir);
  REQUIRE(ssc_model_load(path.c_str(), &m) == SSC_OK);
  ssc_workspace* ws = nullptr;
  REQUIRE(ssc_workspace_create(&ws) == SSC_OK);
  std::vector<float> x(16 * 8 * 12, 0.1f);
  const int64_t wrong[3] = {12, 8, 15};
  CHECK(ssc_run(m, ws, x.data(), wrong, 3, nullptr) == SSC_ERROR_BAD_INPUT);
  CHECK(std::string(ssc_last_error()).find("expects") != std::string::npos);
  const int64_t negative[3] = {12, -8, 16};
  CHECK(ssc_run(m, ws, x.data(), negative, 3, nullptr) == SSC_ERROR_BAD_INPUT);
  const int64_t ok[3] = {12, 8, 16};
  CHECK(ssc_run(nullptr, ws, x.data(), ok, 3, nullptr) == SSC_ERROR_INVALID_ARGUMENT);
  CHECK(ssc_run(m, ws, nullptr, ok, 3, nullptr) == SSC_ERROR_INVALID_ARGUMENT);
  const float* data = nullptr;
  CHECK(ssc_output(ws, "fine", &data, nullptr) == SSC_ERROR_BAD_INPUT);  // nothing run yet
  CHECK(ssc_run(m, ws, x.data(), ok, 3, nullptr) == SSC_OK);
  CHECK(std::string(ssc_last_error()).empty());
  CHECK(ssc_output(ws, "rank7", &data, nullptr) == SSC_ERROR_BAD_INPUT);
  ssc_run_options o;
  ssc_run_options_init(&o);
  o.policy = 1;  // frustum without a region
  CHECK(ssc_run(m, ws, x.data(), ok, 3, &o) == SSC_ERROR_BAD_INPUT);
  std::vector<uint8_t> region(8 * 4 * 6, 1);
  region[5] = 0;
  o.region = region.data();
  o.region_dims[0] = 6;
  o.region_dims[1] = 4;
  o.region_dims[2] = 8;
  CHECK_MESSAGE(ssc_run(m, ws, x.data(), ok, 3, &o) == SSC_OK, ssc_last_error());
  const uint8_t* labels = nullptr;
  REQUIRE(ssc_labels(ws, &labels, nullptr) == SSC_OK);
  CHECK(labels[5] == 255);
  CHECK(std::string(ssc_status_name(SSC_ERROR_OUT_OF_MEMORY)) == "out of memory");
  ssc_workspace_free(ws);
  ssc_model_free(m);
}
