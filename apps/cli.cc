#include "apps/cli.h"

#include <CLI/CLI.hpp>

namespace mocap::apps {

int runCli(int argc, char** argv) {
  CLI::App app{"mocap: optical motion capture for a small marker rig"};
  app.require_subcommand(1);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  return 0;
}

}  // namespace mocap::apps
