// ParallelRunner: every index runs once per Run, on distinct threads (index 0 on the caller's),
// Run returns only after all have finished, and the pool threads persist across runs.
#include "common/parallel_runner.h"

#include <atomic>
#include <chrono>
#include <set>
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
    runner.Run([&](int i) {
      // The slowest index is a pool thread's: Run must still wait for it.
      if (i == 2) std::this_thread::sleep_for(std::chrono::milliseconds(2));
      calls[i]++;
      ids[i] = std::this_thread::get_id();
      finished++;
    });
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
  runner.Run([&](int i) {
    EXPECT_EQ(i, 0);
    id = std::this_thread::get_id();
  });
  EXPECT_EQ(id, std::this_thread::get_id());
}

}  // namespace
}  // namespace viper
