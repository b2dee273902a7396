// The `ssc` command line: one program, one subcommand per tools/cmd_*.cpp.
#include <algorithm>
#include <cstdio>
#include <exception>

#include "command.h"
#include "ssc/formats/error.h"

int main(int argc, char** argv) {
  using namespace ssc::tools;
  CLI::App app{"ssc: semantic scene completion from a single depth image, on the CPU"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "ssc 0.1.0");

  auto& registry = command_registry();
  std::sort(registry.begin(), registry.end(), [](auto& a, auto& b) { return a.name < b.name; });
  std::vector<std::pair<CLI::App*, Action>> actions;
  for (auto& entry : registry) {
    CLI::App* sub = app.add_subcommand(entry.name, entry.description);
    actions.emplace_back(sub, entry.setup(*sub));
  }

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    for (auto& [sub, action] : actions)
      if (sub->parsed()) action();
  } catch (const ssc::Error& e) {
    std::fprintf(stderr, "ssc: %s\n", e.what());
    return 1;
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "ssc: out of memory\n");
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ssc: internal error: %s\n", e.what());
    return 2;
  }
  return 0;
}
