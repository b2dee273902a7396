// The neighbour tables behind the profile's build times: a sparse set found
// through the dense row table and the same set found through the hash grid
// give identical kernel maps for every geometry, forward and transposed, and
// a stored table is the same whatever the number of threads filling it.
#include <doctest/doctest.h>

#include <algorithm>
#include <random>

#include "tensor/kernel_map.h"

using namespace ssc;
using namespace ssc::engine;

namespace {

std::vector<uint8_t> random_mask(GridDims d, double density, uint32_t seed) {
  std::mt19937 rng(seed);
  std::bernoulli_distribution keep(density);
  std::vector<uint8_t> m(size_t(d.count()));
  for (auto& v : m) v = keep(rng);
  m[0] = 1;
  return m;
}

std::vector<int32_t> table(const KernelMap& map) {
  std::vector<int32_t> t(size_t(map.rows() * map.volume()));
  std::vector<int32_t> scratch(t.size());
  const int32_t* p = map.range(0, map.rows(), scratch.data());
  t.assign(p, p + t.size());
  return t;
}

}  // namespace

TEST_CASE("dense_row_lookup_and_hash_grid_give_identical_kernel_maps_for_every_geometry") {
  const GridDims d{9, 6, 7};
  const auto in_mask = random_mask(d, 0.4, 11);
  auto dense_in = CoordSet::from_mask(d, in_mask.data());
  auto hash_in = CoordSet::from_mask(d, in_mask.data(), CoordSet::Lookup::hash);
  REQUIRE(dense_in->dense_lookup());
  REQUIRE_FALSE(hash_in->dense_lookup());
  for (int k : {1, 2, 3, 5})
    for (int s : {1, 2})
      for (int dil : {1, 2})
        for (bool tr : {false, true}) {
          if (tr && (k != 2 || s != 2 || dil != 1)) continue;  // deconv: 2x2x2 stride 2
          if (!tr && k % 2 == 0) continue;
          const MapGeometry g{k, s, dil, tr ? 0 : dil * (k - 1) / 2, tr};
          const GridDims od = map_output_dims(d, g);
          CAPTURE(k);
          CAPTURE(s);
          CAPTURE(dil);
          CAPTURE(tr);
          const auto out_mask = random_mask(od, 0.5, 12);
          auto out = CoordSet::from_mask(od, out_mask.data());
          const KernelMap a(dense_in, out, g), b(hash_in, out, g);
          CHECK(table(a) == table(b));
          CHECK(a.present_entries() == b.present_entries());
          // The full output grid walks its coordinates without a division per row.
          const KernelMap fa(dense_in, CoordSet::full(od), g), fb(hash_in, CoordSet::full(od), g);
          CHECK(table(fa) == table(fb));
        }
}

TEST_CASE("stored_kernel_maps_are_the_same_whatever_the_thread_count") {
  const GridDims d{40, 20, 30};
  const auto mask = random_mask(d, 0.3, 13);
  auto set = CoordSet::from_mask(d, mask.data());
  const MapGeometry g{3, 1, 2, 2, false};
  const KernelMap one(set, set, g, KernelMap::kDefaultStoreLimitBytes, 1);
  const KernelMap two(set, set, g, KernelMap::kDefaultStoreLimitBytes, 2);
  REQUIRE(one.stored());
  CHECK(table(one) == table(two));
}

TEST_CASE("present_entries_of_a_full_grid_map_equal_the_count_of_its_table") {
  const GridDims d{7, 5, 6};
  for (const MapGeometry g : {MapGeometry{3, 1, 1, 1, false}, MapGeometry{5, 2, 1, 2, false},
                              MapGeometry{3, 1, 3, 3, false}, MapGeometry{2, 2, 1, 0, true}}) {
    const KernelMap m(CoordSet::full(d), CoordSet::full(map_output_dims(d, g)), g);
    const auto t = table(m);
    CHECK(m.present_entries() == std::count_if(t.begin(), t.end(), [](int32_t e) { return e >= 0; }));
  }
}
