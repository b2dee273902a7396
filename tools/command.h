// Subcommand registry for the `ssc` program. A subcommand lives in one
// tools/cmd_<name>.cpp file and registers itself:
//
//   static ssc::tools::Command reg("tsdf", "Compute the F-TSDF of a depth frame",
//     [](CLI::App& app) {
//       auto opts = std::make_shared<Options>();
//       app.add_option("--depth", opts->depth, "...")->required();
//       return [opts] { run(*opts); };   // called when the subcommand is chosen
//     });
//
// The action throws ssc::Error on failure; main() prints its one-line message
// to stderr and exits 1. Actions return normally for success (exit 0) or call
// std::exit themselves only for a non-zero, non-error status.
#pragma once
#include <CLI/CLI.hpp>
#include <functional>
#include <string>
#include <vector>

namespace ssc::tools {

using Action = std::function<void()>;
using Setup = std::function<Action(CLI::App&)>;

struct Command {
  Command(std::string name, std::string description, Setup setup);
};

struct CommandEntry {
  std::string name, description;
  Setup setup;
};
std::vector<CommandEntry>& command_registry();

}  // namespace ssc::tools
