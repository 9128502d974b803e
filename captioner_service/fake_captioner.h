// A stand-in for Florence-2 in tests and load tests: the caption is a pure function of the
// image's pixels ("mean colour R G B"), each batch takes a configurable time, and every call is
// recorded so tests can see how the service batched.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "captioner_service/captioner.h"

namespace viper::captioner_service {

struct FakeCaptionerOptions {
  absl::Duration latency_per_batch = absl::ZeroDuration();
  absl::Duration latency_per_image = absl::ZeroDuration();
  std::vector<std::string> tasks = {"<CAPTION>", "<DETAILED_CAPTION>", "<MORE_DETAILED_CAPTION>"};
  std::string model_id = "fake-captioner/mean-colour-v1";
  // Keep every call's size and settings for calls(); off for long load tests, whose memory this
  // would grow.
  bool record_calls = true;
};

class FakeCaptioner final : public Captioner {
 public:
  struct Call {
    int batch_size = 0;
    CaptionSettings settings;
  };

  explicit FakeCaptioner(FakeCaptionerOptions options = {});

  // "mean colour R G B" with each channel's mean rounded down; what Caption returns.
  static std::string CaptionFor(const Image& image);

  absl::StatusOr<std::vector<std::string>> Caption(const std::vector<const Image*>& images,
                                                   const CaptionSettings& settings) override;
  // Returns the image unchanged and counts it (images_prepared), so tests see which requests
  // paid for preparation.
  Image PrepareForBatch(Image image) const override;
  bool SupportsTask(absl::string_view task) const override;
  std::string model_id() const override { return options_.model_id; }

  // While paused, Caption records its call and then blocks until Resume(); lets tests hold the
  // service's worker busy at a known point.
  void Pause();
  void Resume();
  // The next Caption call returns `status` instead of captions.
  void FailNextCall(absl::Status status);
  // Waits until at least `n` calls have started; false on timeout.
  bool WaitForCalls(int n, absl::Duration timeout);

  std::vector<Call> calls() const;  // empty unless record_calls
  std::vector<int> batch_sizes() const;
  int64_t calls_started() const;
  int64_t images_captioned() const;
  int64_t images_prepared() const;
  int largest_batch() const;

 private:
  const FakeCaptionerOptions options_;
  mutable absl::Mutex mu_;
  bool paused_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status fail_next_ ABSL_GUARDED_BY(mu_);
  std::vector<Call> calls_ ABSL_GUARDED_BY(mu_);
  int64_t calls_started_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t images_captioned_ ABSL_GUARDED_BY(mu_) = 0;
  mutable int64_t images_prepared_ ABSL_GUARDED_BY(mu_) = 0;
  int largest_batch_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace viper::captioner_service
