// Hash grid, coordinate sets and kernel maps.
#include <doctest/doctest.h>

#include <cstdio>
#include <fstream>
#include <random>
#include <set>
#include <string>

#include "engine_test_util.h"
#include "ssc/formats/error.h"
#include "tensor/coord_set.h"
#include "tensor/huge_alloc.h"
#include "tensor/kernel_map.h"

using namespace ssc;
using namespace ssc::engine;

TEST_CASE("hash_grid_finds_every_key_and_never_confuses_keys_that_share_low_bits") {
  HashGrid h;
  std::mt19937_64 rng(7);
  std::set<uint64_t> keys;
  // Keys that differ only in the high axis (z) or only above bit 32 collide in
  // any hash that truncates; exact keys must keep them apart.
  for (int i = 0; i < 3000; ++i) keys.insert(pack_coord(5, 9, i));
  for (int i = 0; i < 3000; ++i) keys.insert(pack_coord(int(rng() % kMaxAxis), int(rng() % kMaxAxis), int(rng() % kMaxAxis)));
  int32_t value = 0;
  for (uint64_t k : keys) CHECK(h.insert(k, value++));
  CHECK(h.size() == keys.size());
  CHECK(h.capacity() >= 2 * keys.size());
  value = 0;
  for (uint64_t k : keys) CHECK(h.find(k) == value++);
  CHECK(h.find(pack_coord(5, 9, 3000)) == -1);
  CHECK(h.find(pack_coord(5, 10, 0)) == -1);
  CHECK_FALSE(h.insert(pack_coord(5, 9, 0), 99));  // present: refused, value unchanged
  CHECK(h.find(pack_coord(5, 9, 0)) == 0);
}

TEST_CASE("coord_set_rows_follow_linear_order_and_lookups_match_the_mask") {
  const GridDims d{7, 5, 9};
  auto s = test::random_set(d, 0.4, 3);
  CHECK_FALSE(s->is_full());
  const auto mask = s->mask();
  int64_t prev = -1;
  for (int64_t r = 0; r < s->size(); ++r) {
    CHECK(s->linear(r) > prev);
    prev = s->linear(r);
    const Coord c = s->coord(r);
    CHECK(s->find(c.x, c.y, c.z) == r);
  }
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) CHECK((s->find(x, y, z) >= 0) == (mask[size_t(d.index(x, y, z))] != 0));
  CHECK(s->find(-1, 0, 0) == -1);
  CHECK(s->find(7, 0, 0) == -1);
}

TEST_CASE("coord_set_from_coords_rejects_duplicates_and_out_of_grid_voxels") {
  const GridDims d{4, 4, 4};
  CHECK_THROWS_AS(CoordSet::from_coords(d, {{1, 1, 1}, {1, 1, 1}}), ssc::Error);
  CHECK_THROWS_AS(CoordSet::from_coords(d, {{4, 0, 0}}), ssc::Error);
  CHECK_THROWS_AS(CoordSet::full(GridDims{0, 3, 3}), ssc::Error);
  auto s = CoordSet::from_coords(d, {{3, 3, 3}, {0, 0, 0}});
  CHECK(s->size() == 2);
  CHECK(s->find(0, 0, 0) == 0);
  CHECK(s->find(3, 3, 3) == 1);
}

TEST_CASE("a_mask_with_every_voxel_gives_the_full_set") {
  const GridDims d{3, 2, 5};
  std::vector<uint8_t> all(size_t(d.count()), 1);
  CHECK(CoordSet::from_mask(d, all.data())->is_full());
}

// The dense fast path (index arithmetic) and the hash-grid path must give the
// same table for the same voxels.
TEST_CASE("dense_kernel_maps_equal_hash_grid_maps_for_every_geometry") {
  const GridDims d{7, 5, 9};
  auto full = CoordSet::full(d);
  std::vector<Coord> all;
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) all.push_back({x, y, z});
  // Same voxels, but forced through the hash: add a far voxel to a bigger grid.
  for (int k : {1, 3, 5, 7})
    for (int s : {1, 2})
      for (int dil : {1, 2, 3}) {
        const MapGeometry g{k, s, dil, dil * (k - 1) / 2, false};
        const GridDims od = map_output_dims(d, g);
        if (od.count() <= 0) continue;
        KernelMap dense(full, CoordSet::full(od), g);
        CHECK_FALSE(dense.stored());
        // A sparse input set missing one voxel: every other entry must agree.
        std::vector<uint8_t> mask(size_t(d.count()), 1);
        mask[size_t(d.index(3, 2, 4))] = 0;
        auto holey = CoordSet::from_mask(d, mask.data());
        KernelMap sparse(holey, CoordSet::full(od), g);
        CHECK(sparse.stored());
        std::vector<int32_t> a(size_t(dense.rows() * dense.volume()));
        dense.fill(0, dense.rows(), a.data());
        std::vector<int32_t> scratch(a.size());
        const int32_t* b = sparse.range(0, sparse.rows(), scratch.data());
        const int32_t hole = int32_t(d.index(3, 2, 4));
        for (size_t e = 0; e < a.size(); ++e) {
          if (a[e] == hole) {
            CHECK(b[e] == -1);
          } else if (a[e] < 0) {
            CHECK(b[e] == -1);
          } else {
            CHECK(holey->linear(b[e]) == a[e]);
          }
        }
      }
}

