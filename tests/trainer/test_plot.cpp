// ssc plot (ssc::plot_training_log) on the train.csv of a tiny real training
// run: the PNG is replaced atomically, decodes with the project's reader, has
// the requested size and shows the curves; a malformed log is refused with one
// line naming it and leaves no output.
#include <doctest/doctest.h>

#include <array>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "test_support.h"

namespace fs = std::filesystem;
using ssc::test::run_ssc;

namespace {

// One synthetic scene, trained on for 3 steps (3 epochs of batch 1) with
// validation on the same scene every epoch: a train.csv with loss, per-rank
// loss, learning-rate and val_miou columns, all filled by the trainer.
const std::string& tiny_training_log() {
  static const std::string csv = [] {
    const std::string d = ssc::test::temp_dir("plot_run");
    const auto s = run_ssc({"synth", "--out", d + "/data", "--count", "1", "--seed", "21", "--style", "nyucad"});
    REQUIRE_MESSAGE(s.exit_code == 0, s.err);
    const auto t = run_ssc({"train", "--arch", "realtime", "--data", d + "/data", "--val", d + "/data", "--epochs", "3",
                            "--batch", "1", "--lr", "0.05", "--lr-policy", "onecycle", "--out", d + "/m.sscm",
                            "--checkpoint-dir", d + "/ck", "--threads", "2", "--seed", "4", "--no-progress"});
    REQUIRE_MESSAGE(t.exit_code == 0, t.err);
    return d + "/ck/train.csv";
  }();
  return csv;
}

bool has_tmp_leftovers(const std::string& dir) {
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().filename().string().find(".tmp.") != std::string::npos) return true;
  return false;
}

using Rgb = std::array<uint8_t, 3>;

// Pixels of `c` that are not on a long straight line of that colour (the
// axes): a pixel counts when its row and its column each hold fewer than half
// the image's width / height of that colour.
int64_t curve_pixels(const ssc::RgbImage& img, Rgb c) {
  auto is = [&](int x, int y) {
    const uint8_t* p = img.px(x, y);
    return p[0] == c[0] && p[1] == c[1] && p[2] == c[2];
  };
  std::vector<int> row(size_t(img.height)), col(size_t(img.width));
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x)
      if (is(x, y)) ++row[size_t(y)], ++col[size_t(x)];
  int64_t n = 0;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x)
      if (is(x, y) && row[size_t(y)] < img.width / 2 && col[size_t(x)] < img.height / 2) ++n;
  return n;
}

}  // namespace

TEST_CASE("plot_of_a_real_training_log_replaces_the_png_atomically_with_the_curves_at_the_requested_size") {
  const std::string& csv = tiny_training_log();
  {
    std::ifstream f(csv);
    std::string header;
    std::getline(f, header);
    REQUIRE(header == "step,epoch,lr,loss,loss_fine,loss_occupancy,steps_per_s,val_miou");
  }
  const std::string dir = ssc::test::temp_dir("plot_ok");
  const std::string png = dir + "/curves.png", alias = dir + "/old.png";
  // An older file at the destination, hard-linked: an atomic replacement
  // (write elsewhere, rename over) leaves the old inode, and so the alias,
  // untouched; rewriting the destination in place would change the alias too.
  ssc::write_file_atomic(png, std::string_view("old picture"));
  fs::create_hard_link(png, alias);

  const auto r = run_ssc({"plot", "--log", csv, "--out", png, "--width", "640", "--height", "400"});
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  CHECK(ssc::read_file(alias) == "old picture");
  CHECK_FALSE(has_tmp_leftovers(dir));

  const ssc::RgbImage img = ssc::read_png_rgb(png);
  REQUIRE(img.width == 640);
  REQUIRE(img.height == 400);
  // Colours from docs/training.md: total loss black, loss_fine red,
  // loss_occupancy green, learning rate grey, validation mIoU magenta. Three
  // steps spanning the width: each line is a few hundred pixels long; the
  // three validations are 5x5 dots (partly overdrawn where they coincide).
  struct Curve {
    const char* what;
    Rgb colour;
    int64_t min_pixels;
  };
  for (const Curve& c : {Curve{"total loss", {0, 0, 0}, 200}, Curve{"loss_fine", {214, 39, 40}, 200},
                         Curve{"loss_occupancy", {44, 160, 44}, 200}, Curve{"learning rate", {128, 128, 128}, 200},
                         Curve{"val_miou", {200, 0, 200}, 30}}) {
    INFO(c.what);
    CHECK(curve_pixels(img, c.colour) >= c.min_pixels);
  }
  // Not a blank canvas: the background is white, but far from everything.
  int64_t white = 0;
  for (size_t i = 0; i < img.rgb.size(); i += 3) white += img.rgb[i] == 255 && img.rgb[i + 1] == 255 && img.rgb[i + 2] == 255;
  CHECK(white < int64_t(img.width) * img.height * 99 / 100);

  // The default size is the documented 960x640.
  const auto d = run_ssc({"plot", "--log", csv, "--out", dir + "/default.png"});
  REQUIRE_MESSAGE(d.exit_code == 0, d.err);
  const ssc::RgbImage def = ssc::read_png_rgb(dir + "/default.png");
  CHECK(def.width == 960);
  CHECK(def.height == 640);
}

