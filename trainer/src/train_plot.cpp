// ssc::plot_training_log: learning curves of a train.csv as an RGB PNG.
// Top panel: total loss (black) and each loss_<role> column (colours in column
// order: red, green, blue, orange, purple), linear scale from 0 to the
// maximum, a light grid line every 10% of the height. Bottom panel: learning
// rate (grey, scaled to its maximum) and validation mIoU (magenta dots with
// lines, scaled 0..1). There is no text: docs/training.md gives the legend.
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "ssc/formats/error.h"
#include "ssc/formats/image.h"
#include "ssc/trainer.h"

namespace ssc {

namespace {

struct Canvas {
  RgbImage img;
  void dot(int x, int y, const uint8_t* c, int r = 0) {
    for (int dy = -r; dy <= r; ++dy)
      for (int dx = -r; dx <= r; ++dx) {
        const int px = x + dx, py = y + dy;
        if (px < 0 || py < 0 || px >= img.width || py >= img.height) continue;
        uint8_t* p = img.px(px, py);
        p[0] = c[0], p[1] = c[1], p[2] = c[2];
      }
  }
  void line(int x0, int y0, int x1, int y1, const uint8_t* c) {
    const int dx = std::abs(x1 - x0), dy = -std::abs(y1 - y0), sx = x0 < x1 ? 1 : -1, sy = y0 < y1 ? 1 : -1;
    int err = dx + dy;
    for (int guard = 0; guard < 100000; ++guard) {
      dot(x0, y0, c);
      if (x0 == x1 && y0 == y1) break;
      const int e2 = 2 * err;
      if (e2 >= dy) err += dy, x0 += sx;
      if (e2 <= dx) err += dx, y0 += sy;
    }
  }
};

}  // namespace

void plot_training_log(const std::string& csv_path, const std::string& png_path, int width, int height) {
  if (width < 200 || height < 200 || width > 8000 || height > 8000) fail(png_path, "plot size must be 200..8000 pixels");
  std::ifstream f(csv_path);
  if (!f) fail(csv_path, "cannot open the training log");
  std::string line;
  if (!std::getline(f, line)) fail(csv_path, "empty training log");
  std::vector<std::string> cols;
  {
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) cols.push_back(c);
  }
  auto col = [&](const std::string& name) {
    auto it = std::find(cols.begin(), cols.end(), name);
    return it == cols.end() ? -1 : int(it - cols.begin());
  };
  const int cstep = col("step"), closs = col("loss"), clr = col("lr"), cval = col("val_miou");
  if (cstep < 0 || closs < 0) fail(csv_path, "not a training log (needs the columns step and loss)");
  std::vector<int> loss_cols = {closs};
  for (size_t i = 0; i < cols.size(); ++i)
    if (cols[i].starts_with("loss_")) loss_cols.push_back(int(i));
  std::vector<std::vector<double>> rows;
  int64_t lineno = 1;
  while (std::getline(f, line)) {
    ++lineno;
    if (line.empty()) continue;
    std::vector<double> v(cols.size(), NAN);
    std::stringstream ss(line);
    std::string c;
    for (size_t i = 0; i < cols.size() && std::getline(ss, c, ','); ++i) {
      if (c.empty()) continue;
      char* end = nullptr;
      v[i] = std::strtod(c.c_str(), &end);
      if (end == c.c_str() || *end != '\0')
        fail(csv_path, "line " + std::to_string(lineno) + ": '" + c + "' is not a number");
    }
    if (!std::isfinite(v[size_t(cstep)])) fail(csv_path, "line " + std::to_string(lineno) + ": no step");
    if (v[size_t(cstep)] < 0) fail(csv_path, "line " + std::to_string(lineno) + ": negative step");
    rows.push_back(std::move(v));
  }
  if (rows.empty()) fail(csv_path, "training log has no rows");
  double smax = 1, lmax = 0, lrmax = 0;
  for (const auto& r : rows) {
    smax = std::max(smax, r[size_t(cstep)]);
    for (int c : loss_cols)
      if (std::isfinite(r[size_t(c)])) lmax = std::max(lmax, r[size_t(c)]);
    if (clr >= 0 && std::isfinite(r[size_t(clr)])) lrmax = std::max(lrmax, r[size_t(clr)]);
  }
  if (!(lmax > 0)) lmax = 1;
  Canvas cv{RgbImage(width, height, 255, 255, 255)};
  const int m = 30, top0 = m, top1 = int(height * 0.62), bot0 = top1 + m, bot1 = height - m;
  const uint8_t axis[3] = {0, 0, 0}, grid[3] = {225, 225, 225};
  for (int k = 1; k < 10; ++k) {
    const int y = top1 - (top1 - top0) * k / 10;
    cv.line(m, y, width - m, y, grid);
  }
  for (auto [a, b] : {std::pair{top0, top1}, std::pair{bot0, bot1}}) {
    cv.line(m, b, width - m, b, axis);
    cv.line(m, a, m, b, axis);
  }
  auto px = [&](double step) { return m + int(std::lround((width - 2 * m) * (step / smax))); };
  const uint8_t palette[6][3] = {{0, 0, 0}, {214, 39, 40}, {44, 160, 44}, {31, 119, 180}, {255, 127, 14}, {148, 103, 189}};
  for (size_t k = 0; k < loss_cols.size(); ++k) {
    const uint8_t* c = palette[std::min<size_t>(k, 5)];
    int lx = -1, ly = -1;
    for (const auto& r : rows) {
      const double v = r[size_t(loss_cols[k])];
      if (!std::isfinite(v)) continue;
      const int x = px(r[size_t(cstep)]), y = top1 - int(std::lround((top1 - top0) * std::min(v / lmax, 1.0)));
      if (lx >= 0) cv.line(lx, ly, x, y, c);
      else cv.dot(x, y, c, 1);
      lx = x, ly = y;
    }
  }
  if (clr >= 0 && lrmax > 0) {
    const uint8_t c[3] = {128, 128, 128};
    int lx = -1, ly = -1;
    for (const auto& r : rows) {
      if (!std::isfinite(r[size_t(clr)])) continue;  // a missing or non-finite cell: no point
      const int x = px(r[size_t(cstep)]), y = bot1 - int(std::lround((bot1 - bot0) * r[size_t(clr)] / lrmax));
      if (lx >= 0) cv.line(lx, ly, x, y, c);
      lx = x, ly = y;
    }
  }
  if (cval >= 0) {
    const uint8_t c[3] = {200, 0, 200};
    int lx = -1, ly = -1;
    for (const auto& r : rows) {
      const double v = r[size_t(cval)];
      if (!std::isfinite(v)) continue;
      const int x = px(r[size_t(cstep)]), y = bot1 - int(std::lround((bot1 - bot0) * std::clamp(v, 0.0, 1.0)));
      cv.dot(x, y, c, 2);
      if (lx >= 0) cv.line(lx, ly, x, y, c);
      lx = x, ly = y;
    }
  }
  write_png_rgb(png_path, cv.img);
}

}  // namespace ssc
