#pragma once

namespace mocap::apps {
// Parses the command line and runs the subcommand; returns the process exit code.
int runCli(int argc, char** argv);
}
