// LearnerService over gRPC: SubmitEpisodes feeds an EpisodeIntake (acknowledging only what the
// intake made durable), WatchWeights streams a WeightPublisher's versions in chunks, Health reports
// both. Every request is validated; a malformed episode is REJECTED on its own while the others of
// its batch are stored; no request brings the server down.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "common/tls_options.h"
#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "grpcpp/server.h"
#include "learner/service/episode_intake.h"
#include "protocol/weight_chunks.h"
#include "learner/service/weight_broadcast.h"
#include "learner/service/weight_publisher.h"
#include "proto/learner.grpc.pb.h"

namespace viper::learner {

struct LearnerServerOptions {
  std::string address = "127.0.0.1:0";  // "host:port"; port 0 picks a free one (see port())
  std::string auth_token;  // non-empty: calls need metadata "authorization: Bearer <token>"
  TlsOptions tls;          // off: plaintext
  // Requests are episode batches: 64 episodes of 50 steps with 30 candidates are ~5 MiB.
  int max_receive_message_bytes = 64 << 20;
  // Responses are acks and weight chunks of at most 1 MiB.
  int max_send_message_bytes = 4 << 20;
  int max_episodes_per_request = 1024;
  size_t weights_chunk_bytes = protocol::kMaxWeightsChunkBytes;  // 1..1 MiB
  int max_watchers = 1024;  // concurrent WatchWeights streams; beyond: RESOURCE_EXHAUSTED
  // Shutdown() lets running calls finish this long, then cancels them.
  absl::Duration shutdown_grace = absl::Seconds(5);
  EpisodeIntake* intake = nullptr;       // required; must outlive the server
  WeightPublisher* publisher = nullptr;  // required; must outlive the server

  absl::Status Validate() const;
};

// SubmitEpisodes and Health are synchronous handlers; WatchWeights is a callback stream that sends
// pre-serialized chunks (see weight_broadcast.h).
class LearnerServiceImpl final
    : public learner::v1::LearnerService::WithRawCallbackMethod_WatchWeights<learner::v1::LearnerService::Service> {
 public:
  // `options` must be valid.
  explicit LearnerServiceImpl(const LearnerServerOptions& options);

  grpc::Status SubmitEpisodes(grpc::ServerContext* context,
                              const learner::v1::SubmitRequest* request,
                              learner::v1::SubmitResponse* response) override;
  // The request is a serialized WatchRequest; the stream carries serialized WeightsChunks.
  grpc::ServerWriteReactor<grpc::ByteBuffer>* WatchWeights(grpc::CallbackServerContext* context,
                                                          const grpc::ByteBuffer* request) override;
  grpc::Status Health(grpc::ServerContext* context, const learner::v1::HealthRequest* request,
                      learner::v1::HealthResponse* response) override;

  // New calls get UNAVAILABLE and open weight streams end (OK).
  void StartDraining() {
    draining_.store(true);
    broadcaster_.Stop();
  }
  int watchers() const { return watchers_.load(); }

 private:
  absl::Status DoSubmit(const grpc::ServerContext& context,
                        const learner::v1::SubmitRequest& request,
                        learner::v1::SubmitResponse& response);

  // The refusal of a stream before it starts (bad token, protocol, too many watchers, ...).
  absl::Status CheckWatchRequest(const grpc::CallbackServerContext& context,
                                 const grpc::ByteBuffer& request, learner::v1::WatchRequest* parsed);

  const LearnerServerOptions options_;
  std::atomic<bool> draining_{false};
  std::atomic<int> watchers_{0};
  WeightBroadcaster broadcaster_;
};

class LearnerServer {
 public:
  // Validates the options and starts serving.
  static absl::StatusOr<std::unique_ptr<LearnerServer>> Start(const LearnerServerOptions& options);

  ~LearnerServer();  // Shutdown()
  LearnerServer(const LearnerServer&) = delete;
  LearnerServer& operator=(const LearnerServer&) = delete;

  int port() const { return port_; }
  LearnerServiceImpl& service() { return *service_; }

  // Stops accepting calls, ends the weight streams, lets in-flight calls finish (cancelling any
  // still running after shutdown_grace). Idempotent; returns when done. The intake and publisher
  // stay usable (a new server may be started on them).
  void Shutdown();

 private:
  LearnerServer() = default;

  LearnerServerOptions options_;
  std::unique_ptr<LearnerServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  absl::Mutex shutdown_mu_;
  bool shut_down_ ABSL_GUARDED_BY(shutdown_mu_) = false;
};

absl::StatusOr<std::unique_ptr<LearnerServer>> StartLearnerServer(
    const LearnerServerOptions& options);

}  // namespace viper::learner
