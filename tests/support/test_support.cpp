#include "test_support.h"

#include <doctest/doctest.h>
#include <unistd.h>
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

namespace fs = std::filesystem;

namespace ssc::test {

std::string source_dir() { return SSC_SOURCE_DIR; }

void skip(const std::string& why) { std::cout << "[ssc-skip] " << why << std::endl; }

static bool under_ci() {
  const char* ci = std::getenv("CI");
  return ci && std::string(ci) == "true";
}

std::optional<std::string> nyu_sample_dir() {
  std::string dir;
  if (const char* env = std::getenv("SSC_NYU_SAMPLE")) dir = env;
  else dir = source_dir() + "/../shared/data/nyu-sample";
  if (fs::exists(dir + "/NYU0001_0000.bin") && fs::exists(dir + "/NYU0001_0000.png")) return dir;
  const std::string why = "NYU sample not found in " + dir + " (set SSC_NYU_SAMPLE)";
  if (under_ci()) FAIL(why);
  skip(why);
  return std::nullopt;
}

std::string temp_dir(const std::string& tag) {
  static const fs::path root = fs::temp_directory_path() / ("ssc-tests-" + std::to_string(::getpid()));
  static struct Cleanup {
    ~Cleanup() {
      std::error_code ec;
      fs::remove_all(root, ec);
    }
  } cleanup;
  static int counter = 0;
  fs::path dir = root / (tag + "-" + std::to_string(counter++));
  fs::create_directories(dir);
  return dir.string();
}

static std::string quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  return q + "'";
}

RunResult run_shell(const std::string& command) {
  const std::string dir = temp_dir("run");
  const std::string out = dir + "/out", err = dir + "/err";
  const std::string full = command + " >" + quote(out) + " 2>" + quote(err) + " </dev/null";
  const int status = std::system(full.c_str());
  RunResult r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
  auto slurp = [](const std::string& p) {
    std::ifstream in(p);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  };
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

RunResult run_ssc(const std::vector<std::string>& args) {
  std::string cmd = quote(SSC_BIN);
  for (const auto& a : args) cmd += " " + quote(a);
  return run_shell(cmd);
}

std::string ssc_binary() { return SSC_BIN; }

bool have_torch() { return SSC_TEST_HAVE_TORCH != 0; }

}  // namespace ssc::test
