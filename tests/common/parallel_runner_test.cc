// ParallelRunner: every index runs once per Run, on distinct threads (index 0 on the caller's),
// Run returns only after all have finished, and the pool threads persist across runs.
#include "common/parallel_runner.h"

#include <atomic>
#include <chrono>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>

#include "gtest/gtest.h"

namespace viper {
namespace {

TEST(ParallelRunnerTest, EachIndexRunsOncePerRunOnItsOwnThread) {
  std::atomic<int> inits{0};
  ParallelRunner runner(3, [&] { inits++; });
  EXPECT_EQ(runner.size(), 3);
  std::set<std::thread::id> first_ids;
  for (int run = 0; run < 50; ++run) {
    std::vector<int> calls(3, 0);
    std::vector<std::thread::id> ids(3);
    std::atomic<int> finished{0};
    const absl::Status status = runner.Run([&](int i) {
      // The slowest index is a pool thread's: Run must still wait for it.
      if (i == 2) std::this_thread::sleep_for(std::chrono::milliseconds(2));
      calls[i]++;
      ids[i] = std::this_thread::get_id();
      finished++;
    });
    ASSERT_TRUE(status.ok()) << status;
    ASSERT_EQ(finished.load(), 3) << "Run returned before every index finished";
    EXPECT_EQ(calls, (std::vector<int>{1, 1, 1}));
    EXPECT_EQ(ids[0], std::this_thread::get_id());
    const std::set<std::thread::id> distinct(ids.begin(), ids.end());
    EXPECT_EQ(distinct.size(), 3u);
    if (run == 0) first_ids = distinct;
    EXPECT_EQ(distinct, first_ids) << "pool threads are reused, not recreated";
  }
  EXPECT_EQ(inits.load(), 2);  // once per pool thread
}

TEST(ParallelRunnerTest, OneIndexRunsOnTheCaller) {
  ParallelRunner runner(1);
  std::thread::id id;
  ASSERT_TRUE(runner
                  .Run([&](int i) {
                    EXPECT_EQ(i, 0);
                    id = std::this_thread::get_id();
                  })
                  .ok());
  EXPECT_EQ(id, std::this_thread::get_id());
}

// An exception on any thread, the caller's or a pool thread's, becomes Run's status (the lowest
// index's), Run still waits for every index, and the next Run starts clean.
TEST(ParallelRunnerTest, ExceptionsOnAnyThreadBecomeTheStatus) {
  ParallelRunner runner(3);
  std::atomic<int> finished{0};
  absl::Status s = runner.Run([&](int i) {
    if (i == 2) {
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
      throw std::runtime_error("pool thread failed");
    }
    finished++;
  });
  EXPECT_EQ(finished.load(), 2);
  EXPECT_EQ(s.code(), absl::StatusCode::kInternal);
  EXPECT_EQ(s.message(), "pool thread failed (thread 2)");
  s = runner.Run([&](int i) {
    if (i >= 1) throw std::runtime_error("index " + std::to_string(i));
  });
  EXPECT_EQ(s.message(), "index 1 (thread 1)");
  s = runner.Run([&](int i) {
    if (i == 0) throw std::logic_error("caller failed");
  });
  EXPECT_EQ(s.message(), "caller failed (thread 0)");
  EXPECT_TRUE(runner.Run([](int) {}).ok());
}

}  // namespace
}  // namespace viper