TEST_CASE("kernel_map_cache_shares_maps_with_the_same_sets_and_geometry") {
  KernelMapCache cache;
  auto a = CoordSet::full({6, 6, 6});
  auto b = test::random_set({6, 6, 6}, 0.5, 9);
  const MapGeometry g3{3, 1, 1, 1, false}, g3d2{3, 1, 2, 2, false};
  auto m1 = cache.get(a, a, g3);
  auto m2 = cache.get(a, a, g3);
  auto m3 = cache.get(a, a, g3d2);
  auto m4 = cache.get(b, b, g3);
  CHECK(m1.get() == m2.get());
  CHECK(m1.get() != m3.get());
  CHECK(m1.get() != m4.get());
  CHECK(cache.builds() == 3);
}

TEST_CASE("submanifold_maps_have_identity_centre_and_mirrored_offsets") {
  auto s = test::random_set({7, 5, 9}, 0.5, 5);
  KernelMap m(s, s, MapGeometry{3, 1, 1, 1, false});
  std::vector<int32_t> scratch(size_t(m.rows() * 27));
  const int32_t* t = m.range(0, m.rows(), scratch.data());
  for (int64_t o = 0; o < m.rows(); ++o) {
    CHECK(t[o * 27 + 13] == o);
    for (int k = 0; k < 27; ++k) {
      const int32_t i = t[o * 27 + k];
      if (i >= 0) CHECK(t[int64_t(i) * 27 + (26 - k)] == o);
    }
  }
}

TEST_CASE("transposed_map_is_the_inverse_of_the_strided_map") {
  const GridDims coarse{3, 4, 2};
  const MapGeometry down{2, 2, 1, 0, false}, up{2, 2, 1, 0, true};
  const GridDims fine = map_output_dims(coarse, up);
  CHECK(fine == GridDims{6, 8, 4});
  KernelMap dn(CoordSet::full(fine), CoordSet::full(coarse), down);
  KernelMap tr(CoordSet::full(coarse), CoordSet::full(fine), up);
  std::vector<int32_t> a(size_t(dn.rows() * 8)), b(size_t(tr.rows() * 8));
  dn.fill(0, dn.rows(), a.data());
  tr.fill(0, tr.rows(), b.data());
  for (int64_t c = 0; c < dn.rows(); ++c)
    for (int k = 0; k < 8; ++k) {
      const int32_t f = a[size_t(c * 8 + k)];
      REQUIRE(f >= 0);
      CHECK(b[size_t(int64_t(f) * 8 + k)] == c);
    }
  for (int64_t f = 0; f < tr.rows(); ++f) {
    int valid = 0;
    for (int k = 0; k < 8; ++k) valid += b[size_t(f * 8 + k)] >= 0;
    CHECK(valid == 1);
  }
}

// The VmFlags of the mapping of /proc/self/smaps that holds address a, and its end.
static std::pair<std::string, uintptr_t> smaps_flags(uintptr_t a) {
  std::ifstream f("/proc/self/smaps");
  std::string line;
  bool inside = false;
  uintptr_t end = 0;
  while (std::getline(f, line)) {
    unsigned long lo = 0, hi = 0;
    if (std::sscanf(line.c_str(), "%lx-%lx ", &lo, &hi) == 2 && line.find(':') > line.find(' ')) {
      inside = a >= lo && a < hi;
      end = hi;
      continue;
    }
    if (inside && line.rfind("VmFlags:", 0) == 0) return {line, end};
  }
  return {"", 0};
}

TEST_CASE("huge_page_buffers_advise_whole_2mib_pages_before_their_first_touch") {
  constexpr uintptr_t kHuge = uintptr_t(2) << 20;
  // engine::ScratchVector (1 MiB and more): 2 MiB aligned, and the advice
  // covers the whole 2 MiB page although only 1.2 MB were asked for (advice
  // on the requested bytes alone splits the mapping inside the page, which
  // then cannot be huge).
  ScratchVector<int32_t> v(307200, 7);
  const uintptr_t p = reinterpret_cast<uintptr_t>(v.data());
  CHECK(p % kHuge == 0);
  CHECK(v[0] == 7);
  CHECK(v[307199] == 7);
  auto [flags, end] = smaps_flags(p);
  REQUIRE(!flags.empty());
  CHECK(flags.find(" hg") != std::string::npos);
  CHECK(end >= p + kHuge);
  // Below 1 MiB: plain malloc, no advice needed.
  ScratchVector<int32_t> small(1000, 1);
  CHECK(small[999] == 1);

  // ssc::detail::reserve_huge on a plain vector (formats' volumes): the
  // aligned 2 MiB pages inside the reserved range are advised, the contents
  // are those of assign, and a range holding no whole page is left alone.
  std::vector<float> big;
  detail::reserve_huge(big, size_t(8) << 18);  // 8 MiB
  big.assign(size_t(8) << 18, 0.5f);
  const uintptr_t b = reinterpret_cast<uintptr_t>(big.data());
  const uintptr_t first = (b + kHuge - 1) & ~(kHuge - 1);
  auto [bflags, bend] = smaps_flags(first);
  CHECK(bflags.find(" hg") != std::string::npos);
  CHECK(bend >= first + kHuge);
  CHECK(big.back() == 0.5f);
  const LabelVolume labels(kGrid240, 3);
  CHECK(labels.data.size() == size_t(kGrid240.count()));
  CHECK(labels.data.front() == 3);
  CHECK(labels.data.back() == 3);
  detail::advise_huge_pages(nullptr, 0);
  detail::advise_huge_pages(big.data(), 100);  // no whole page: nothing to do
}
