// RowRanges::from_mask: the runs the frustum policy computes. Every needed
// voxel is in exactly one run, runs stay on one x-line, start and end on
// 8-voxel blocks (or the line's end), hold at most kOpTileRows rows, and the
// tiles partition the runs in order.
#include <doctest/doctest.h>

#include <random>
#include <vector>

#include "tensor/ops.h"

using namespace ssc;
using namespace ssc::engine;

TEST_CASE("row_ranges_cover_every_needed_voxel_once_in_whole_blocks_on_one_line") {
  for (GridDims d : {GridDims{60, 36, 7}, GridDims{300, 3, 2}, GridDims{5, 4, 3}}) {
    CAPTURE(d.x);
    std::mt19937 rng(uint32_t(d.x));
    for (double p : {0.0, 0.02, 0.3, 1.0}) {
      CAPTURE(p);
      std::bernoulli_distribution on(p);
      std::vector<uint8_t> mask(size_t(d.count()));
      for (auto& m : mask) m = on(rng);
      const auto r = RowRanges::from_mask(d, mask.data());
      std::vector<int> covered(mask.size(), 0);
      int64_t rows = 0;
      for (const auto& [b, e] : r->runs) {
        REQUIRE(b < e);
        CHECK(e - b <= kOpTileRows);
        CHECK(b / d.x == (e - 1) / d.x);  // one line
        CHECK((b % d.x) % 8 == 0);
        CHECK(((e % d.x) % 8 == 0 || e % d.x == 0 || (e - b) == kOpTileRows));
        for (int64_t v = b; v < e; ++v) ++covered[size_t(v)];
        rows += e - b;
      }
      CHECK(rows == r->rows);
      int64_t missed = 0, twice = 0;
      for (size_t v = 0; v < mask.size(); ++v) {
        missed += mask[v] && covered[v] == 0;
        twice += covered[v] > 1;
      }
      CHECK(missed == 0);
      CHECK(twice == 0);
      REQUIRE(!r->tile_first.empty());
      CHECK(r->tile_first.front() == 0);
      CHECK(r->tile_first.back() == r->runs.size());
      for (size_t t = 0; t + 1 < r->tile_first.size(); ++t) CHECK(r->tile_first[t] < r->tile_first[t + 1]);
      if (p == 0.0) CHECK(r->runs.empty());
      if (p == 1.0) CHECK(r->rows == d.count());
    }
  }
}
