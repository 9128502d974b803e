#include "captioner_service/fake_captioner.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"

namespace viper::captioner_service {

FakeCaptioner::FakeCaptioner(FakeCaptionerOptions options) : options_(std::move(options)) {}

std::string FakeCaptioner::CaptionFor(const Image& image) {
  uint64_t sum[3] = {0, 0, 0};
  const size_t pixels = image.rgb.size() / 3;
  for (size_t i = 0; i < pixels * 3; ++i) sum[i % 3] += static_cast<unsigned char>(image.rgb[i]);
  const uint64_t n = std::max<uint64_t>(pixels, 1);
  return absl::StrCat("mean colour ", sum[0] / n, " ", sum[1] / n, " ", sum[2] / n);
}

absl::StatusOr<std::vector<std::string>> FakeCaptioner::Caption(
    const std::vector<const Image*>& images, const CaptionSettings& settings) {
  absl::Status fail;
  {
    absl::MutexLock lock(&mu_);
    if (options_.record_calls) calls_.push_back({static_cast<int>(images.size()), settings});
    ++calls_started_;
    largest_batch_ = std::max(largest_batch_, static_cast<int>(images.size()));
    fail = std::exchange(fail_next_, absl::OkStatus());
    mu_.Await(absl::Condition(
        +[](bool* paused) { return !*paused; }, &paused_));
  }
  absl::SleepFor(options_.latency_per_batch +
                 options_.latency_per_image * static_cast<int64_t>(images.size()));
  if (!fail.ok()) return fail;
  std::vector<std::string> out;
  out.reserve(images.size());
  for (const Image* image : images) out.push_back(CaptionFor(*image));
  absl::MutexLock lock(&mu_);
  images_captioned_ += static_cast<int64_t>(images.size());
  return out;
}

bool FakeCaptioner::SupportsTask(absl::string_view task) const {
  return std::find(options_.tasks.begin(), options_.tasks.end(), task) != options_.tasks.end();
}

void FakeCaptioner::Pause() {
  absl::MutexLock lock(&mu_);
  paused_ = true;
}

void FakeCaptioner::Resume() {
  absl::MutexLock lock(&mu_);
  paused_ = false;
}

void FakeCaptioner::FailNextCall(absl::Status status) {
  absl::MutexLock lock(&mu_);
  fail_next_ = std::move(status);
}

bool FakeCaptioner::WaitForCalls(int n, absl::Duration timeout) {
  absl::MutexLock lock(&mu_);
  struct Arg {
    const int64_t* started;
    int64_t n;
  } arg{&calls_started_, n};
  return mu_.AwaitWithTimeout(absl::Condition(
                                  +[](Arg* a) { return *a->started >= a->n; }, &arg),
                              timeout);
}

std::vector<FakeCaptioner::Call> FakeCaptioner::calls() const {
  absl::MutexLock lock(&mu_);
  return calls_;
}

std::vector<int> FakeCaptioner::batch_sizes() const {
  absl::MutexLock lock(&mu_);
  std::vector<int> out;
  out.reserve(calls_.size());
  for (const Call& c : calls_) out.push_back(c.batch_size);
  return out;
}

int64_t FakeCaptioner::calls_started() const {
  absl::MutexLock lock(&mu_);
  return calls_started_;
}

int FakeCaptioner::largest_batch() const {
  absl::MutexLock lock(&mu_);
  return largest_batch_;
}

int64_t FakeCaptioner::images_captioned() const {
  absl::MutexLock lock(&mu_);
  return images_captioned_;
}

Image FakeCaptioner::PrepareForBatch(Image image) const {
  absl::MutexLock lock(&mu_);
  ++images_prepared_;
  return image;
}

int64_t FakeCaptioner::images_prepared() const {
  absl::MutexLock lock(&mu_);
  return images_prepared_;
}

}  // namespace viper::captioner_service
