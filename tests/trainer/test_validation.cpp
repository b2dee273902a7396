// Validation mIoU of ssc train (--val): the val_miou that train.csv records at
// an epoch end is the semantic-completion mIoU that `ssc infer` + `ssc eval`
// (the evaluation library, SSCNet's masks and protocol) give for the frozen
// model on the same validation scenes.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "ssc/formats/error.h"
#include "test_support.h"

namespace fs = std::filesystem;
using ssc::test::run_ssc;

namespace {

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> cells;
  std::stringstream ss(line);
  std::string c;
  while (std::getline(ss, c, ',')) cells.push_back(c);
  if (!line.empty() && line.back() == ',') cells.push_back("");
  return cells;
}

// The number after `key` in a JSON text (ssc eval's flat layout).
double json_number_after(const std::string& text, const std::string& key) {
  const size_t at = text.find(key);
  REQUIRE_MESSAGE(at != std::string::npos, key << " not in " << text.substr(0, 400));
  return std::strtod(text.c_str() + at + key.size(), nullptr);
}

}  // namespace

TEST_CASE("validation_miou_in_the_training_log_equals_ssc_eval_of_the_frozen_model_on_the_validation_scenes") {
  const std::string dir = ssc::test::temp_dir("val_miou");
  const auto tr = run_ssc({"synth", "--out", dir + "/train", "--count", "2", "--seed", "31", "--style", "nyucad"});
  REQUIRE_MESSAGE(tr.exit_code == 0, tr.err);
  const auto va = run_ssc({"synth", "--out", dir + "/val", "--count", "2", "--seed", "32", "--style", "nyu"});
  REQUIRE_MESSAGE(va.exit_code == 0, va.err);
  // One epoch of two steps (batch 1): validated once, at the epoch's (and the
  // run's) end, so the frozen model holds exactly the validated weights. A
  // constant, high learning rate so that two steps already move the
  // predictions off a single class and the mIoU is not trivially 0.
  const auto t = run_ssc({"train", "--arch", "realtime", "--data", dir + "/train", "--val", dir + "/val", "--epochs",
                          "1", "--batch", "1", "--lr", "0.1", "--lr-policy", "constant", "--out", dir + "/m.sscm",
                          "--checkpoint-dir", dir + "/ck", "--threads", "2", "--seed", "8", "--no-progress"});
  REQUIRE_MESSAGE(t.exit_code == 0, t.err);

  std::ifstream csv(dir + "/ck/train.csv");
  std::string line;
  REQUIRE(std::getline(csv, line));
  const std::vector<std::string> header = split(line);
  REQUIRE(header.back() == "val_miou");
  std::vector<std::vector<std::string>> rows;
  while (std::getline(csv, line))
    if (!line.empty()) rows.push_back(split(line));
  REQUIRE(rows.size() == 2);
  for (const auto& r : rows) REQUIRE(r.size() == header.size());
  CHECK(rows[0].back().empty());  // mid-epoch: not validated
  REQUIRE_FALSE(rows[1].back().empty());
  const double logged = std::strtod(rows[1].back().c_str(), nullptr);

  const auto inf = run_ssc({"infer", "--model", dir + "/m.sscm", "--depth", dir + "/val", "--out", dir + "/pred",
                            "--threads", "2", "--quiet"});
  REQUIRE_MESSAGE(inf.exit_code == 0, inf.err);
  const auto ev = run_ssc({"eval", "--pred", dir + "/pred", "--gt", dir + "/val", "--json", dir + "/eval.json", "--quiet"});
  REQUIRE_MESSAGE(ev.exit_code == 0, ev.err);
  const std::string json = ssc::read_file(dir + "/eval.json");
  const double evaluated = json_number_after(json, "\"semantic_completion\": {\"miou\": ");
  INFO("train.csv val_miou " << rows[1].back() << ", ssc eval miou " << evaluated);
  REQUIRE(std::isfinite(evaluated));
  CHECK(evaluated > 0);  // a real score, not an all-empty prediction
  // ssc eval prints 10 significant digits, train.csv 17.
  CHECK(std::abs(logged - evaluated) <= 1e-9 * std::max(1.0, std::abs(evaluated)));
}
