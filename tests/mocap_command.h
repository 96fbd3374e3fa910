// Runs the built `mocap` program as a user would (the whole-system tests' helper):
// its exit status and everything it printed, stdout and stderr together.
#pragma once

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <string>

namespace mocap::cli_test {

struct CommandResult {
  int exit_code;
  std::string output;
};

inline CommandResult mocap(const std::string& args) {
  const std::string command = std::string(MOCAP_BINARY_DIR) + "/mocap " + args + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return {-1, ""};
  std::string output;
  std::array<char, 4096> buffer;
  while (std::fgets(buffer.data(), buffer.size(), pipe)) output += buffer.data();
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
}

// A fresh folder `name` under the build's test-output/ (emptied if it was there). With
// create = false only its parent is made: for a command that must create it itself.
inline std::string freshDir(const std::string& name, bool create = true) {
  const std::filesystem::path p = std::filesystem::path(MOCAP_BINARY_DIR) / "test-output" / name;
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(create ? p : p.parent_path());
  return p.string();
}

}  // namespace mocap::cli_test
