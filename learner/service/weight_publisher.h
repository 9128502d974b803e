// The learner's current LoRA weight version, shared with every WatchWeights stream. Publish swaps
// in a new immutable WeightSet and wakes all watchers; each stream sends from the shared set, so a
// version is never copied per actor.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "protocol/episode.h"

namespace viper::learner {

class WeightPublisher {
 public:
  WeightPublisher() = default;
  WeightPublisher(const WeightPublisher&) = delete;
  WeightPublisher& operator=(const WeightPublisher&) = delete;

  // Makes `set` current. INVALID_ARGUMENT when it fails ValidateWeightSet or its version is
  // negative; FAILED_PRECONDITION when its version is not above the current one (actors keep only
  // newer versions, so a lower one would never reach them). Thread-safe.
  absl::Status Publish(protocol::WeightSet set);
  absl::Status Publish(std::shared_ptr<const protocol::WeightSet> set);

  // Null before the first Publish.
  std::shared_ptr<const protocol::WeightSet> Current() const;
  int64_t current_version() const;  // -1 before the first Publish

  // The current set as soon as its version is above `have_version`: at once when it already is (a
  // late-joining actor), else when Publish makes it so. Null when `deadline` passes, `stop`
  // (polled every `poll`, so a cancelled RPC or a stopping server is noticed) returns true, or
  // Close() was called.
  std::shared_ptr<const protocol::WeightSet> WaitNewer(int64_t have_version, absl::Time deadline,
                                             const std::function<bool()>& stop = {},
                                             absl::Duration poll = absl::Milliseconds(50)) const;

  // Wakes every waiter for good: WaitNewer returns null from now on. For the learner's shutdown.
  void Close();
  bool closed() const;

 private:
  mutable absl::Mutex mu_;
  mutable absl::CondVar cv_;
  std::shared_ptr<const protocol::WeightSet> current_ ABSL_GUARDED_BY(mu_);
  bool closed_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace viper::learner
