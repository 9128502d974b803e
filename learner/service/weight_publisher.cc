#include "learner/service/weight_publisher.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "protocol/weight_chunks.h"

namespace viper::learner {

absl::Status WeightPublisher::Publish(protocol::WeightSet set) {
  return Publish(std::make_shared<const protocol::WeightSet>(std::move(set)));
}

absl::Status WeightPublisher::Publish(std::shared_ptr<const protocol::WeightSet> set) {
  if (set == nullptr) return absl::InvalidArgumentError("Publish: null weight set");
  if (set->version < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("Publish: version must be >= 0, got ", set->version));
  }
  // Checked here, once, so a bad set never reaches the streams (where it would break every actor).
  if (absl::Status s = protocol::ValidateWeightSet(*set); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("Publish: ", s.message()));
  }
  absl::MutexLock lock(&mu_);
  if (current_ != nullptr && set->version <= current_->version) {
    return absl::FailedPreconditionError(absl::StrCat("Publish: version ", set->version,
                                                      " is not above the current version ",
                                                      current_->version));
  }
  current_ = std::move(set);
  cv_.SignalAll();
  return absl::OkStatus();
}

std::shared_ptr<const protocol::WeightSet> WeightPublisher::Current() const {
  absl::MutexLock lock(&mu_);
  return current_;
}

int64_t WeightPublisher::current_version() const {
  absl::MutexLock lock(&mu_);
  return current_ == nullptr ? -1 : current_->version;
}

std::shared_ptr<const protocol::WeightSet> WeightPublisher::WaitNewer(int64_t have_version,
                                                            absl::Time deadline,
                                                            const std::function<bool()>& stop,
                                                            absl::Duration poll) const {
  absl::MutexLock lock(&mu_);
  while (true) {
    if (closed_) return nullptr;
    if (current_ != nullptr && current_->version > have_version) return current_;
    const absl::Time now = absl::Now();
    if (now >= deadline) return nullptr;
    // `stop` runs under mu_: it must be a cheap flag check that never calls back into this object.
    if (stop && stop()) return nullptr;
    cv_.WaitWithDeadline(&mu_, std::min(deadline, now + poll));
  }
}

void WeightPublisher::Close() {
  absl::MutexLock lock(&mu_);
  closed_ = true;
  cv_.SignalAll();
}

bool WeightPublisher::closed() const {
  absl::MutexLock lock(&mu_);
  return closed_;
}

}  // namespace viper::learner
