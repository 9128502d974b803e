// A fixed set of persistent threads that run one function over the indices 0..n-1 together:
// index 0 on the calling thread, the others on the pool's threads. For data parallelism inside
// one process, where a thread created per step would pay its start-up and a fresh malloc arena
// every time.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"

namespace viper {

class ParallelRunner {
 public:
  // `init` runs once on each pool thread before its first job (e.g. to set per-thread state).
  explicit ParallelRunner(int n, std::function<void()> init = nullptr);
  ~ParallelRunner();
  ParallelRunner(const ParallelRunner&) = delete;
  ParallelRunner& operator=(const ParallelRunner&) = delete;

  int size() const { return n_; }
  // Runs fn(i) for every i in [0, size()) and returns when all have returned. An exception from
  // fn(i), on whichever thread, is caught there and becomes the result: INTERNAL with its message,
  // the lowest such index's. Run calls are not reentrant.
  absl::Status Run(const std::function<void(int)>& fn);

 private:
  void Loop(int index);
  // fn(index), its exception (if any) recorded in errors_[index].
  void RunOne(const std::function<void(int)>& fn, int index);

  const int n_;
  const std::function<void()> init_;
  absl::Mutex mu_;
  const std::function<void(int)>* job_ ABSL_GUARDED_BY(mu_) = nullptr;
  int64_t generation_ ABSL_GUARDED_BY(mu_) = 0;
  int running_ ABSL_GUARDED_BY(mu_) = 0;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::string> errors_;  // per index, of the current Run; each written by its own thread
  std::vector<std::thread> threads_;
};

}  // namespace viper
