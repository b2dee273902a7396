// RowRanges::from_mask: the runs the frustum policy computes. Every needed
// voxel is in exactly one run, runs stay on one x-line, start and end on
// 8-voxel blocks (or the line's end), hold at most kOpTileRows rows, and the
// tiles partition the runs in order.
#include <doctest/doctest.h>

#include <random>
#include <vector>

#include "ssc/formats/error.h"
#include "tensor/ops.h"

using namespace ssc;
using namespace ssc::engine;

namespace {
// The tiles partition the runs in order: tile t = runs [tile_first[t], tile_first[t + 1]).
void check_tiles_partition_runs(const RowRanges& r) {
  REQUIRE(!r.tile_first.empty());
  CHECK(r.tile_first.front() == 0);
  CHECK(r.tile_first.back() == r.runs.size());
  for (size_t t = 0; t + 1 < r.tile_first.size(); ++t) CHECK(r.tile_first[t] < r.tile_first[t + 1]);
}
}  // namespace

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
      check_tiles_partition_runs(*r);
      if (p == 0.0) CHECK(r->runs.empty());
      if (p == 1.0) CHECK(r->rows == d.count());
    }
  }
}

// RowRanges::from_bits (word operations on a bit mask) gives exactly the runs
// and tiles of from_mask (byte loops) for every power-of-two block.
TEST_CASE("row_ranges_from_bits_equal_row_ranges_from_the_same_mask_in_bytes") {
  for (GridDims d : {GridDims{60, 36, 7}, GridDims{300, 3, 2}, GridDims{5, 4, 3}, GridDims{64, 2, 2}, GridDims{129, 3, 1}}) {
    CAPTURE(d.x);
    std::mt19937 rng(uint32_t(d.x) + 1);
    for (double p : {0.0, 0.02, 0.3, 0.9, 1.0}) {
      CAPTURE(p);
      std::bernoulli_distribution on(p);
      std::vector<uint8_t> mask(size_t(d.count()));
      for (auto& m : mask) m = on(rng) ? uint8_t(1 + rng() % 200) : 0;
      engine::LineBits bits;
      bits.from_bytes(d, mask.data());
      for (int64_t block : {1, 4, 8, 64}) {
        CAPTURE(block);
        const auto a = RowRanges::from_mask(d, mask.data(), block), b = RowRanges::from_bits(bits, block);
        CHECK(a->runs == b->runs);
        CHECK(a->tile_first == b->tile_first);
        CHECK(a->rows == b->rows);
      }
    }
  }
  engine::LineBits bits;
  bits.reset(GridDims{8, 1, 1});
  CHECK_THROWS_AS(RowRanges::from_bits(bits, 3), ssc::Error);
}

