// Helpers shared by the test areas.
#pragma once
#include <optional>
#include <string>
#include <vector>

namespace ssc::test {

// The real NYU sample (SSC_NYU_SAMPLE, else <source>/../shared/data/nyu-sample).
// Missing: under CI=true the calling test fails; elsewhere it prints
// "[ssc-skip] <why>" (ctest reports the test skipped) and returns nullopt.
std::optional<std::string> nyu_sample_dir();

// Prints "[ssc-skip] why" so ctest reports the test as skipped.
void skip(const std::string& why);

// A fresh empty directory under the build tree's temp area, removed at exit.
std::string temp_dir(const std::string& tag);

struct RunResult {
  int exit_code = -1;
  std::string out, err;
};
// Runs build/bin/ssc with the given arguments (no shell interpolation issues:
// each argument is single-quoted).
RunResult run_ssc(const std::vector<std::string>& args);
// The path of build/bin/ssc (for command lines that set the environment).
std::string ssc_binary();
// Runs any command line through /bin/sh.
RunResult run_shell(const std::string& command);

bool have_torch();  // /usr/bin/python3 could import torch and numpy when the build was configured
std::string source_dir();

}  // namespace ssc::test
