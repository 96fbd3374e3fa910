// Helpers of the tests that write files: a fresh folder per test, and a file-size limit
// that makes write(2) fail part way (a full disk, reproducibly).
#pragma once

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <unistd.h>

#include <filesystem>
#include <string>
#include <utility>

namespace mocap::test_files {

// A fresh folder per test (and per process: two builds may run the suite at once),
// removed at the end: <tmp>/mocap_<tag>_<test name>_<pid>.
class TempDirTest : public ::testing::Test {
 protected:
  explicit TempDirTest(std::string tag) : tag_(std::move(tag)) {}
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = std::filesystem::temp_directory_path() /
            ("mocap_" + tag_ + "_" + info->name() + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(root_);
    std::filesystem::create_directories(root_);
  }
  void TearDown() override { std::filesystem::remove_all(root_); }
  std::filesystem::path root_;

 private:
  std::string tag_;
};

// For its scope, a write that would take one of this process's files past `bytes`
// fails with EFBIG (SIGXFSZ ignored, so the process lives on); both are restored at the
// end of the scope (only what was changed). ok() says whether the limit took.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) {
    struct sigaction ignore {};
    ignore.sa_handler = SIG_IGN;
    if (sigaction(SIGXFSZ, &ignore, &old_action_) != 0) return;
    signal_set_ = true;
    if (getrlimit(RLIMIT_FSIZE, &old_limit_) != 0) return;
    rlimit limit = old_limit_;
    limit.rlim_cur = bytes;
    ok_ = setrlimit(RLIMIT_FSIZE, &limit) == 0;
  }
  ~FileSizeLimit() {
    if (ok_) setrlimit(RLIMIT_FSIZE, &old_limit_);
    if (signal_set_) sigaction(SIGXFSZ, &old_action_, nullptr);
  }
  FileSizeLimit(const FileSizeLimit&) = delete;
  FileSizeLimit& operator=(const FileSizeLimit&) = delete;
  bool ok() const { return ok_; }

 private:
  struct sigaction old_action_ {};
  rlimit old_limit_{};
  bool signal_set_ = false;
  bool ok_ = false;
};

}  // namespace mocap::test_files
