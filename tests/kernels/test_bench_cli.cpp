// Smoke tests of `ssc bench`: it runs a model end to end, its JSON parses (with
// Python's json module, an independent parser), and bad requests are errors.
#include <doctest/doctest.h>

#include <string>

#include "test_support.h"

TEST_CASE("ssc_bench_runs_a_model_and_writes_json_that_parses") {
  const std::string dir = ssc::test::temp_dir("bench");
  const std::string json = dir + "/rt.json";
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--runs", "1", "--warmup", "0", "--threads", "1",
                               "--json", json});
  INFO(r.out << r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("FPS") != std::string::npos);
  const std::string check =
      "python3 -c \"import json,sys; d=json.load(open(sys.argv[1])); "
      "assert d['model']=='realtime' and d['runs']==1 and d['fps_median']>0 and d['params']>0 "
      "and d['gflop_dense']>0 and d['peak_rss_bytes']>0, d\" '" + json + "'";
  auto p = ssc::test::run_shell(check);
  INFO(p.out << p.err);
  CHECK(p.exit_code == 0);
}

TEST_CASE("ssc_bench_refuses_missing_or_conflicting_model_choices") {
  CHECK(ssc::test::run_ssc({"bench"}).exit_code != 0);
  CHECK(ssc::test::run_ssc({"bench", "--arch", "realtime", "--model", "x.sscm"}).exit_code != 0);
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "frustum", "--runs", "1"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("--region") != std::string::npos);
  auto m = ssc::test::run_ssc({"bench", "--model", "/nonexistent/model.sscm"});
  CHECK(m.exit_code != 0);
  CHECK(m.err.find("model.sscm") != std::string::npos);
}
