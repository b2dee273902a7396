#include <doctest/doctest.h>

#include <filesystem>

#include "ssc/formats/error.h"
#include "test_support.h"

TEST_CASE("write_file_atomic_replaces_the_file_and_leaves_no_temporary") {
  const std::string dir = ssc::test::temp_dir("atomic");
  const std::string path = dir + "/out.bin";
  ssc::write_file_atomic(path, std::string_view("first"));
  ssc::write_file_atomic(path, std::string_view("second"));
  CHECK(ssc::read_file(path) == "second");
  int files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir)) (void)e, ++files;
  CHECK(files == 1);
}

TEST_CASE("write_file_atomic_into_a_missing_directory_fails_and_names_the_file") {
  const std::string path = ssc::test::temp_dir("atomic") + "/no/such/dir/out.bin";
  try {
    ssc::write_file_atomic(path, std::string_view("x"));
    FAIL("expected an error");
  } catch (const ssc::Error& e) {
    CHECK(std::string(e.what()).find(path) == 0);
  }
}

TEST_CASE("read_file_of_a_missing_file_names_it") {
  CHECK_THROWS_WITH_AS(ssc::read_file("/nonexistent/x.bin"), doctest::Contains("/nonexistent/x.bin: cannot open"),
                       ssc::Error);
}
