// EnvService: HouseholdEnv + Renderer served over gRPC, batched per call. A client-chosen session
// id holds a LocalEnvBatch (its slots); sessions lock independently, so different sessions step
// in parallel while calls of one session run in order. Every request field is validated
// (INVALID_ARGUMENT naming the field and item); no request brings the server down.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "common/tls_options.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "env/service/env_batch.h"
#include "grpcpp/server.h"
#include "proto/env.grpc.pb.h"

namespace viper::env {

inline constexpr uint32_t kEnvProtocolVersion = 1;
inline constexpr size_t kMaxSessionIdLength = 64;

struct EnvServiceOptions {
  int max_sessions = 64;
  int max_slots_per_session = kDefaultMaxSlots;
  int max_batch_items = 64;  // items per Reset/Step call
  // A session untouched this long is dropped (with its envs) when a later call looks.
  absl::Duration session_idle_timeout = absl::Minutes(30);
  std::string auth_token;  // non-empty: calls need metadata "authorization: Bearer <token>"
  TlsOptions tls;          // off: plaintext
  int max_receive_message_bytes = 4 << 20;  // requests are small: commands are <= 512 bytes
  int max_send_message_bytes = 64 << 20;    // frames: image_size^2 * 3 bytes per rendering item

  absl::Status Validate() const;
};

class EnvServiceImpl final : public viper::env::v1::EnvService::Service {
 public:
  explicit EnvServiceImpl(EnvServiceOptions options = {});

  grpc::Status Reset(grpc::ServerContext* context, const v1::ResetRequest* request,
                     v1::ResetResponse* response) override;
  grpc::Status Step(grpc::ServerContext* context, const v1::StepRequest* request,
                    v1::StepResponse* response) override;
  grpc::Status Health(grpc::ServerContext* context, const v1::HealthRequest* request,
                      v1::HealthResponse* response) override;
  grpc::Status ListGames(grpc::ServerContext* context, const v1::ListGamesRequest* request,
                         v1::ListGamesResponse* response) override;

  const EnvServiceOptions& options() const { return options_; }
  int session_count() const;

 private:
  struct Session {
    explicit Session(int max_slots) : batch(max_slots) {}
    absl::Mutex mu;
    LocalEnvBatch batch ABSL_GUARDED_BY(mu);
    // Read by the expiry sweep without taking `mu`, which a long call may hold.
    std::atomic<int64_t> last_used_ns{0};
    std::atomic<int> in_flight{0};
  };
  // Marks a session busy for the duration of a call so the sweep leaves it alone.
  class SessionUse;

  absl::Status DoReset(const grpc::ServerContext& context, const v1::ResetRequest& request,
                       v1::ResetResponse& response);
  absl::Status DoStep(const grpc::ServerContext& context, const v1::StepRequest& request,
                      v1::StepResponse& response);
  absl::Status CheckCommon(const grpc::ServerContext& context, uint32_t protocol_version,
                           const std::string& session_id, int num_items) const;
  absl::Status CheckResponseSize(int64_t frame_bytes, int num_items) const;
  // Finds the session; with `create`, makes it when absent (RESOURCE_EXHAUSTED at max_sessions).
  absl::StatusOr<std::shared_ptr<Session>> FindSession(const std::string& id, bool create);
  void ExpireIdleSessions(int64_t now_ns) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const EnvServiceOptions options_;
  mutable absl::Mutex mu_;
  absl::flat_hash_map<std::string, std::shared_ptr<Session>> sessions_ ABSL_GUARDED_BY(mu_);
};

// Starts a server for `service` on `address` ("host:port"; port 0 picks a free one, written to
// *bound_port) with the options' message size limits. `service` must outlive the server.
absl::StatusOr<std::unique_ptr<grpc::Server>> StartEnvServer(const std::string& address,
                                                             const EnvServiceOptions& options,
                                                             EnvServiceImpl* service,
                                                             int* bound_port);

// absl::Status -> grpc::Status with the same code and message.
grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace viper::env
