// Smoke tests of `ssc bench`: it runs a model end to end, its JSON (checked
// with Python's json module, an independent parser) carries the Table V
// columns and the per-layer table, the frustum policy runs on its built-in
// NYU-like scene and on the real sample, and bad requests are errors.
#include <doctest/doctest.h>

#include <string>
#include <vector>

#include "test_support.h"

namespace {

// Runs a Python check on a JSON file; `body` sees the parsed object as d.
ssc::test::RunResult check_json(const std::string& json, const std::string& body) {
  return ssc::test::run_shell("python3 -c \"import json,sys; d=json.load(open(sys.argv[1])); " + body + "\" '" + json +
                              "'");
}

}  // namespace

TEST_CASE("ssc_bench_runs_a_model_and_writes_json_with_the_per_layer_table") {
  const std::string dir = ssc::test::temp_dir("bench");
  const std::string json = dir + "/rt.json", csv = dir + "/rt.csv";
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--runs", "1", "--warmup", "0", "--threads", "1",
                               "--profile-runs", "1", "--json", json, "--csv", csv});
  INFO(r.out << r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("FPS median") != std::string::npos);
  CHECK(r.out.find("| conv1 | conv3d+relu |") != std::string::npos);
  // Keys compare.py reads, executed <= dense, and the layers' dense FLOPs add
  // up to the model's (ssc::model_cost).
  auto p = check_json(json,
                      "assert d['model']=='realtime' and d['runs']==1 and d['fps_median']>0 and d['params']>0 "
                      "and d['gflop_dense']>0 and d['peak_rss_bytes']>0, d; "
                      "L=d['per_layer']; assert len(L)>10 and L[0]['op']=='input', L; "
                      "assert 0<d['gflop_executed']<=d['gflop_dense'], d; "
                      "assert abs(sum(l['layer_gflop_dense'] for l in L)-d['gflop_dense'])<2e-3, d; "
                      "c=[l for l in L if l['layer_gflop_dense']>0]; "
                      "assert all(l['arith_ms']>0 and l['gflops']>0 and l['active_fraction']==1 for l in c), c; "
                      "assert all(abs(l['table_ms']+l['move_ms']+l['arith_ms']-l['wall_ms'])<1e-2 for l in L), L; "
                      "assert d['winograd'] is True and all(l['algorithm'] in ('direct','winograd-f2x2x2') for l in L), L; "
                      "assert all(abs(l['of_peak_direct_equivalent']-l['of_peak']*(27/8 if l['algorithm']=='winograd-f2x2x2' else 1))"
                      "<2e-3+1e-3*l['of_peak_direct_equivalent'] for l in c), c");
  INFO(p.out << p.err);
  CHECK(p.exit_code == 0);
  // --direct: every conv summed directly (RunOptions::winograd = false).
  auto rd = ssc::test::run_ssc({"bench", "--arch", "realtime", "--runs", "1", "--warmup", "0", "--threads", "1",
                                "--profile-runs", "1", "--direct", "--json", json});
  INFO(rd.out << rd.err);
  REQUIRE(rd.exit_code == 0);
  CHECK(rd.out.find(" F(2x2x2,3x3x3) |") == std::string::npos);
  auto pd = check_json(json, "assert d['winograd'] is False and all(l['algorithm']=='direct' for l in d['per_layer']), d");
  INFO(pd.out << pd.err);
  CHECK(pd.exit_code == 0);
  auto c = ssc::test::run_shell("python3 -c \"import csv,sys; r=list(csv.DictReader(open(sys.argv[1]))); "
                                "assert len(r)>10 and r[1]['layer']=='conv1' and float(r[1]['arith_ms'])>0, r\" '" +
                                csv + "'");
  INFO(c.out << c.err);
  CHECK(c.exit_code == 0);
}

TEST_CASE("ssc_bench_frustum_without_a_region_uses_a_synthesised_nyu_like_scene") {
  const std::string dir = ssc::test::temp_dir("bench-frustum");
  const std::string json = dir + "/fr.json";
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "frustum", "--scenes", "2", "--runs", "2",
                               "--warmup", "0", "--threads", "1", "--profile-runs", "1", "--json", json});
  INFO(r.out << r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("synthetic NYU-style scene") != std::string::npos);
  CHECK(r.out.find("% of the output grid") != std::string::npos);
  // Two scenes cycled: every timed run builds a new plan.
  auto p = check_json(json,
                      "assert d['policy']=='frustum' and d['frames']==2 and d['plans_built_timed']==2, d; "
                      "assert 0<d['region_fraction']<1, d; assert 0<d['gflop_executed']<d['gflop_dense'], d; "
                      "assert d['per_layer'][-1]['active_fraction']<1, d; assert d['plan_ms']>0, d");
  INFO(p.out << p.err);
  CHECK(p.exit_code == 0);
}

