#include <doctest/doctest.h>

#include <fstream>

#include "ssc/formats/error.h"
#include "ssc/formats/taxonomy.h"
#include "test_support.h"

namespace {

std::string write_tmp(const std::string& text) {
  static int k = 0;
  const std::string p = ssc::test::temp_dir("tax") + "/t" + std::to_string(k++) + ".txt";
  std::ofstream(p) << text;
  return p;
}

const char* kDefaultText = R"(# the default taxonomy, written out
fine: empty ceiling floor wall window chair bed sofa table tvs furniture objects
rank 3: empty = empty | layout-horizontal = ceiling floor | layout-vertical = wall window | seating = chair sofa | furniture = bed table furniture | objects = tvs objects
rank 2: empty = empty | layout = ceiling floor wall window | objects = chair bed sofa table tvs furniture objects
rank 1: empty = empty | occupied = ceiling floor wall window chair bed sofa table tvs furniture objects
)";

}  // namespace

TEST_CASE("map36to12_matches_the_sscnet_table") {
  const int expect[37] = {0, 1, 2, 3, 4, 11, 5, 6, 7, 8, 8, 10, 10, 10, 11, 11, 9, 8, 11,
                          11, 11, 11, 11, 11, 11, 11, 11, 10, 10, 11, 8, 10, 11, 9, 11, 11, 11};
  for (int i = 0; i < 37; ++i) CHECK(ssc::map36to12(uint8_t(i)) == expect[i]);
  CHECK(ssc::map36to12(255) == 255);
}

TEST_CASE("default_taxonomy_is_models_md_12_6_3_2") {
  const auto& t = ssc::Taxonomy::default_taxonomy();
  CHECK(t.num_classes[4] == 12);
  CHECK(t.num_classes[3] == 6);
  CHECK(t.num_classes[2] == 3);
  CHECK(t.num_classes[1] == 2);
  CHECK(t.cast(1, 3) == 1);   // ceiling -> layout-horizontal
  CHECK(t.cast(4, 3) == 2);   // window -> layout-vertical
  CHECK(t.cast(7, 3) == 3);   // sofa -> seating
  CHECK(t.cast(6, 3) == 4);   // bed -> furniture
  CHECK(t.cast(9, 3) == 5);   // tvs -> objects
  CHECK(t.cast(3, 2) == 1);
  CHECK(t.cast(5, 2) == 2);
  CHECK(t.cast(11, 1) == 1);
  for (int r = 1; r <= 4; ++r) {
    CHECK(t.cast(0, r) == 0);
    CHECK(t.cast(255, r) == 255);
  }
  CHECK(t.palette.size() == 12);
  CHECK(t.palette[1] == std::array<uint8_t, 3>{214, 38, 40});
  ssc::LabelVolume v({4, 1, 1}, 0);
  v.data = {0, 6, 255, 4};
  t.cast_inplace(v, 2);
  CHECK(v.data == std::vector<uint8_t>{0, 2, 255, 1});
}

TEST_CASE("taxonomy_file_with_the_default_contents_loads_equal") {
  const auto t = ssc::Taxonomy::load(write_tmp(kDefaultText));
  const auto& d = ssc::Taxonomy::default_taxonomy();
  CHECK(t.from_fine == d.from_fine);
  CHECK(t.class_names == d.class_names);
  CHECK(t.num_classes == d.num_classes);
}

TEST_CASE("taxonomy_file_that_is_not_a_hierarchy_is_rejected") {
  std::string s = kDefaultText;
  // rank 2 splits rank-3 "seating" (chair, sofa) between layout and objects.
  const std::string split =
      "fine: empty ceiling floor wall window chair bed sofa table tvs furniture objects\n"
      "rank 3: empty = empty | layout-horizontal = ceiling floor | layout-vertical = wall window | seating = chair sofa | furniture = bed table furniture | objects = tvs objects\n"
      "rank 2: empty = empty | layout = ceiling floor wall window chair | objects = bed sofa table tvs furniture objects\n"
      "rank 1: empty = empty | occupied = ceiling floor wall window chair bed sofa table tvs furniture objects\n";
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp(split)), doctest::Contains("is split between"), ssc::Error);
  const std::string two_parents =
      "fine: empty a b\nrank 3: empty = empty | x = a b | y = b\nrank 2: empty = empty | x = a b\nrank 1: empty = empty | o = a b\n";
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp(two_parents)), doctest::Contains("two parents"), ssc::Error);
  const std::string orphan =
      "fine: empty a b\nrank 3: empty = empty | x = a\nrank 2: empty = empty | x = a b\nrank 1: empty = empty | o = a b\n";
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp(orphan)), doctest::Contains("no parent"), ssc::Error);
  const std::string empty_merged =
      "fine: empty a b\nrank 3: empty = empty a | x = b\nrank 2: empty = empty | x = a b\nrank 1: empty = empty | o = a b\n";
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp(empty_merged)), doctest::Contains("empty class"), ssc::Error);
  const std::string unknown =
      "fine: empty a b\nrank 3: empty = empty | x = a c\nrank 2: empty = empty | x = a b\nrank 1: empty = empty | o = a b\n";
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp(unknown)), doctest::Contains("unknown fine class 'c'"), ssc::Error);
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp("fine: empty a\nrank 3 empty = empty\n")),
                       doctest::Contains(":2: expected"), ssc::Error);
  CHECK_THROWS_WITH_AS(ssc::Taxonomy::load(write_tmp("fine: empty a b\n")), doctest::Contains("rank 1 has no classes"),
                       ssc::Error);
}