// group_lines: the runs as tile groups for the F(2x2x2, 3x3x3) path. Every
// row of the input runs is covered exactly once (its own line's run, or its
// group's base-line run shifted to it); grouped runs lie on base lines whose
// group has another line inside the grid and cover exactly those lines,
// unpaired runs on base lines without one; a grouped run's rows are needed on
// one of the group's lines (the union, nothing more); with no runs given,
// every row once; the tiles partition the runs in order.
TEST_CASE("group_lines_covers_every_run_row_once_on_base_lines_of_each_tile_group") {
  RowRanges grouped;  // reused across calls, as the executor does
  for (GridDims d : {GridDims{60, 36, 5}, GridDims{120, 7, 3}, GridDims{9, 5, 2}, GridDims{13, 1, 2},
                     GridDims{7, 6, 7}, GridDims{5, 3, 1}, GridDims{11, 6, 13}}) {
    for (int dil : {1, 2, 3}) {
      CAPTURE(d.x);
      CAPTURE(d.y);
      CAPTURE(d.z);
      CAPTURE(dil);
      std::mt19937 rng(uint32_t(d.x * 7 + d.z * 3 + dil));
      // -1: no runs given (every row); window: runs only in planes [3 dil, 5 dil)
      // (their first plane a member whose base plane lies before it),
      // as a streamed conv's chunk passes them (group_lines visits only the lines near them).
      for (double p : {0.0, 0.05, 0.4, 1.0, -1.0})
      for (bool window : {false, true}) {
        if (window && p < 0) continue;
        CAPTURE(p);
        CAPTURE(window);
        std::bernoulli_distribution on(p < 0 ? 1.0 : p);
        std::vector<uint8_t> mask(size_t(d.count()));
        for (auto& m : mask) m = on(rng);
        if (window)
          for (int64_t v = 0; v < d.count(); ++v) {
            const int64_t z = v / (int64_t(d.x) * d.y);
            if (z < 3 * dil || z >= 5 * dil) mask[size_t(v)] = 0;
          }
        const auto r = RowRanges::from_mask(d, mask.data(), 4);
        std::vector<uint8_t> want(mask.size(), 0);
        for (const auto& [b, e] : r->runs)
          for (int64_t v = b; v < e; ++v) want[size_t(v)] = 1;
        group_lines(p < 0 ? nullptr : r.get(), d, dil, grouped);
        REQUIRE((grouped.grouped.empty() || grouped.grouped.size() == grouped.runs.size()));
        std::vector<int> covered(mask.size(), 0);
        int64_t extra = 0, rows = 0;
        for (size_t k = 0; k < grouped.runs.size(); ++k) {
          const auto [b, e] = grouped.runs[k];
          const bool pr = !grouped.grouped.empty() && grouped.grouped[k];
          REQUIRE(b < e);
          CHECK(b / d.x == (e - 1) / d.x);
          const int64_t y = (b / d.x) % d.y, z = (b / d.x) / d.y;
          CHECK(y % (2 * dil) < dil);  // a base line
          CHECK(z % (2 * dil) < dil);
          const bool hy = y + dil < d.y, hz = z + dil < d.z;
          CHECK(pr == (hy || hz));  // grouped exactly when another member exists
          std::vector<int64_t> offs{0};
          if (pr) {
            if (hy) offs.push_back(int64_t(dil) * d.x);
            if (hz) offs.push_back(int64_t(dil) * d.x * d.y);
            if (hy && hz) offs.push_back(int64_t(dil) * d.x * (1 + d.y));
          }
          for (int64_t v = b; v < e; ++v) {
            bool needed = false;
            for (int64_t off : offs) {
              ++covered[size_t(v + off)];
              needed |= want[size_t(v + off)] != 0;
              extra += !want[size_t(v + off)];
              ++rows;
            }
            CHECK(needed);  // the union only
          }
        }
        CHECK(rows == grouped.rows);
        int64_t missed = 0, twice = 0;
        for (size_t v = 0; v < mask.size(); ++v) {
          missed += want[v] && covered[v] == 0;
          twice += covered[v] > 1;
        }
        CHECK(missed == 0);
        CHECK(twice == 0);
        if ((p == 1.0 && !window) || p < 0) CHECK(extra == 0);  // a window cuts groups: their other lines are extra
        check_tiles_partition_runs(grouped);
      }
    }
  }
}

// clip_rows (the chunks of a streamed pre-activation): exactly the rows of the
// runs, or of the whole grid, that lie in the window of whole planes, each once,
// in order, as runs on one line that the tiles partition.
TEST_CASE("clip_rows_keeps_exactly_the_rows_inside_a_window_of_whole_planes") {
  const GridDims d{300, 5, 9};  // lines longer than kOpTileRows too
  std::mt19937 rng(7);
  std::bernoulli_distribution on(0.3);
  std::vector<uint8_t> mask(size_t(d.count()));
  for (auto& m : mask) m = on(rng);
  const auto runs = RowRanges::from_mask(d, mask.data(), 1);
  const int64_t P = int64_t(d.x) * d.y;
  RowRanges out;
  for (const RowRanges* rr : {runs.get(), static_cast<const RowRanges*>(nullptr)})
    for (auto [z0, z1] : {std::pair{0, 9}, std::pair{2, 5}, std::pair{8, 9}, std::pair{4, 4}}) {
      CAPTURE(z0);
      CAPTURE(z1);
      CAPTURE(rr != nullptr);
      out.runs.emplace_back(0, 1);  // stale content is cleared
      clip_rows(rr, d, z0 * P, z1 * P, out);
      std::vector<int> covered(mask.size(), 0);
      int64_t prev = -1;
      for (const auto& [b, e] : out.runs) {
        REQUIRE(b < e);
        CHECK(b >= prev);
        CHECK(b / d.x == (e - 1) / d.x);
        prev = e;
        for (int64_t r = b; r < e; ++r) ++covered[size_t(r)];
      }
      int64_t rows = 0;
      for (int64_t r = 0; r < d.count(); ++r) {
        const bool inside = r >= z0 * P && r < z1 * P && (!rr || mask[size_t(r)]);
        CHECK(covered[size_t(r)] == (inside ? 1 : 0));
        rows += inside;
      }
      CHECK(out.rows == rows);
      CHECK(out.grouped.empty());
      check_tiles_partition_runs(out);
    }
}
