// Client of CaptionerService for actors: sends raw RGB frames in one call, retries UNAVAILABLE
// (server restarting or not up yet) with exponential backoff and jitter, and reports every other
// error at once with the server's code and message.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "common/grpc/tls.h"
#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "captioner_service/captioner.h"
#include "grpcpp/channel.h"
#include "grpcpp/support/status.h"
#include "proto/captioner.grpc.pb.h"

namespace viper::captioner_service {

// The wire messages (package viper.captioner.v1).
namespace v1 = ::viper::captioner::v1;

struct CaptionClientOptions {
  std::string auth_token;  // non-empty: sent as "authorization: Bearer <token>"
  // For the whole Caption call, retries and backoff included.
  absl::Duration deadline = absl::Seconds(30);
  // One attempt's limit: an attempt that runs out of it (a connection a partition left dead) is
  // retried like UNAVAILABLE while the call's deadline allows.
  absl::Duration attempt_timeout = absl::InfiniteDuration();
  int max_retries = 3;  // extra attempts after the first, on UNAVAILABLE or an attempt timeout
  absl::Duration initial_backoff = absl::Milliseconds(50);
  absl::Duration max_backoff = absl::Seconds(2);
  double backoff_multiplier = 2.0;
  // Each wait is drawn uniformly from [backoff / 2, backoff], so clients that failed together do
  // not come back together.
  uint64_t jitter_seed = 0;                   // 0: seeded from std::random_device
  std::function<void(absl::Duration)> sleep;  // empty: absl::SleepFor; tests record waits
  // Names the TLS problem when an attempt fails UNAVAILABLE because of one; the call then ends
  // with FAILED_PRECONDITION instead of retrying. Null: not asked.
  std::shared_ptr<TlsDiagnoser> tls_diagnoser;

  absl::Status Validate() const;
};

struct CaptionResult {
  std::string text;
  bool cached = false;
};

class CaptionClient {
 public:
  // `options` should be valid; Caption reports invalid options as INVALID_ARGUMENT.
  CaptionClient(std::shared_ptr<grpc::ChannelInterface> channel, CaptionClientOptions options = {});
  // For tests: any stub, e.g. a gMock of the generated StubInterface.
  CaptionClient(std::unique_ptr<v1::CaptionerService::StubInterface> stub,
                CaptionClientOptions options = {});

  // One caption per image, in order. Thread-safe.
  absl::StatusOr<std::vector<CaptionResult>> Caption(const std::vector<Image>& images,
                                                     const CaptionSettings& settings);
  absl::StatusOr<v1::HealthResponse> Health();

  // The model id of the last successful Caption; empty before.
  std::string model_id() const;

 private:
  std::shared_ptr<grpc::ChannelInterface> channel_;  // null when made from a stub (tests)
  // Calls `attempt` until it succeeds, fails with a code other than UNAVAILABLE, runs out of
  // retries, or the next wait would pass `deadline`.
  grpc::Status CallWithRetries(absl::Time deadline,
                               const std::function<grpc::Status(grpc::ClientContext*)>& attempt);
  absl::Duration Jitter(absl::Duration backoff);

  std::unique_ptr<v1::CaptionerService::StubInterface> stub_;
  const CaptionClientOptions options_;
  mutable absl::Mutex mu_;
  std::mt19937_64 rng_ ABSL_GUARDED_BY(mu_);
  std::string model_id_ ABSL_GUARDED_BY(mu_);
};

// The request CaptionClient sends (raw RGB); also handy for tests and tools.
v1::CaptionRequest MakeCaptionRequest(const std::vector<Image>& images,
                                      const CaptionSettings& settings);

// grpc::Status -> absl::Status with the same code and message.
absl::Status FromGrpcStatus(const grpc::Status& status);

// A channel (TLS per `security`) whose send limit fits big frame batches (gRPC's default is
// unlimited for sends but 4 MiB for receives; captions are small).
std::shared_ptr<grpc::Channel> CreateCaptionChannel(
    const std::string& target, const ChannelSecurity& security = ChannelSecurity::Plaintext(),
    int max_send_message_bytes = 64 << 20);

}  // namespace viper::captioner_service
