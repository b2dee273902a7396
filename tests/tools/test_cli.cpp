#include <doctest/doctest.h>

#include "test_support.h"

TEST_CASE("ssc_without_a_subcommand_fails_with_usage") {
  auto r = ssc::test::run_ssc({});
  CHECK(r.exit_code != 0);
}

TEST_CASE("ssc_help_lists_subcommands_and_exits_zero") {
  auto r = ssc::test::run_ssc({"--help"});
  CHECK(r.exit_code == 0);
  CHECK(r.out.find("Usage") != std::string::npos);
}

TEST_CASE("ssc_unknown_subcommand_fails") {
  auto r = ssc::test::run_ssc({"no-such-command"});
  CHECK(r.exit_code != 0);
}