TEST_CASE("ssc_bench_frustum_runs_on_the_real_nyu_sample") {
  auto sample = ssc::test::nyu_sample_dir();
  if (!sample) return;
  const std::string dir = ssc::test::temp_dir("bench-nyu");
  const std::string json = dir + "/nyu.json";
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "frustum", "--depth",
                               *sample + "/NYU0001_0000.png", "--bin", *sample + "/NYU0001_0000.bin", "--runs", "1",
                               "--warmup", "0", "--threads", "1", "--profile-runs", "1", "--json", json});
  INFO(r.out << r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("NYU0001_0000.png") != std::string::npos);
  auto p = check_json(json, "assert d['frames']==1 and 0<d['region_fraction']<1 and d['gflop_executed']<d['gflop_dense'], d");
  INFO(p.out << p.err);
  CHECK(p.exit_code == 0);
  // --observed: the region without ground truth (pose and origin only), which
  // contains the .bin's (docs/infer.md): a larger fraction, more FLOPs.
  const std::string json2 = dir + "/observed.json";
  auto o = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "frustum", "--depth",
                               *sample + "/NYU0001_0000.png", "--bin", *sample + "/NYU0001_0000.bin", "--observed",
                               "--runs", "1", "--warmup", "0", "--threads", "1", "--profile-runs", "1", "--json", json2});
  INFO(o.out << o.err);
  REQUIRE(o.exit_code == 0);
  CHECK(o.out.find("without ground truth") != std::string::npos);
  auto q = check_json(json2, "import json; b=json.load(open('" + json + "')); assert b['region_fraction']<d['region_fraction']<1 and "
                             "b['gflop_executed']<d['gflop_executed'], (b['region_fraction'], d['region_fraction'])");
  INFO(q.out << q.err);
  CHECK(q.exit_code == 0);
  auto bad = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "dense", "--depth", *sample + "/NYU0001_0000.png",
                                 "--bin", *sample + "/NYU0001_0000.bin", "--observed", "--runs", "1"});
  CHECK(bad.exit_code != 0);
  CHECK(bad.err.find("--observed") != std::string::npos);
  auto table = ssc::test::run_ssc({"bench", "--table", "--observed", "--runs", "1"});
  CHECK(table.exit_code != 0);
  CHECK(table.err.find("--observed") != std::string::npos);
}

TEST_CASE("ssc_bench_store_whole_turns_the_slabs_off_and_says_so_in_the_json") {
  const std::string dir = ssc::test::temp_dir("bench-store-whole");
  for (const bool whole : {false, true}) {
    const std::string json = dir + (whole ? "/whole.json" : "/slabs.json");
    std::vector<std::string> args = {"bench", "--arch", "realtime", "--runs", "1", "--warmup", "0",
                                     "--profile-runs", "0", "--json", json};
    if (whole) args.push_back("--store-whole");
    auto r = ssc::test::run_ssc(args);
    INFO(r.out << r.err);
    REQUIRE(r.exit_code == 0);
    auto p = check_json(json, std::string("assert d['stream_slabs'] is ") + (whole ? "False" : "True") + ", d");
    INFO(p.out << p.err);
    CHECK(p.exit_code == 0);
  }
}

TEST_CASE("ssc_bench_refuses_missing_or_conflicting_choices") {
  CHECK(ssc::test::run_ssc({"bench"}).exit_code != 0);
  CHECK(ssc::test::run_ssc({"bench", "--arch", "realtime", "--model", "x.sscm"}).exit_code != 0);
  auto r = ssc::test::run_ssc({"bench", "--arch", "realtime", "--region", "r.npy", "--runs", "1"});
  CHECK(r.exit_code != 0);
  CHECK(r.err.find("--region") != std::string::npos);
  auto d = ssc::test::run_ssc({"bench", "--arch", "realtime", "--depth", "x.png", "--runs", "1"});
  CHECK(d.exit_code != 0);
  CHECK(d.err.find("--bin") != std::string::npos);
  auto m = ssc::test::run_ssc({"bench", "--model", "/nonexistent/model.sscm"});
  CHECK(m.exit_code != 0);
  CHECK(m.err.find("model.sscm") != std::string::npos);
  // The inputs are prepared on a thread of their own: a bad one is still the
  // usual one-line error and exit status 1, not std::terminate.
  const std::string dir = ssc::test::temp_dir("bench-bad-input");
  auto f = ssc::test::run_ssc({"bench", "--arch", "realtime", "--policy", "frustum", "--depth", dir + "/missing.png",
                               "--bin", dir + "/missing.bin", "--runs", "1"});
  CHECK(f.exit_code == 1);
  CHECK(f.err.find("missing.png") != std::string::npos);
}