TEST_CASE("plot_skips_missing_and_non_finite_learning_rate_cells") {
  const std::string dir = ssc::test::temp_dir("plot_lr_gaps");
  const std::string csv = dir + "/gaps.csv", png = dir + "/gaps.png";
  ssc::write_file_atomic(csv, "step,epoch,lr,loss,loss_fine,steps_per_s,val_miou\n1,1,0.01,2.5,2.5,1,\n"
                              "2,1,,2.4,2.4,1,\n3,1,0.02,2.3,2.3,1,0.1\n4,1,inf,2.2,2.2,1,\n");
  const auto r = run_ssc({"plot", "--log", csv, "--out", png, "--width", "320", "--height", "200"});
  REQUIRE(r.exit_code == 0);
  const ssc::RgbImage img = ssc::read_png_rgb(png);
  // The grey lr curve joins steps 1 and 3 only: nothing of it on the bottom axis row
  // (an empty or inf cell drawn at lr = 0 would put grey pixels there).
  const int bot1 = img.height - 30;
  int grey_on_axis = 0;
  for (int x = 31; x < img.width - 30; ++x) {
    const uint8_t* p = img.px(x, bot1);
    grey_on_axis += (p[0] == 128 && p[1] == 128 && p[2] == 128);
  }
  CHECK(grey_on_axis == 0);
}

TEST_CASE("plot_refuses_a_malformed_training_log_with_one_line_naming_it_and_writes_nothing") {
  const std::string dir = ssc::test::temp_dir("plot_bad");
  const std::map<std::string, std::string> logs = {
      {"empty.csv", ""},
      {"header_only.csv", "step,epoch,lr,loss,loss_fine,steps_per_s,val_miou\n"},
      {"not_a_log.csv", "a,b,c\n1,2,3\n"},
      {"text_cell.csv", "step,epoch,lr,loss,loss_fine,steps_per_s,val_miou\n1,1,0.01,2.5,2.5,1.0,\n2,1,0.01,oops,2.4,1.0,\n"},
      {"no_step.csv", "step,epoch,lr,loss\n1,1,0.01,2.5\n,1,0.01,2.4\n"},
      {"trailing_garbage.csv", "step,epoch,lr,loss\n1,1,0.01,2.5abc\n"},
      {"negative_step.csv", "step,epoch,lr,loss\n-3,1,0.01,2.5\n"},
  };
  for (const auto& [name, text] : logs) {
    INFO(name);
    const std::string csv = dir + "/" + name, png = dir + "/" + name + ".png";
    ssc::write_file_atomic(csv, text);
    const auto r = run_ssc({"plot", "--log", csv, "--out", png});
    CHECK(r.exit_code != 0);
    CHECK(r.err.find(csv) != std::string::npos);
    CHECK(r.err.find('\n') == r.err.size() - 1);  // exactly one line
    CHECK_FALSE(fs::exists(png));
  }
  const auto missing = run_ssc({"plot", "--log", dir + "/absent.csv", "--out", dir + "/absent.png"});
  CHECK(missing.exit_code != 0);
  CHECK(missing.err.find(dir + "/absent.csv") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/absent.png"));
  // A size outside 200..8000 pixels names the PNG and writes nothing.
  const auto tiny = run_ssc({"plot", "--log", dir + "/header_only.csv", "--out", dir + "/tiny.png", "--width", "10"});
  CHECK(tiny.exit_code != 0);
  CHECK(tiny.err.find(dir + "/tiny.png") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/tiny.png"));
  CHECK_FALSE(has_tmp_leftovers(dir));
}
